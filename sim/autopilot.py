"""One simulated autopilot: flight modes, commands, setpoints, failsafes, telemetry.

Contract
--------
:class:`Autopilot` owns one vehicle (:mod:`sim.vehicle`) and speaks MAVLink 2 through
pymavlink's message classes; it never touches a socket or a clock of its own.  The server
(:mod:`sim.server`) calls

- ``handle(msg, t_s) -> list[bytes]``: one decoded message in, packed replies out;
- ``step(dt_s, t_s)``: one fixed physics step (50 Hz by default);
- ``due(t_s) -> list[bytes]``: the telemetry due at sim time ``t_s`` (streams are
  scheduled in *sim* time, so at ``--speedup 10`` a 10 Hz stream arrives at 100 Hz wall).

Frames: the vehicle lives in ENU metres from ``home`` (ENU math heading); MAVLink sees
NED (LOCAL_POSITION_NED with origin = home), lat/lon (WGS-84, :mod:`sim.geodesy`) and compass
headings.  ``time_boot_ms`` everywhere is sim time; SYSTEM_TIME carries
``time_unix_usec = epoch + sim time``.

Flavours (``flavor``)
---------------------
``"ardupilot"`` (ArduPlane 4.x as measured on its SITL)
    HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = ArduPlane mode number
    (MANUAL 0, CIRCLE 1, STABILIZE 2, FBWA 5, FBWB 6, CRUISE 7, AUTO 10, RTL 11, LOITER 12,
    TAKEOFF 13, GUIDED 15), base_mode as GCS_MAVLINK_Plane::base_mode().  SYS_STATUS
    carries MAV_SYS_STATUS_PREARM_CHECK, healthy once ``prearm_delay_s`` of sim time has
    passed; arming before that is refused.  Take-off: mode TAKEOFF, arm => roll, climb to
    ``TKOFF_ALT`` (the vehicle's altitude), then circle there until the user selects
    GUIDED.  MAV_CMD_NAV_TAKEOFF is refused (FAILED) as on a non-VTOL ArduPlane.
    In GUIDED the plane circles its guided waypoint (WP_LOITER_RAD); the lat/lon of
    SET_POSITION_TARGET_GLOBAL_INT are IGNORED (altitude only);
    SET_POSITION_TARGET_LOCAL_NED is ignored; MAV_CMD_DO_REPOSITION only as COMMAND_INT
    (COMMAND_LONG => UNSUPPORTED) moves the guided waypoint (fly there, then circle it);
    MAV_CMD_GUIDED_CHANGE_SPEED/ALTITUDE/HEADING (43000/43001/43002) only as COMMAND_INT,
    only in GUIDED (else FAILED), held until the next DO_REPOSITION.
    SITL safety feature (NOT ArduPlane behaviour: real position targets never time out):
    once guidance commands have flowed in GUIDED, a gap longer than ``guided_timeout_s``
    (param ``SITL_GUID_TMO``, default 3 s sim time, 0 disables) switches to LOITER around
    the current position with a STATUSTEXT.
``"px4"`` (PX4 fixed-wing)
    HEARTBEAT autopilot MAV_AUTOPILOT_PX4, custom_mode = main_mode << 16 | sub_mode << 24
    (MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4 with sub TAKEOFF 2 / LOITER 3 / MISSION 4 / RTL 5,
    OFFBOARD 6, STABILIZED 7).  OFFBOARD is accepted only after position setpoints have
    flowed at more than 2 Hz (no gap > 0.5 s) for more than 1 s; in OFFBOARD a gap longer
    than ``COM_OF_LOSS_T`` (1 s) => AUTO.LOITER around the current position + STATUSTEXT.
    MAV_CMD_NAV_TAKEOFF or mode AUTO.TAKEOFF while armed => take off, then AUTO.LOITER.
    SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED, origin = home) and _GLOBAL_INT:
    position + velocity (+ yaw rate as feed-forward turn rate; yaw when the velocity is
    ~0) => a reference unicycle tracked with :func:`sim.control.tracking_control`,
    propagated at constant speed and turn rate from the setpoint's ``time_boot_ms`` (our
    sim clock; used if within ``stamp_window_s`` of it either way, else the arrival time)
    until the next one; position only
    => circle that point at ``NAV_LOITER_RAD``; velocity only => hold that course and
    speed.  MAV_CMD_DO_REPOSITION (LONG or INT) => AUTO.LOITER around the point.
Both also stream GPS_RAW_INT (3D fix) and EXTENDED_SYS_STATE (landed state), and keep a
small parameter table (PARAM_REQUEST_LIST/READ/SET), MISSION_COUNT 0, legacy
REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL / REQUEST_MESSAGE for every message above,
forced disarm (param2 = 21196) is the only way to disarm in flight.

Refusals: a command with NaN/inf or out-of-range parameters => DENIED; an unknown command
=> UNSUPPORTED; a mode change that is not allowed now => TEMPORARILY_REJECTED (PX4) or
FAILED (ArduPilot); malformed setpoints are dropped and counted (``counters``).
"""

from __future__ import annotations

__all__ = [
    "ARDUPLANE_MODES",
    "PX4_MODES",
    "AutopilotOptions",
    "Autopilot",
    "px4_custom_mode",
    "FLAVORS",
    "Counters",
]

import math
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.control import (
    Reference,
    TrackingGains,
    course_control,
    gains_for,
    orbit_control,
    tracking_control,
)
from sim.geodesy import LocalFrame
from sim.vehicle import Noise, VehicleParams, VehicleState, ground_velocity, step_vehicle

FLAVORS = ("ardupilot", "px4")

ARDUPLANE_MODES: dict[str, int] = {
    "MANUAL": 0,
    "CIRCLE": 1,
    "STABILIZE": 2,
    "FBWA": 5,
    "FBWB": 6,
    "CRUISE": 7,
    "AUTO": 10,
    "RTL": 11,
    "LOITER": 12,
    "TAKEOFF": 13,
    "GUIDED": 15,
}


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 HEARTBEAT custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main_mode & 0xFF) << 16 | (sub_mode & 0xFF) << 24


