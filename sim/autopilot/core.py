"""The common MAVLink autopilot server of one simulated vehicle.

Contract
--------
:class:`Autopilot` owns one vehicle (:mod:`sim.vehicle`, physics; :mod:`sim.control`,
guidance laws) and speaks MAVLink 2 through pymavlink's message classes; it never touches a
socket or a clock of its own.  The server (:mod:`sim.server`) calls

- ``handle(msg, t_s) -> list[bytes]``: one decoded message in, packed replies out;
- ``step(dt_s, t_s)``: one fixed physics step (50 Hz by default);
- ``due(t_s) -> list[bytes]``: the telemetry due at sim time ``t_s`` (streams are
  scheduled in *sim* time, so at ``--speedup 10`` a 10 Hz stream arrives at 100 Hz wall).

What is common to every flavour lives here: HEARTBEAT, SYS_STATUS (pre-arm bit healthy once
``prearm_delay_s`` of sim time has passed), the telemetry streams of
:mod:`sim.autopilot.telemetry` (GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE,
GPS_RAW_INT, EXTENDED_SYS_STATE, ...), COMMAND_ACK, AUTOPILOT_VERSION,
SET_MESSAGE_INTERVAL / REQUEST_MESSAGE / legacy REQUEST_DATA_STREAM, the PARAM protocol
(PARAM_REQUEST_LIST / _READ by name or index / PARAM_SET echoed with PARAM_VALUE, over the
flavour's :class:`~sim.autopilot.params.ParamTable`), MISSION_COUNT 0, arming (forced disarm,
param2 = 21196, is the only way to disarm in flight), mode switching and the loiter
failsafe.  What differs (modes, take-off flow, failsafes, setpoints, own commands) is the
flavour's (:mod:`sim.autopilot.ardupilot`, :mod:`sim.autopilot.px4`), chosen by
``AutopilotOptions.flavor``.

Refusals: a command with NaN/inf or out-of-range parameters => DENIED; an unknown command
=> UNSUPPORTED; a mode change that is not allowed now => the mode's refusal
(TEMPORARILY_REJECTED on PX4), an unknown mode => the flavour's ``unknown_mode_result``;
malformed setpoints are dropped and counted (``counters``).
"""

from __future__ import annotations

__all__ = ["AutopilotOptions", "Autopilot", "Counters"]

import math
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.autopilot.base import (
    ACCEPTED,
    DENIED,
    FAILED,
    UNSUPPORTED,
    CommandHandler,
    Flavour,
    MessageHandler,
    Mode,
    finite,
)
from sim.autopilot.flavours import FLAVOURS
from sim.autopilot.modes import Loiter
from sim.autopilot.params import ParamTable
from sim.autopilot.telemetry import (
    ENCODERS,
    POSITION_GROUP,
    Stream,
    default_intervals_s,
    encode_autopilot_version,
    encode_home,
)
from sim.control import TrackingGains, gains_for
from sim.geodesy import LocalFrame
from sim.vehicle import Noise, VehicleParams, VehicleState, step_vehicle

_M = mavlink
_FORCE_DISARM_MAGIC = 21196
_SETPOINT_IDS = (
    _M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    _M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
)


@dataclass
class Counters:
    """What the autopilot refused or dropped (for tests and the bench)."""

    setpoints: int = 0
    setpoints_ignored: int = 0
    setpoints_malformed: int = 0
    setpoints_unstamped: int = 0  # time_boot_ms outside the window: taken as valid on arrival
    setpoint_gap_max_s: float = 0.0  # longest sim time between two setpoints in OFFBOARD
    setpoint_gaps: list[tuple[float, float]] = field(default_factory=list)  # (t, gap > 1 s)
    commands: int = 0
    commands_refused: int = 0
    failsafes: int = 0