PX4_MODES: dict[str, int] = {
    "MANUAL": px4_custom_mode(1),
    "ALTCTL": px4_custom_mode(2),
    "POSCTL": px4_custom_mode(3),
    "AUTO.TAKEOFF": px4_custom_mode(4, 2),
    "AUTO.LOITER": px4_custom_mode(4, 3),
    "AUTO.MISSION": px4_custom_mode(4, 4),
    "AUTO.RTL": px4_custom_mode(4, 5),
    "OFFBOARD": px4_custom_mode(6),
    "STABILIZED": px4_custom_mode(7),
}

# What the simulated vehicle does in each mode.
_HOLD, _LOITER, _RTL, _TAKEOFF, _GUIDED, _OFFBOARD = range(6)
_AP_BEHAVIOUR = {
    0: _HOLD,
    1: _LOITER,
    2: _HOLD,
    5: _HOLD,
    6: _HOLD,
    7: _HOLD,
    10: _LOITER,
    11: _RTL,
    12: _LOITER,
    13: _TAKEOFF,
    15: _GUIDED,
}
_PX4_BEHAVIOUR = {
    PX4_MODES["MANUAL"]: _HOLD,
    PX4_MODES["ALTCTL"]: _HOLD,
    PX4_MODES["POSCTL"]: _HOLD,
    PX4_MODES["STABILIZED"]: _HOLD,
    PX4_MODES["AUTO.TAKEOFF"]: _TAKEOFF,
    PX4_MODES["AUTO.LOITER"]: _LOITER,
    PX4_MODES["AUTO.MISSION"]: _LOITER,
    PX4_MODES["AUTO.RTL"]: _RTL,
    PX4_MODES["OFFBOARD"]: _OFFBOARD,
}

_M = mavlink
_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_GPS
    | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _M.MAV_SYS_STATUS_AHRS
)
_CAPABILITIES = (
    _M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
_FORCE_DISARM_MAGIC = 21196
_ACCEPTED = _M.MAV_RESULT_ACCEPTED
_TEMP_REJECTED = _M.MAV_RESULT_TEMPORARILY_REJECTED
_DENIED = _M.MAV_RESULT_DENIED
_UNSUPPORTED = _M.MAV_RESULT_UNSUPPORTED
_FAILED = _M.MAV_RESULT_FAILED

# default stream intervals (s of sim time); telemetry_hz applies to the position group
_POSITION_GROUP = (
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    _M.MAVLINK_MSG_ID_ATTITUDE,
)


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


@dataclass
class _Stream:
    interval_s: float
    next_t_s: float = 0.0


@dataclass
class _Guided:
    """ArduPlane GUIDED state: a waypoint to circle and optional slew overrides."""

    east_m: float = 0.0
    north_m: float = 0.0
    radius_m: float = 0.0
    ccw: bool = False
    course_rad: float | None = None
    speed_mps: float | None = None
    stream_started: bool = False
    last_cmd_t_s: float = -math.inf


@dataclass
class _SetpointStream:
    first_t_s: float = -math.inf
    last_t_s: float = -math.inf

    def note(self, t_s: float) -> None:
        if t_s - self.last_t_s > 0.5:  # below 2 Hz: a new stream starts
            self.first_t_s = t_s
        self.last_t_s = t_s

    def flowing(self, t_s: float) -> bool:
        """PX4's rule: setpoints at > 2 Hz for > 1 s before OFFBOARD is accepted."""
        return t_s - self.last_t_s <= 0.5 and self.last_t_s - self.first_t_s > 1.0


@dataclass
class _Target:
    """What the vehicle flies to in OFFBOARD (PX4) mode."""

    kind: str = "none"  # "track" | "goto" | "course"
    ref: Reference | None = None
    ref_t_s: float = 0.0
    east_m: float = 0.0
    north_m: float = 0.0
    course_rad: float = 0.0
    speed_mps: float = 0.0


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


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _compass_deg(heading_rad: float) -> float:
    return math.degrees(math.pi / 2.0 - heading_rad) % 360.0


def _heading_from_compass_deg(deg: float) -> float:
    return math.remainder(math.pi / 2.0 - math.radians(deg), math.tau)


class Autopilot:
    """One vehicle's autopilot (see the module docstring for the flavour rules).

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
        if options.flavor not in FLAVORS:
            raise ValueError(f"flavor must be one of {FLAVORS}, got {options.flavor!r}")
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
        self.ardupilot = options.flavor == "ardupilot"
        self.params_table: dict[str, float] = self._default_params()
        self.armed = False
        self.on_ground = True
        self.takeoff_done = False
        self.takeoff_alt_m = params.altitude_m
        self.target_up_m = params.altitude_m
        self.speed_cmd_mps = params.speed_cruise_mps
        self.custom_mode = ARDUPLANE_MODES["MANUAL"] if self.ardupilot else PX4_MODES["POSCTL"]
        self.state = start
        self.loiter_center = (start.east_m, start.north_m)
        self.loiter_ccw = False
        self.hold_course_rad = start.heading_rad
        self.guided = _Guided()
        self.sp_stream = _SetpointStream()
        self.target = _Target()
        self.failsafe = False
        self._outbox: list[Any] = []  # message objects, packed in send order
        self.frame = LocalFrame(options.home_lat_deg, options.home_lon_deg, options.home_alt_m)
        self.streams: dict[int, _Stream] = self._default_streams()
        self._next_due_t_s = 0.0
        if options.airborne:
            self._start_airborne()

    # ------------------------------------------------------------------ set-up
    def _default_params(self) -> dict[str, float]:
        p = self.params
        if self.ardupilot:
            return {
                "SYSID_THISMAV": float(self.options.sysid),
                "AIRSPEED_CRUISE": p.speed_cruise_mps,
                "AIRSPEED_MIN": p.speed_min_mps,
                "AIRSPEED_MAX": p.speed_max_mps,
                "WP_LOITER_RAD": self._auto_loiter_radius(),
                "TKOFF_ALT": p.altitude_m,
                "SITL_GUID_TMO": self.options.guided_timeout_s,
            }
        return {
            "MAV_SYS_ID": float(self.options.sysid),
            "FW_AIRSPD_TRIM": p.speed_cruise_mps,
            "FW_AIRSPD_MIN": p.speed_min_mps,
            "FW_AIRSPD_MAX": p.speed_max_mps,
            "NAV_LOITER_RAD": self._auto_loiter_radius(),
            "MIS_TAKEOFF_ALT": p.altitude_m,
            "COM_OF_LOSS_T": self.options.offboard_loss_timeout_s,
        }

    def _auto_loiter_radius(self) -> float:
        if self.options.loiter_radius_m > 0.0:
            return self.options.loiter_radius_m
        return 1.5 * self.params.speed_cruise_mps / self.params.turn_rate_max_rad_s

    def _default_streams(self) -> dict[int, _Stream]:
        tele = 1.0 / self.options.telemetry_hz if self.options.telemetry_hz > 0 else -1.0
        s = {
            _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            _M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
            _M.MAVLINK_MSG_ID_SYSTEM_TIME: 0.5,
            _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: tele,
            _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: tele,
            _M.MAVLINK_MSG_ID_ATTITUDE: tele,
            _M.MAVLINK_MSG_ID_VFR_HUD: 0.25,
            _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
            _M.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
            _M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
        }
        return {k: _Stream(v) for k, v in s.items()}

    def _start_airborne(self) -> None:
        p = self.params
        st = self.state
        self.state = replace(st, up_m=p.altitude_m, speed_mps=p.speed_cruise_mps)
        self.armed = True
        self.on_ground = False
        self.takeoff_done = True
        r = self._loiter_radius()
        # circle clockwise with the vehicle already on the circle, tangent to its heading
        c = (st.east_m + r * math.sin(st.heading_rad), st.north_m - r * math.cos(st.heading_rad))
        self.custom_mode = ARDUPLANE_MODES["LOITER"] if self.ardupilot else PX4_MODES["AUTO.LOITER"]
        self.loiter_center = c
        self.loiter_ccw = False

    # ------------------------------------------------------------------ properties
    @property
    def sysid(self) -> int:
        return self.options.sysid

    @property
    def behaviour(self) -> int:
        table = _AP_BEHAVIOUR if self.ardupilot else _PX4_BEHAVIOUR
        return table.get(self.custom_mode, _HOLD)

    def mode_name(self) -> str:
        """The current flight mode's name in this flavour's table."""
        table = ARDUPLANE_MODES if self.ardupilot else PX4_MODES
        for name, value in table.items():
            if value == self.custom_mode:
                return name
        return str(self.custom_mode)

    def prearm_ok(self, t_s: float) -> bool:
        """Pre-arm checks pass once the simulated EKF has settled."""
        return t_s >= self.options.prearm_delay_s

    def _loiter_radius(self) -> float:
        key = "WP_LOITER_RAD" if self.ardupilot else "NAV_LOITER_RAD"
        return float(self.params_table.get(key, self._auto_loiter_radius()))

    def _cruise_speed(self) -> float:
        key = "AIRSPEED_CRUISE" if self.ardupilot else "FW_AIRSPD_TRIM"
        return float(self.params_table[key])

    # ------------------------------------------------------------------ outbox
    def _send(self, msg: Any) -> None:
        self._outbox.append(msg)

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (truncated to the 50-byte field)."""
        self._send(self.mav.statustext_encode(severity, text.encode()[:50]))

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
        table = _AP_BEHAVIOUR if self.ardupilot else _PX4_BEHAVIOUR
        if custom_mode not in table:
            return _FAILED if self.ardupilot else _DENIED
        if custom_mode == self.custom_mode:
            return _ACCEPTED
        behaviour = table[custom_mode]
        if behaviour == _OFFBOARD and not self.sp_stream.flowing(t_s):
            self.statustext(
                _M.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available"
            )
            return _TEMP_REJECTED
        self._enter(custom_mode, behaviour, t_s)
        return _ACCEPTED

    def _enter(self, custom_mode: int, behaviour: int, t_s: float) -> None:
        st = self.state
        self.custom_mode = custom_mode
        self.failsafe = False
        self.speed_cmd_mps = self._cruise_speed()
        if behaviour == _LOITER:
            self.loiter_center = (st.east_m, st.north_m)
            self.loiter_ccw = False
        elif behaviour == _HOLD:
            self.hold_course_rad = st.heading_rad
        elif behaviour == _GUIDED:
            # ArduPlane: entering GUIDED sets the guided waypoint to the current location
            self.guided = _Guided(st.east_m, st.north_m, self._loiter_radius())
        elif behaviour == _OFFBOARD:
            self.target = (
                replace(self.target)
                if self.target.kind != "none"
                else _Target("goto", east_m=st.east_m, north_m=st.north_m)
            )
        elif behaviour == _TAKEOFF:
            key = "TKOFF_ALT" if self.ardupilot else "MIS_TAKEOFF_ALT"
            self.takeoff_alt_m = float(self.params_table.get(key, self.takeoff_alt_m))
            self.target_up_m = self.takeoff_alt_m
            self.takeoff_done = not self.on_ground and st.up_m >= self.takeoff_alt_m - 1.0
            self.hold_course_rad = st.heading_rad
            self.loiter_center = (st.east_m, st.north_m)
        if self.ardupilot and behaviour != _GUIDED:
            self.guided = _Guided()

    def _failsafe_loiter(self, reason: str) -> None:
        st = self.state
        mode = ARDUPLANE_MODES["LOITER"] if self.ardupilot else PX4_MODES["AUTO.LOITER"]
        self._enter(mode, _LOITER, 0.0)
        self.loiter_center = (st.east_m, st.north_m)
        self.failsafe = True
        self.counters.failsafes += 1
        self.statustext(_M.MAV_SEVERITY_WARNING, reason)

    # ------------------------------------------------------------------ physics
    def step(self, dt_s: float, t_s: float) -> None:
        """One fixed physics step ending at sim time ``t_s``."""
        self._check_timeouts(t_s)
        st = self.state
        p = self.params
        if not self.armed:
            self.state = step_vehicle(st, p, 0.0, 0.0, 0.0, dt_s, flying=False)
            return
        if self.on_ground:
            self._step_ground(dt_s)
            return
        speed, turn, up = self._guidance(t_s)
        self.state = step_vehicle(st, p, speed, turn, up, dt_s, flying=True)
        if self.behaviour == _TAKEOFF and not self.takeoff_done:
            self._check_takeoff_done()

    def _step_ground(self, dt_s: float) -> None:
        p = self.params
        if self.behaviour != _TAKEOFF:
            self.state = step_vehicle(self.state, p, 0.0, 0.0, 0.0, dt_s, flying=False)
            return
        st = step_vehicle(self.state, p, p.speed_max_mps, 0.0, 0.0, dt_s, flying=False)
        if st.speed_mps >= p.speed_min_mps:
            self.on_ground = False
            self.statustext(_M.MAV_SEVERITY_INFO, "Takeoff: airborne")
        self.state = st

    def _check_takeoff_done(self) -> None:
        st = self.state
        if st.up_m < self.takeoff_alt_m - 1.0:
            return
        self.takeoff_done = True
        self.statustext(_M.MAV_SEVERITY_INFO, "Takeoff complete")
        self.loiter_center = (st.east_m, st.north_m)
        if not self.ardupilot:  # PX4 goes to AUTO.LOITER after take-off
            self._enter(PX4_MODES["AUTO.LOITER"], _LOITER, 0.0)

    def _guidance(self, t_s: float) -> tuple[float, float, float]:
        st, p = self.state, self.params
        b = self.behaviour
        cruise = self.speed_cmd_mps
        r = self._loiter_radius()
        if b == _TAKEOFF:
            if not self.takeoff_done:
                return (
                    p.speed_max_mps,
                    course_control(st, self.hold_course_rad, p),
                    self.takeoff_alt_m,
                )
            c = self.loiter_center
            return cruise, orbit_control(st, c[0], c[1], r, p), self.takeoff_alt_m
        if b == _LOITER:
            c = self.loiter_center
            return (
                cruise,
                orbit_control(st, c[0], c[1], r, p, clockwise=not self.loiter_ccw),
                self.target_up_m,
            )
        if b == _RTL:
            return cruise, orbit_control(st, 0.0, 0.0, r, p), self.target_up_m
        if b == _GUIDED:
            g = self.guided
            speed = g.speed_mps if g.speed_mps is not None else cruise
            if g.course_rad is not None:
                return speed, course_control(st, g.course_rad, p), self.target_up_m
            turn = orbit_control(st, g.east_m, g.north_m, g.radius_m or r, p, clockwise=not g.ccw)
            return speed, turn, self.target_up_m
        if b == _OFFBOARD:
            return self._offboard_guidance(t_s)
        return cruise, course_control(st, self.hold_course_rad, p), self.target_up_m

    def _offboard_guidance(self, t_s: float) -> tuple[float, float, float]:
        st, p, tg = self.state, self.params, self.target
        if tg.kind == "track" and tg.ref is not None:
            ref = tg.ref.propagate(t_s - tg.ref_t_s)
            v, w = tracking_control(st, ref, self.gains)
            return v, w, self.target_up_m
        if tg.kind == "course":
            return tg.speed_mps, course_control(st, tg.course_rad, p), self.target_up_m
        r = self._loiter_radius()
        return self.speed_cmd_mps, orbit_control(st, tg.east_m, tg.north_m, r, p), self.target_up_m

    def _check_timeouts(self, t_s: float) -> None:
        b = self.behaviour
        if b == _OFFBOARD:
            limit = float(self.params_table.get("COM_OF_LOSS_T", 1.0))
            if t_s - self.sp_stream.last_t_s > limit:
                self._failsafe_loiter("Failsafe: offboard setpoints lost, AUTO.LOITER")
        elif b == _GUIDED and self.guided.stream_started:
            limit = float(self.params_table.get("SITL_GUID_TMO", 0.0))
            if limit > 0.0 and t_s - self.guided.last_cmd_t_s > limit:
                self._failsafe_loiter("SITL failsafe: guidance stream lost, LOITER")

    # ------------------------------------------------------------------ input
    def handle(self, msg: Any, t_s: float) -> list[bytes]:
        """Handle one decoded MAVLink message; returns packed replies (and queued text)."""
        handler = _HANDLERS.get(msg.get_msgId())
        if handler is not None:
            target = getattr(msg, "target_system", 0)
            if target in (0, self.sysid):
                handler(self, msg, t_s)
        return self.take_outbox()

    def _ack(self, msg: Any, command: int, result: int, at: int | None = None) -> None:
        """Queue COMMAND_ACK; ``at`` puts it before what the command itself queued."""
        self.counters.commands += 1
        if result != _ACCEPTED:
            self.counters.commands_refused += 1
        ack = self.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._outbox.insert(len(self._outbox) if at is None else at, ack)

    def _on_command_long(self, msg: Any, t_s: float) -> None:
        params = [
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        ]
        mark = len(self._outbox)
        result = self._command(msg, msg.command, params, None, t_s)
        self._ack(msg, msg.command, result, mark)

    def _on_command_int(self, msg: Any, t_s: float) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        mark = len(self._outbox)
        result = self._command(msg, msg.command, params, msg.frame, t_s)
        self._ack(msg, msg.command, result, mark)

    def _command(self, msg: Any, cmd: int, p: list[float], frame: int | None, t_s: float) -> int:
        handler = _COMMANDS.get(cmd)
        if handler is None:
            return _UNSUPPORTED
        return handler(self, msg, p, frame, t_s)

    # commands ---------------------------------------------------------------
    def _cmd_arm(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
            return _DENIED
        forced = math.isfinite(p[1]) and int(p[1]) == _FORCE_DISARM_MAGIC  # NaN = unused
        if p[0] == 1.0:
            if self.armed:
                return _ACCEPTED
            if not self.prearm_ok(t_s) and not forced:
                self.statustext(_M.MAV_SEVERITY_CRITICAL, "PreArm: AHRS not healthy")
                return _FAILED
            self.armed = True
            self.statustext(_M.MAV_SEVERITY_INFO, "Arming motors")
            return _ACCEPTED
        if not self.armed:
            return _ACCEPTED
        if not self.on_ground and not forced:
            self.statustext(_M.MAV_SEVERITY_CRITICAL, "Disarm refused: flying")
            return _FAILED
        self.armed = False
        self.on_ground = True
        self.takeoff_done = False
        self.state = replace(self.state, speed_mps=0.0, up_m=0.0, turn_rate_rad_s=0.0)
        self.statustext(_M.MAV_SEVERITY_INFO, "Disarming motors")
        return _ACCEPTED

    def _cmd_do_set_mode(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if not _finite(p[0], p[1]) or not 0.0 <= p[1] <= 255.0:
            return _DENIED
        base = int(p[0])
        if not base & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _DENIED
        sub = int(p[2]) if math.isfinite(p[2]) and 0.0 <= p[2] <= 255.0 else 0  # NaN = unused
        custom = int(p[1]) if self.ardupilot else px4_custom_mode(int(p[1]), sub)
        return self._mode_change(custom, t_s)

    def _mode_change(self, custom: int, t_s: float) -> int:
        previous = self.custom_mode
        result = self.set_mode(custom, t_s)
        if result == _ACCEPTED and custom != previous:
            self._maybe_launch()
        return result

    def _maybe_launch(self) -> None:
        # PX4: selecting AUTO.TAKEOFF while armed on the ground starts the take-off
        if self.behaviour == _TAKEOFF and self.on_ground:
            self.takeoff_done = False

    def _cmd_takeoff(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if self.ardupilot:
            return _FAILED  # ArduPlane (not VTOL): take off with mode TAKEOFF instead
        alt = p[6]
        if math.isfinite(alt):
            if not 5.0 <= alt <= 10000.0:
                return _DENIED
            self.params_table["MIS_TAKEOFF_ALT"] = alt
            self.takeoff_alt_m = alt
            self.target_up_m = alt
        return self.set_mode(PX4_MODES["AUTO.TAKEOFF"], t_s)

    def _cmd_reposition(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if self.ardupilot and frame is None:
            return _UNSUPPORTED  # ArduPlane: DO_REPOSITION only as COMMAND_INT
        got = self._global_to_enu(p[4], p[5], p[6], frame, command_long=frame is None)
        if got is None:
            return _DENIED
        east, north, up = got
        if self.ardupilot:
            flags = int(p[1]) if math.isfinite(p[1]) else 0
            if not (flags & _M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE or self.behaviour == _GUIDED):
                return _FAILED
            if self.behaviour != _GUIDED:
                self._enter(ARDUPLANE_MODES["GUIDED"], _GUIDED, t_s)
            radius = p[2] if math.isfinite(p[2]) and p[2] > 0 else self._loiter_radius()
            ccw = math.isfinite(p[3]) and p[3] != 0.0
            self.guided = replace(
                self.guided,
                east_m=east,
                north_m=north,
                radius_m=radius,
                ccw=ccw,
                course_rad=None,
                speed_mps=None,
            )
            self._guidance_received(t_s)
        else:
            self._enter(PX4_MODES["AUTO.LOITER"], _LOITER, t_s)
            self.loiter_center = (east, north)
        if up is not None:
            self.target_up_m = up
        return _ACCEPTED

    def _global_to_enu(
        self, x: float, y: float, z: float, frame: int | None, *, command_long: bool
    ) -> tuple[float, float, float | None] | None:
        """ENU of a command's position: COMMAND_INT lat/lon x 1e7, COMMAND_LONG degrees."""
        if not _finite(x, y):
            return None
        lat, lon = (x, y) if command_long else (x * 1e-7, y * 1e-7)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
            return None
        up: float | None = None
        if math.isfinite(z):
            if command_long:
                up = z - self.options.home_alt_m  # PX4: param7 is AMSL
            else:
                up = self._alt_to_up(z, frame if frame is not None else -1)
                if up is None:
                    return None
        o = self.options
        e, n, _ = self.frame.geodetic_to_enu(lat, lon, o.home_alt_m)
        if math.hypot(float(e), float(n)) > 1e6:
            return None
        return float(e), float(n), up

    def _guidance_received(self, t_s: float) -> None:
        self.guided.stream_started = True
        self.guided.last_cmd_t_s = t_s

    def _cmd_guided_change(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if not self.ardupilot or frame is None:
            return _UNSUPPORTED  # ArduPlane-only, COMMAND_INT only
        if self.behaviour != _GUIDED:
            return _FAILED
        cmd = msg.command
        if cmd == _M.MAV_CMD_GUIDED_CHANGE_SPEED:
            if int(p[0]) != _M.SPEED_TYPE_AIRSPEED if math.isfinite(p[0]) else True:
                return _DENIED
            lo, hi = self.params.speed_min_mps, self.params.speed_max_mps
            if not math.isfinite(p[1]) or not lo <= p[1] <= hi:
                return _FAILED
            self.guided.speed_mps = p[1]
        elif cmd == _M.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            z = p[6]
            if not math.isfinite(z) or z in (-1.0, 0.0):
                return _DENIED
            if (
                frame == _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                or frame == _M.MAV_FRAME_GLOBAL_RELATIVE_ALT
            ):
                self.target_up_m = z
            elif frame in (_M.MAV_FRAME_GLOBAL_INT, _M.MAV_FRAME_GLOBAL):
                self.target_up_m = z - self.options.home_alt_m
            else:
                return _DENIED
        else:  # MAV_CMD_GUIDED_CHANGE_HEADING
            if not _finite(p[0], p[1]) or not 0.0 <= p[1] < 360.0:
                return _DENIED
            kind = int(p[0])
            if kind == _M.HEADING_TYPE_DEFAULT:
                self.guided.course_rad = None
            elif kind in (_M.HEADING_TYPE_COURSE_OVER_GROUND, _M.HEADING_TYPE_HEADING):
                self.guided.course_rad = _heading_from_compass_deg(p[1])
            else:
                return _DENIED
        self._guidance_received(t_s)
        return _ACCEPTED

    def _cmd_change_speed(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if self.ardupilot and self.behaviour not in (_GUIDED, _LOITER):
            return _FAILED  # ArduPlane: only in GUIDED-like modes and AUTO
        speed = p[1]
        if not math.isfinite(speed):
            return _DENIED
        if speed < 0:
            return _ACCEPTED  # -1: no change
        lo, hi = self.params.speed_min_mps, self.params.speed_max_mps
        if not lo <= speed <= hi:
            return _DENIED
        self.speed_cmd_mps = speed
        if self.ardupilot:
            self.params_table["AIRSPEED_CRUISE"] = speed
        return _ACCEPTED

    def _cmd_loiter_unlim(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        mode = ARDUPLANE_MODES["LOITER"] if self.ardupilot else PX4_MODES["AUTO.LOITER"]
        return self.set_mode(mode, t_s)

    def _cmd_rtl(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        mode = ARDUPLANE_MODES["RTL"] if self.ardupilot else PX4_MODES["AUTO.RTL"]
        return self.set_mode(mode, t_s)

    def _cmd_set_message_interval(
        self, msg: Any, p: list[float], frame: int | None, t_s: float
    ) -> int:
        if not _finite(p[0], p[1]):
            return _DENIED
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in _ENCODERS:
            return _UNSUPPORTED
        if interval_us == -1.0:
            self.streams[msg_id] = _Stream(-1.0)
            self._next_due_t_s = 0.0
            return _ACCEPTED
        if interval_us == 0.0:
            defaults = self._default_streams()
            self.streams[msg_id] = defaults.get(msg_id, _Stream(-1.0))
            self._next_due_t_s = 0.0
            return _ACCEPTED
        if interval_us < 1000.0 or interval_us > 60e6:
            return _DENIED
        self.streams[msg_id] = _Stream(interval_us * 1e-6, t_s)
        self._next_due_t_s = 0.0
        return _ACCEPTED

    def _cmd_request_message(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        if not math.isfinite(p[0]):
            return _DENIED
        encoder = _ENCODERS.get(int(p[0]))
        if encoder is None:
            return _UNSUPPORTED
        self._send(encoder(self, t_s))
        return _ACCEPTED

    def _cmd_autopilot_capabilities(
        self, msg: Any, p: list[float], frame: int | None, t_s: float
    ) -> int:
        self._send(_encode_autopilot_version(self, t_s))
        return _ACCEPTED

    def _cmd_get_home(self, msg: Any, p: list[float], frame: int | None, t_s: float) -> int:
        self._send(_encode_home(self, t_s))
        return _ACCEPTED

    # messages ----------------------------------------------------------------
    def _on_set_mode(self, msg: Any, t_s: float) -> None:
        if not msg.base_mode & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = _DENIED
        else:
            result = self._mode_change(int(msg.custom_mode), t_s)
        # ArduPilot acknowledges SET_MODE with COMMAND_ACK(command = message id 11)
        self._ack(msg, _M.MAVLINK_MSG_ID_SET_MODE, result)

    def _on_local_ned(self, msg: Any, t_s: float) -> None:
        self.counters.setpoints += 1
        if self.ardupilot:
            self.counters.setpoints_ignored += 1  # ArduPlane does not handle LOCAL_NED
            return
        if msg.coordinate_frame != _M.MAV_FRAME_LOCAL_NED:
            self.counters.setpoints_malformed += 1
            return
        self._setpoint(msg, (msg.y, msg.x, -msg.z), t_s)

    def _on_global_int(self, msg: Any, t_s: float) -> None:
        self.counters.setpoints += 1
        mask = msg.type_mask
        frame = msg.coordinate_frame
        alt_known = not mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE
        up = None
        if alt_known:
            up = self._alt_to_up(msg.alt, frame)
            if up is None:
                self.counters.setpoints_malformed += 1
                return
        if self.ardupilot:
            # ArduPlane GUIDED: latitude/longitude are IGNORED, only the altitude is used
            if self.behaviour != _GUIDED:
                self.counters.setpoints_ignored += 1
                return
            if up is not None:
                self.target_up_m = up
            self._guidance_received(t_s)
            return
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.counters.setpoints_malformed += 1
            return
        o = self.options
        e, n, _ = self.frame.geodetic_to_enu(lat, lon, o.home_alt_m)
        self._setpoint(msg, (float(e), float(n), up if up is not None else math.nan), t_s)

    def _alt_to_up(self, alt: float, frame: int) -> float | None:
        if not math.isfinite(alt):
            return None
        if frame in (_M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            return alt
        if frame in (_M.MAV_FRAME_GLOBAL_INT, _M.MAV_FRAME_GLOBAL):
            return alt - self.options.home_alt_m
        return None

    def _setpoint(self, msg: Any, enu: tuple[float, float, float], t_s: float) -> None:
        """A PX4-style position/velocity/yaw setpoint (ENU position, NED velocities)."""
        mask = msg.type_mask
        has_pos = not mask & (
            _M.POSITION_TARGET_TYPEMASK_X_IGNORE | _M.POSITION_TARGET_TYPEMASK_Y_IGNORE
        )
        has_vel = not mask & (
            _M.POSITION_TARGET_TYPEMASK_VX_IGNORE | _M.POSITION_TARGET_TYPEMASK_VY_IGNORE
        )
        has_yaw = not mask & _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        has_rate = not mask & _M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        east, north, up = enu
        ve, vn = msg.vy, msg.vx
        bad = (
            (has_pos and not (_finite(east, north) and abs(east) < 1e7 and abs(north) < 1e7))
            or (has_vel and not (_finite(ve, vn) and math.hypot(ve, vn) < 1000.0))
            or (has_yaw and not math.isfinite(msg.yaw))
            or (has_rate and not (math.isfinite(msg.yaw_rate) and abs(msg.yaw_rate) < 10.0))
        )
        if bad or not (has_pos or has_vel):
            self.counters.setpoints_malformed += 1
            return
        if self.sp_stream.last_t_s > -math.inf and self.behaviour == _OFFBOARD:
            gap = t_s - self.sp_stream.last_t_s
            self.counters.setpoint_gap_max_s = max(self.counters.setpoint_gap_max_s, gap)
            if gap > 1.0:
                self.counters.setpoint_gaps.append((round(t_s, 1), round(gap, 2)))
        self.sp_stream.note(t_s)
        if math.isfinite(up) and not mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            self.target_up_m = min(max(up, 5.0), 10000.0)
        speed = math.hypot(ve, vn) if has_vel else 0.0
        if has_vel and speed > 0.5:
            heading = math.atan2(vn, ve)
        elif has_yaw:
            heading = math.remainder(math.pi / 2.0 - msg.yaw, math.tau)
        else:
            heading = math.nan
        turn = -msg.yaw_rate if has_rate else 0.0
        if has_pos and math.isfinite(heading):
            ref_t = t_s
            tb = msg.time_boot_ms * 1e-3
            if tb > 0.0 and abs(t_s - tb) < self.options.stamp_window_s:
                # stamped with our clock (a companion whose clock comes from SYSTEM_TIME):
                # the reference is valid at tb, so latency (or a lead) is compensated. The
                # window is wide both ways because a sped-up SITL stalled by its host falls
                # behind the companion's estimate of its clock by a few sim seconds, and
                # jumps ahead of it when it catches up (a stamp 4 s ahead taken as valid on
                # arrival pulls the vehicle 4 s ahead of its reference).
                ref_t = tb
            else:
                self.counters.setpoints_unstamped += 1
            v = speed if speed > 0.5 else self._cruise_speed()
            self.target = _Target("track", Reference(east, north, heading, v, turn), ref_t)
        elif has_pos:
            self.target = _Target("goto", east_m=east, north_m=north)
        else:
            self.target = _Target("course", course_rad=heading, speed_mps=speed)

    def _on_param_request_list(self, msg: Any, t_s: float) -> None:
        names = sorted(self.params_table)
        for i, name in enumerate(names):
            self._send_param(name, i, len(names))

    def _send_param(self, name: str, index: int, count: int) -> None:
        self._send(
            self.mav.param_value_encode(
                name.encode(),
                float(self.params_table[name]),
                _M.MAV_PARAM_TYPE_REAL32,
                count,
                index,
            )
        )

    def _on_param_request_read(self, msg: Any, t_s: float) -> None:
        names = sorted(self.params_table)
        name = (
            msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        )
        if msg.param_index >= 0 and msg.param_index < len(names):
            name = names[msg.param_index]
        if name in self.params_table:
            self._send_param(name, names.index(name), len(names))

    def _on_param_set(self, msg: Any, t_s: float) -> None:
        name = (
            msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        )
        if name not in self.params_table or not math.isfinite(msg.param_value):
            return
        self.params_table[name] = float(msg.param_value)
        names = sorted(self.params_table)
        self._send_param(name, names.index(name), len(names))

    def _on_mission_request_list(self, msg: Any, t_s: float) -> None:
        self._send(
            self.mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            )
        )

    def _on_request_data_stream(self, msg: Any, t_s: float) -> None:
        # legacy stream request (MAVProxy): sets the rate of the position group
        if msg.req_message_rate <= 0:
            return
        interval = 1.0 / msg.req_message_rate if msg.start_stop else -1.0
        for mid in _POSITION_GROUP:
            self.streams[mid] = _Stream(interval, t_s)
        self._next_due_t_s = 0.0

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
                    self._send(_ENCODERS[mid](self, t_s))
                upcoming = min(upcoming, s.next_t_s)
            self._next_due_t_s = upcoming
        return self.take_outbox()

    def reported_state(self) -> VehicleState:
        """The state as the sensors report it (noise applied)."""
        return self.noise.perturb(self.state)

    def base_mode(self) -> int:
        """HEARTBEAT base_mode as the flavour computes it."""
        flags = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        b = self.behaviour
        if self.ardupilot:
            if self.custom_mode == ARDUPLANE_MODES["MANUAL"]:
                flags |= _M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            elif b == _HOLD:
                flags |= _M.MAV_MODE_FLAG_STABILIZE_ENABLED
            else:
                flags |= _M.MAV_MODE_FLAG_GUIDED_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif b == _HOLD:
            flags |= _M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            flags |= (
                _M.MAV_MODE_FLAG_AUTO_ENABLED
                | _M.MAV_MODE_FLAG_GUIDED_ENABLED
                | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
        if self.armed:
            flags |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def geodetic(self, st: VehicleState) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) of an ENU state."""
        return self.frame.enu_to_geodetic(st.east_m, st.north_m, st.up_m)


# ---------------------------------------------------------------------- encoders
def _encode_heartbeat(ap: Autopilot, t_s: float) -> Any:
    if ap.failsafe:
        status = _M.MAV_STATE_CRITICAL
    elif ap.armed and not ap.on_ground:
        status = _M.MAV_STATE_ACTIVE
    else:
        status = _M.MAV_STATE_STANDBY
    autopilot = _M.MAV_AUTOPILOT_ARDUPILOTMEGA if ap.ardupilot else _M.MAV_AUTOPILOT_PX4
    return ap.mav.heartbeat_encode(
        _M.MAV_TYPE_FIXED_WING, autopilot, ap.base_mode(), ap.custom_mode, status, 3
    )


def _encode_sys_status(ap: Autopilot, t_s: float) -> Any:
    present = _SENSORS | _M.MAV_SYS_STATUS_PREARM_CHECK
    health = _SENSORS | (_M.MAV_SYS_STATUS_PREARM_CHECK if ap.prearm_ok(t_s) else 0)
    return ap.mav.sys_status_encode(present, present, health, 200, 12600, 500, 95, 0, 0, 0, 0, 0, 0)


def _encode_system_time(ap: Autopilot, t_s: float) -> Any:
    usec = int(round(ap.options.epoch_unix_s * 1e6)) + int(round(t_s * 1e6))
    return ap.mav.system_time_encode(usec, int(t_s * 1000.0))


def _encode_global_position(ap: Autopilot, t_s: float) -> Any:
    st = ap.reported_state()
    lat, lon, alt = ap.geodetic(st)
    ve, vn = ground_velocity(st, ap.params)
    hdg = int(round(_compass_deg(st.heading_rad) * 100.0)) % 36000
    return ap.mav.global_position_int_encode(
        int(t_s * 1000.0),
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(alt * 1000.0)),
        int(round(st.up_m * 1000.0)),
        int(round(vn * 100.0)),
        int(round(ve * 100.0)),
        int(round(-st.climb_mps * 100.0)),
        hdg,
    )


def _encode_gps_raw(ap: Autopilot, t_s: float) -> Any:
    st = ap.reported_state()
    lat, lon, alt = ap.geodetic(st)
    ve, vn = ground_velocity(st, ap.params)
    cog = math.degrees(math.atan2(ve, vn)) % 360.0
    return ap.mav.gps_raw_int_encode(
        int(t_s * 1e6), _M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
        int(round(alt * 1000.0)), 80, 120, int(round(math.hypot(ve, vn) * 100.0)),
        int(round(cog * 100.0)) % 36000, 14,
    )  # fmt: skip


def _encode_local_position(ap: Autopilot, t_s: float) -> Any:
    st = ap.reported_state()
    ve, vn = ground_velocity(st, ap.params)
    return ap.mav.local_position_ned_encode(
        int(t_s * 1000.0), st.north_m, st.east_m, -st.up_m, vn, ve, -st.climb_mps
    )


def _encode_attitude(ap: Autopilot, t_s: float) -> Any:
    st = ap.state
    # coordinated turn: NED roll = atan(V * yaw rate / g), NED yaw rate = -ENU turn rate
    roll = math.atan2(st.speed_mps * -st.turn_rate_rad_s, 9.80665) if not ap.on_ground else 0.0
    pitch = math.atan2(st.climb_mps, max(st.speed_mps, 1.0))
    yaw = math.remainder(math.pi / 2.0 - st.heading_rad, math.tau)
    return ap.mav.attitude_encode(
        int(t_s * 1000.0), roll, pitch, yaw, 0.0, 0.0, -st.turn_rate_rad_s
    )


def _encode_vfr_hud(ap: Autopilot, t_s: float) -> Any:
    st = ap.state
    ve, vn = ground_velocity(st, ap.params)
    throttle = 0 if not ap.armed else int(100 * st.speed_mps / ap.params.speed_max_mps)
    return ap.mav.vfr_hud_encode(
        st.speed_mps,
        math.hypot(ve, vn),
        int(_compass_deg(st.heading_rad)) % 360,
        throttle,
        ap.options.home_alt_m + st.up_m,
        st.climb_mps,
    )


def _encode_extended_sys_state(ap: Autopilot, t_s: float) -> Any:
    landed = _M.MAV_LANDED_STATE_ON_GROUND if ap.on_ground else _M.MAV_LANDED_STATE_IN_AIR
    return ap.mav.extended_sys_state_encode(_M.MAV_VTOL_STATE_FW, landed)


def _encode_home(ap: Autopilot, t_s: float) -> Any:
    o = ap.options
    return ap.mav.home_position_encode(
        int(round(o.home_lat_deg * 1e7)),
        int(round(o.home_lon_deg * 1e7)),
        int(round(o.home_alt_m * 1000.0)),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(t_s * 1e6),
    )


def _encode_autopilot_version(ap: Autopilot, t_s: float) -> Any:
    # flight_sw_version: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL
    version = (4 << 24 | 6 << 16 | 0 << 8 | 255) if ap.ardupilot else (1 << 24 | 15 << 16 | 255)
    return ap.mav.autopilot_version_encode(
        _CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, ap.sysid
    )


_ENCODERS = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: _encode_heartbeat,
    _M.MAVLINK_MSG_ID_SYS_STATUS: _encode_sys_status,
    _M.MAVLINK_MSG_ID_SYSTEM_TIME: _encode_system_time,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _encode_global_position,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _encode_local_position,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: _encode_gps_raw,
    _M.MAVLINK_MSG_ID_ATTITUDE: _encode_attitude,
    _M.MAVLINK_MSG_ID_VFR_HUD: _encode_vfr_hud,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _encode_extended_sys_state,
    _M.MAVLINK_MSG_ID_HOME_POSITION: _encode_home,
    _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _encode_autopilot_version,
}

_HANDLERS = {
    _M.MAVLINK_MSG_ID_COMMAND_LONG: Autopilot._on_command_long,
    _M.MAVLINK_MSG_ID_COMMAND_INT: Autopilot._on_command_int,
    _M.MAVLINK_MSG_ID_SET_MODE: Autopilot._on_set_mode,
    _M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: Autopilot._on_local_ned,
    _M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: Autopilot._on_global_int,
    _M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: Autopilot._on_param_request_list,
    _M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: Autopilot._on_param_request_read,
    _M.MAVLINK_MSG_ID_PARAM_SET: Autopilot._on_param_set,
    _M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: Autopilot._on_mission_request_list,
    _M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: Autopilot._on_request_data_stream,
}

_COMMANDS = {
    _M.MAV_CMD_COMPONENT_ARM_DISARM: Autopilot._cmd_arm,
    _M.MAV_CMD_DO_SET_MODE: Autopilot._cmd_do_set_mode,
    _M.MAV_CMD_NAV_TAKEOFF: Autopilot._cmd_takeoff,
    _M.MAV_CMD_DO_REPOSITION: Autopilot._cmd_reposition,
    _M.MAV_CMD_GUIDED_CHANGE_SPEED: Autopilot._cmd_guided_change,
    _M.MAV_CMD_GUIDED_CHANGE_ALTITUDE: Autopilot._cmd_guided_change,
    _M.MAV_CMD_GUIDED_CHANGE_HEADING: Autopilot._cmd_guided_change,
    _M.MAV_CMD_DO_CHANGE_SPEED: Autopilot._cmd_change_speed,
    _M.MAV_CMD_NAV_LOITER_UNLIM: Autopilot._cmd_loiter_unlim,
    _M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Autopilot._cmd_rtl,
    _M.MAV_CMD_SET_MESSAGE_INTERVAL: Autopilot._cmd_set_message_interval,
    _M.MAV_CMD_REQUEST_MESSAGE: Autopilot._cmd_request_message,
    _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Autopilot._cmd_autopilot_capabilities,
    _M.MAV_CMD_GET_HOME_POSITION: Autopilot._cmd_get_home,
}