@dataclass(frozen=True)
class AutopilotOptions:
    """Per-vehicle autopilot settings (sim-time seconds, metres, degrees)."""

    flavor: str = "px4"
    sysid: int = 1
    home_lat_deg: float = -35.363261
    home_lon_deg: float = 149.165230
    home_alt_m: float = 584.0
    telemetry_hz: float = 10.0
    prearm_delay_s: float = 2.0
    guided_timeout_s: float = 3.0
    offboard_loss_timeout_s: float = 1.0
    # a setpoint's time_boot_ms within this many sim seconds of our clock (either way) is
    # when its reference is valid; outside, the arrival time is
    stamp_window_s: float = 5.0
    loiter_radius_m: float = 0.0  # 0 = 1.5 x the cruise turn radius
    epoch_unix_s: float = 1767225600.0  # 2026-01-01T00:00:00Z
    airborne: bool = False
    position_noise_m: float = 0.0
    noise_seed: int = 0
    signing_key: bytes | None = None  # MAVLink 2: sign everything sent (timestamp set by caller)


class Autopilot:
    """One vehicle's autopilot: the common server plus its flavour (module docstring).

    Parameters
    ----------
    options : AutopilotOptions
        Flavour, system id, home, timeouts.
    params : VehicleParams
        Airframe limits and cruise altitude.
    start : VehicleState
        Initial state (ENU from home); on the ground unless ``options.airborne``.
    """

    def __init__(self, options: AutopilotOptions, params: VehicleParams, start: VehicleState):
        if options.flavor not in FLAVOURS:
            raise ValueError(f"flavor must be one of {tuple(FLAVOURS)}, got {options.flavor!r}")
        self.options = options
        self.params = params
        self.gains: TrackingGains = gains_for(params)
        self.mav = mavlink.MAVLink(None, srcSystem=options.sysid, srcComponent=1)
        if options.signing_key is not None:
            self.mav.signing.secret_key = options.signing_key
            self.mav.signing.sign_outgoing = True
        self.mav.robust_parsing = True
        self.counters = Counters()
        self.noise = Noise(position_std_m=options.position_noise_m, seed=options.noise_seed)
        self.flavour: Flavour = FLAVOURS[options.flavor]()
        self.params_table: ParamTable = self.flavour.params(self)
        self.armed = False
        self.on_ground = True
        self.target_up_m = params.altitude_m
        self.speed_cmd_mps = params.speed_cruise_mps
        self.state = start
        self.failsafe = False
        self._outbox: list[Any] = []  # message objects, packed in send order
        self.frame = LocalFrame(options.home_lat_deg, options.home_lon_deg, options.home_alt_m)
        self.streams: dict[int, Stream] = self._default_streams()
        self._next_due_t_s = 0.0
        self.mode: Mode = self.flavour.mode_named(self.flavour.initial_mode)
        self.mode.enter(self, 0.0)
        self._commands: dict[int, CommandHandler] = {**_COMMANDS, **self.flavour.commands()}
        if options.airborne:
            self._start_airborne()

    # ------------------------------------------------------------------ set-up
    def auto_loiter_radius_m(self) -> float:
        """The loiter radius at boot: the option, else 1.5 x the cruise turn radius."""
        if self.options.loiter_radius_m > 0.0:
            return self.options.loiter_radius_m
        return 1.5 * self.params.speed_cruise_mps / self.params.turn_rate_max_rad_s

    def _default_streams(self) -> dict[int, Stream]:
        return {k: Stream(v) for k, v in default_intervals_s(self.options.telemetry_hz).items()}

    def _start_airborne(self) -> None:
        p = self.params
        st = self.state
        self.state = replace(st, up_m=p.altitude_m, speed_mps=p.speed_cruise_mps)
        self.armed = True
        self.on_ground = False
        r = self.loiter_radius_m()
        # circle clockwise with the vehicle already on the circle, tangent to its heading
        c = (st.east_m + r * math.sin(st.heading_rad), st.north_m - r * math.cos(st.heading_rad))
        self.loiter_at(c)
        self.flavour.airborne_start(self)

    # ------------------------------------------------------------------ properties
    @property
    def sysid(self) -> int:
        """MAVLink system id."""
        return self.options.sysid

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode of the current mode."""
        return self.mode.custom_mode

    def mode_name(self) -> str:
        """The current flight mode's name in this flavour's table."""
        return self.mode.name

    def prearm_ok(self, t_s: float) -> bool:
        """Pre-arm checks pass once the simulated EKF has settled."""
        return t_s >= self.options.prearm_delay_s

    def loiter_radius_m(self) -> float:
        """The flavour's loiter radius parameter (WP_LOITER_RAD / NAV_LOITER_RAD)."""
        return float(
            self.params_table.get(self.flavour.loiter_radius_param, self.auto_loiter_radius_m())
        )

    def cruise_speed_mps(self) -> float:
        """The flavour's cruise airspeed parameter."""
        return float(self.params_table[self.flavour.cruise_speed_param])

    # ------------------------------------------------------------------ outbox
    def send(self, msg: Any) -> None:
        """Queue a message object (packed by :meth:`take_outbox`)."""
        self._outbox.append(msg)

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (truncated to the 50-byte field)."""
        self.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    def take_outbox(self) -> list[bytes]:
        """Packed messages queued by handlers and the physics step, oldest first."""
        # Packed here, in send order, so sequence numbers and signing timestamps increase in
        # the order the packets leave (an ACK queued before a reply must not carry a later
        # timestamp, or a signed receiver refuses the reply as a replay).
        out, self._outbox = self._outbox, []
        return [m.pack(self.mav) for m in out]

    # ------------------------------------------------------------------ modes
    def set_mode(self, custom_mode: int, t_s: float) -> int:
        """Try to switch mode; returns a MAV_RESULT."""
        mode = self.flavour.make_mode(custom_mode)
        if mode is None:
            return self.flavour.unknown_mode_result
        if custom_mode == self.custom_mode:
            return ACCEPTED
        refusal = mode.refusal(self, t_s)
        if refusal is not None:
            return refusal
        self.switch(mode, t_s)
        return ACCEPTED

    def switch(self, mode: Mode, t_s: float) -> None:
        """Leave the current mode and enter ``mode`` (no precondition checked)."""
        self.mode.exit(self)
        self.mode = mode
        self.failsafe = False
        self.speed_cmd_mps = self.cruise_speed_mps()
        mode.enter(self, t_s)

    def loiter_at(self, center_m: tuple[float, float], t_s: float = 0.0) -> None:
        """Switch to the flavour's loiter mode circling ``center_m`` (ENU)."""
        mode = self.flavour.mode_named(self.flavour.loiter_mode)
        self.switch(mode, t_s)
        if isinstance(mode, Loiter):
            mode.center_m = center_m

    def _failsafe_loiter(self, reason: str) -> None:
        self.loiter_at((self.state.east_m, self.state.north_m))
        self.failsafe = True
        self.counters.failsafes += 1
        self.statustext(_M.MAV_SEVERITY_WARNING, reason)

    # ------------------------------------------------------------------ physics
    def step(self, dt_s: float, t_s: float) -> None:
        """One fixed physics step ending at sim time ``t_s``."""
        reason = self.mode.lost(self, t_s)
        if reason is not None:
            self._failsafe_loiter(reason)
        st, p = self.state, self.params
        if not self.armed:
            self.state = step_vehicle(st, p, 0.0, 0.0, 0.0, dt_s, flying=False)
            return
        if self.on_ground:
            self._step_ground(dt_s)
            return
        speed, turn, up = self.mode.update(self, t_s, dt_s)
        self.state = step_vehicle(st, p, speed, turn, up, dt_s, flying=True)
        self.mode.after_step(self, t_s)

    def _step_ground(self, dt_s: float) -> None:
        p = self.params
        if not self.mode.launches:
            self.state = step_vehicle(self.state, p, 0.0, 0.0, 0.0, dt_s, flying=False)
            return
        st = step_vehicle(self.state, p, p.speed_max_mps, 0.0, 0.0, dt_s, flying=False)
        if st.speed_mps >= p.speed_min_mps:
            self.on_ground = False
            self.statustext(_M.MAV_SEVERITY_INFO, "Takeoff: airborne")
        self.state = st

    # ------------------------------------------------------------------ input
    def handle(self, msg: Any, t_s: float) -> list[bytes]:
        """Handle one decoded MAVLink message; returns packed replies (and queued text)."""
        handler = self._handler(msg.get_msgId())
        if handler is not None:
            target = getattr(msg, "target_system", 0)
            if target in (0, self.sysid):
                handler(self, msg, t_s)
        return self.take_outbox()

    def _handler(self, msg_id: int) -> MessageHandler | None:
        if msg_id == _M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            return Autopilot._on_local_ned
        if msg_id == _M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            return Autopilot._on_global_int
        if msg_id == _M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            return Autopilot._on_attitude_target
        return _HANDLERS.get(msg_id)

    def _on_local_ned(self, msg: Any, t_s: float) -> None:
        self.counters.setpoints += 1
        self.flavour.on_local_ned(self, msg, t_s)

    def _on_global_int(self, msg: Any, t_s: float) -> None:
        self.counters.setpoints += 1
        self.flavour.on_global_int(self, msg, t_s)

    def _on_attitude_target(self, msg: Any, t_s: float) -> None:
        self.counters.setpoints += 1
        self.flavour.on_attitude_target(self, msg, t_s)

    def _ack(self, msg: Any, command: int, result: int, at: int | None = None) -> None:
        """Queue COMMAND_ACK; ``at`` puts it before what the command itself queued."""
        self.counters.commands += 1
        if result != ACCEPTED:
            self.counters.commands_refused += 1
        ack = self.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._outbox.insert(len(self._outbox) if at is None else at, ack)

    def _on_command_long(self, msg: Any, t_s: float) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7]  # fmt: skip
        mark = len(self._outbox)
        result = self._command(msg, msg.command, params, None, t_s)
        self._ack(msg, msg.command, result, mark)

    def _on_command_int(self, msg: Any, t_s: float) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        mark = len(self._outbox)
        result = self._command(msg, msg.command, params, msg.frame, t_s)
        self._ack(msg, msg.command, result, mark)

    def _command(self, msg: Any, cmd: int, p: list[float], frame: int | None, t_s: float) -> int:
        handler = self._commands.get(cmd)
        if handler is None:
            return UNSUPPORTED
        return handler(self, msg, p, frame, t_s)

    # ------------------------------------------------------------------ positions
    def alt_to_up(self, alt: float, frame: int) -> float | None:
        """Metres above home of an altitude in a global frame (None: not a global frame)."""
        if not math.isfinite(alt):
            return None
        if frame in (_M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            return alt
        if frame in (_M.MAV_FRAME_GLOBAL_INT, _M.MAV_FRAME_GLOBAL):
            return alt - self.options.home_alt_m
        return None

    def global_to_enu(
        self, x: float, y: float, z: float, frame: int | None, *, command_long: bool
    ) -> tuple[float, float, float | None] | None:
        """ENU of a command's position: COMMAND_INT lat/lon x 1e7, COMMAND_LONG degrees."""
        if not finite(x, y):
            return None
        lat, lon = (x, y) if command_long else (x * 1e-7, y * 1e-7)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
            return None
        up: float | None = None
        if math.isfinite(z):
            if command_long:
                up = z - self.options.home_alt_m  # PX4: param7 is AMSL
            else:
                up = self.alt_to_up(z, frame if frame is not None else -1)
                if up is None:
                    return None
        o = self.options
        e, n, _ = self.frame.geodetic_to_enu(lat, lon, o.home_alt_m)
        if math.hypot(float(e), float(n)) > 1e6:
            return None
        return float(e), float(n), up

    # ------------------------------------------------------------------ telemetry
    def due(self, t_s: float) -> list[bytes]:
        """Packed telemetry due at sim time ``t_s`` plus anything queued."""
        if t_s + 1e-9 >= self._next_due_t_s:
            upcoming = math.inf
            for mid, s in self.streams.items():
                if s.interval_s <= 0.0:
                    continue
                if t_s + 1e-9 >= s.next_t_s:
                    s.next_t_s = max(s.next_t_s + s.interval_s, t_s)
                    self.send(ENCODERS[mid](self, t_s))
                upcoming = min(upcoming, s.next_t_s)
            self._next_due_t_s = upcoming
        return self.take_outbox()

    def reported_state(self) -> VehicleState:
        """The state as the sensors report it (noise applied)."""
        return self.noise.perturb(self.state)

    def base_mode(self) -> int:
        """HEARTBEAT base_mode as the flavour computes it."""
        flags = self.flavour.base_mode(self.mode)
        if self.armed:
            flags |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def geodetic(self, st: VehicleState) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) of an ENU state."""
        return self.frame.enu_to_geodetic(st.east_m, st.north_m, st.up_m)

    # ------------------------------------------------------------------ messages
    def _on_set_mode(self, msg: Any, t_s: float) -> None:
        if not msg.base_mode & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = DENIED
        else:
            result = self.set_mode(int(msg.custom_mode), t_s)
        # ArduPilot acknowledges SET_MODE with COMMAND_ACK(command = message id 11)
        self._ack(msg, _M.MAVLINK_MSG_ID_SET_MODE, result)

    def _on_param_request_list(self, msg: Any, t_s: float) -> None:
        for name in self.params_table:
            self._send_param(name)

    def _send_param(self, name: str) -> None:
        table = self.params_table
        self.send(
            self.mav.param_value_encode(
                name.encode(), table.wire_value(name), table.type_of(name), len(table),
                table.index(name),
            )
        )  # fmt: skip

    def _on_param_request_read(self, msg: Any, t_s: float) -> None:
        name = _param_name(msg.param_id)
        by_index = self.params_table.name_at(msg.param_index)
        if by_index is not None:
            name = by_index
        if name in self.params_table:
            self._send_param(name)

    def _on_param_set(self, msg: Any, t_s: float) -> None:
        name = _param_name(msg.param_id)
        if name not in self.params_table:
            return
        value = self.params_table.from_wire(name, msg.param_value, msg.param_type)
        if value is None:
            return
        self.params_table[name] = value
        self._send_param(name)

    def _on_mission_request_list(self, msg: Any, t_s: float) -> None:
        self.send(
            self.mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            )
        )

    def _on_request_data_stream(self, msg: Any, t_s: float) -> None:
        # legacy stream request (MAVProxy): sets the rate of the position group
        if msg.req_message_rate <= 0:
            return
        interval = 1.0 / msg.req_message_rate if msg.start_stop else -1.0
        for mid in POSITION_GROUP:
            self.streams[mid] = Stream(interval, t_s)
        self._next_due_t_s = 0.0

    # ------------------------------------------------------------------ commands
    def _cmd_arm(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
            return DENIED
        forced = math.isfinite(p[1]) and int(p[1]) == _FORCE_DISARM_MAGIC  # NaN = unused
        if p[0] == 1.0:
            return self._arm(forced, t_s)
        return self._disarm(forced)

    def _arm(self, forced: bool, t_s: float) -> int:
        if self.armed:
            return ACCEPTED
        if not self.prearm_ok(t_s) and not forced:
            self.statustext(_M.MAV_SEVERITY_CRITICAL, "PreArm: AHRS not healthy")
            return FAILED
        self.armed = True
        self.statustext(_M.MAV_SEVERITY_INFO, "Arming motors")
        return ACCEPTED

    def _disarm(self, forced: bool) -> int:
        if not self.armed:
            return ACCEPTED
        if not self.on_ground and not forced:
            self.statustext(_M.MAV_SEVERITY_CRITICAL, "Disarm refused: flying")
            return FAILED
        self.armed = False
        self.on_ground = True
        self.mode.disarmed(self)
        self.state = replace(self.state, speed_mps=0.0, up_m=0.0, turn_rate_rad_s=0.0)
        self.statustext(_M.MAV_SEVERITY_INFO, "Disarming motors")
        return ACCEPTED

    def _cmd_do_set_mode(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if not finite(p[0], p[1]) or not 0.0 <= p[1] <= 255.0:
            return DENIED
        base = int(p[0])
        if not base & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        sub = int(p[2]) if math.isfinite(p[2]) and 0.0 <= p[2] <= 255.0 else 0  # NaN = unused
        return self.set_mode(self.flavour.custom_mode_of(int(p[1]), sub), t_s)

    def cmd_change_speed(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        """MAV_CMD_DO_CHANGE_SPEED: the commanded airspeed (param2; -1 = no change)."""
        speed = p[1]
        if not math.isfinite(speed):
            return DENIED
        if speed < 0:
            return ACCEPTED  # -1: no change
        lo, hi = self.params.speed_min_mps, self.params.speed_max_mps
        if not lo <= speed <= hi:
            return DENIED
        self.speed_cmd_mps = speed
        return ACCEPTED

    def _cmd_loiter_unlim(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        return self.set_mode(self.flavour.modes()[self.flavour.loiter_mode], t_s)

    def _cmd_rtl(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        return self.set_mode(self.flavour.modes()[self.flavour.rtl_mode], t_s)

    def _cmd_set_message_interval(
        self, msg: Any, p: list[float], frame: int | None, t_s: float
    ) -> int:
        if not finite(p[0], p[1]):
            return DENIED
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in ENCODERS:
            return UNSUPPORTED
        if interval_us == -1.0:
            self.streams[msg_id] = Stream(-1.0)
        elif interval_us == 0.0:
            self.streams[msg_id] = self._default_streams().get(msg_id, Stream(-1.0))
        elif 1000.0 <= interval_us <= 60e6:
            self.streams[msg_id] = Stream(interval_us * 1e-6, t_s)
        else:
            return DENIED
        self._next_due_t_s = 0.0
        return ACCEPTED

    def _cmd_request_message(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if not math.isfinite(p[0]):
            return DENIED
        encoder = ENCODERS.get(int(p[0]))
        if encoder is None:
            return UNSUPPORTED
        self.send(encoder(self, t_s))
        return ACCEPTED

    def _cmd_autopilot_capabilities(
        self, msg: Any, p: list[float], frame: int | None, t_s: float
    ) -> int:
        self.send(encode_autopilot_version(self, t_s))
        return ACCEPTED

    def _cmd_get_home(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        self.send(encode_home(self, t_s))
        return ACCEPTED


def _param_name(param_id: str | bytes) -> str:
    text = param_id if isinstance(param_id, str) else param_id.decode(errors="replace")
    return text.rstrip("\x00")


_HANDLERS: dict[int, MessageHandler] = {
    _M.MAVLINK_MSG_ID_COMMAND_LONG: Autopilot._on_command_long,
    _M.MAVLINK_MSG_ID_COMMAND_INT: Autopilot._on_command_int,
    _M.MAVLINK_MSG_ID_SET_MODE: Autopilot._on_set_mode,
    _M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: Autopilot._on_param_request_list,
    _M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: Autopilot._on_param_request_read,
    _M.MAVLINK_MSG_ID_PARAM_SET: Autopilot._on_param_set,
    _M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: Autopilot._on_mission_request_list,
    _M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: Autopilot._on_request_data_stream,
}

# the commands every flavour takes; a flavour's own (Flavour.commands) take precedence
_COMMANDS: dict[int, CommandHandler] = {
    _M.MAV_CMD_COMPONENT_ARM_DISARM: Autopilot._cmd_arm,
    _M.MAV_CMD_DO_SET_MODE: Autopilot._cmd_do_set_mode,
    _M.MAV_CMD_DO_CHANGE_SPEED: Autopilot.cmd_change_speed,
    _M.MAV_CMD_NAV_LOITER_UNLIM: Autopilot._cmd_loiter_unlim,
    _M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Autopilot._cmd_rtl,
    _M.MAV_CMD_SET_MESSAGE_INTERVAL: Autopilot._cmd_set_message_interval,
    _M.MAV_CMD_REQUEST_MESSAGE: Autopilot._cmd_request_message,
    _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Autopilot._cmd_autopilot_capabilities,
    _M.MAV_CMD_GET_HOME_POSITION: Autopilot._cmd_get_home,
}
