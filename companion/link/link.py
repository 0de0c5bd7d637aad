"""The companion's MAVLink link to one autopilot: connection, telemetry, clock, stream, commands.

Layering
--------
The middle layer of :mod:`companion.link`. It imports only the bottom modules (transport,
telemetry, clock, identity, flavour, guidance, config, events, signing, streaming) and is
imported by
the flavour sequences on top (:mod:`~companion.link.params`,
:mod:`~companion.link.sequences`, :mod:`~companion.link.flight`), never the other way: it
offers the primitives (commands, modes, arming, the stream, parameter requests and the
PARAM_VALUE cache); the sequences that chain them per flavour live above it.

Contract
--------
``Link.open(url, sysid=None, ...)`` opens any endpoint pymavlink accepts (see
:mod:`companion.link.transport`) and speaks MAVLink 2 with the explicit ``ardupilotmega``
dialect as component 191 (MAV_COMP_ID_ONBOARD_COMPUTER), sending HEARTBEAT
``MAV_TYPE_ONBOARD_CONTROLLER`` at 1 Hz (of autopilot time, at least 1 Hz of host time).
One I/O thread receives, dispatches by message id (a table, not string compares), sends
heartbeats and runs the watchdogs; one stream thread calls the setpoint source and sends
setpoints. Other threads (the agent) call the blocking facade methods.

Identity
    The companion speaks as the system id of its autopilot. With ``sysid`` given, that one;
    with ``sysid=None`` the link *adopts* the system of the first autopilot HEARTBEAT it hears
    (component ``autopilot_component``, type not GCS / onboard controller / gimbal / ADS-B /
    camera; :mod:`companion.link.identity`); until then its own HEARTBEATs go out as system
    255 (so an autopilot that waits to hear from a client, e.g. behind ``udpout:``, starts
    talking). :meth:`Link.wait_ready` of an adopting link listens ``identify_host_s`` host
    seconds past the first autopilot HEARTBEAT, and raises :class:`LinkError` naming every
    system it heard when more than one autopilot answers on the URL ("two autopilots answer
    on udpin:...: system 1 (ArduPilot) and system 2 (PX4); pick one with --sysid"); with
    ``sysid`` given and only other systems heard, its error names them too.

In
    Autopilot telemetry: HEARTBEAT (flavour, armed, mode), SYS_STATUS (pre-arm health),
    SYSTEM_TIME (mission clock), GLOBAL_POSITION_INT (pose), LOCAL_POSITION_NED (PX4 local
    origin), ATTITUDE, VFR_HUD, SCALED_PRESSURE (the air's density: true over equivalent
    airspeed), HOME_POSITION, COMMAND_ACK, STATUSTEXT, PARAM_VALUE. Only packets of system
    ``sysid``, component ``autopilot_component`` are accepted; anything else -- other
    systems, bad CRC, random bytes, unknown ids, unsigned packets while signing is on -- is
    dropped and counted (:attr:`Link.counters`), never raised. A well-formed MAVLink 2
    packet of any other type is dropped from its header and CRC alone, before pymavlink
    decodes it (``rx_filtered``; with signing on every packet is decoded, so that an
    unsigned one is counted as refused).

    The streams are asked for with MAV_CMD_SET_MESSAGE_INTERVAL
    (:func:`telemetry_intervals_s`): the pose (GLOBAL_POSITION_INT, ATTITUDE) at
    ``telemetry_hz`` of autopilot time but at most ``telemetry_max_host_hz`` of host time (a
    SITL at speed-up S would otherwise send ``S * telemetry_hz`` per host second), the slow
    ones (SYSTEM_TIME, SYS_STATUS, VFR_HUD, SCALED_PRESSURE, LOCAL_POSITION_NED: clock
    offset, pre-arm, airspeed, density, the constant local origin) at most
    ``_SLOW_MAX_HOST_HZ``. They are asked for again when the clock's rate has moved by more
    than ``_RATE_REQUEST_FACTOR`` from the one they were computed for, and after a link
    loss.
Out
    Setpoints from ``source(t_s)`` at ``rate_hz`` per autopilot second (default 20 Hz, at
    most ``max_host_rate_hz`` per host second; PX4's stamped ones at most
    ``stamped_max_host_hz``: :func:`~companion.link.streaming.stream_period_s`):

    - PX4 / GENERIC: SET_POSITION_TARGET_LOCAL_NED with position, velocity, yaw, yaw rate;
    - ARDUPILOT (GUIDED 15): SET_ATTITUDE_TARGET (roll only: a bank angle) +
      MAV_CMD_GUIDED_CHANGE_SPEED (43000) from a cross-track / along-track law, with
      MAV_CMD_GUIDED_CHANGE_HEADING (43002, course over ground) as the fallback ArduPlane
      holds when the bank stream stops (:mod:`companion.link.guidance` says why a bank and
      not a course alone, nor DO_REPOSITION lead points).

Watchdogs (not blind re-sending)
    - The stream sends only *fresh* setpoints. When the source raises, returns None or
      returns a setpoint whose ``t_s`` does not advance for ``stall_timeout_s`` of mission
      time (and ``stall_min_host_s`` of host time) -- or hangs inside the call -- the I/O
      thread stops the stream, reports STREAM_STALLED and, if the vehicle is in the
      companion's control mode, commands the flavour's LOITER (re-sent until the HEARTBEAT
      shows it), reporting LOITER_COMMANDED. :meth:`Link.close` hands back the same way.
    - No autopilot HEARTBEAT for ``link_timeout_s`` host seconds (scaled up when the
      autopilot runs slower than real time) => LINK_LOST (event + log). The next HEARTBEAT
      => LINK_RESTORED: the clock's rate is re-estimated, telemetry re-requested and, if the
      autopilot's own failsafe left the control mode during the outage while a stream is
      active, the control mode is requested again (``auto_reengage``). A mode change while
      the link is up (a pilot taking over) is reported as CONTROL_LOST and never overridden.

Parameters
    :meth:`Link.request_param` sends PARAM_REQUEST_READ by name (``param_index`` -1, the id
    NUL-padded to 16 characters); every PARAM_VALUE of the autopilot lands, decoded for the
    flavour (:func:`~companion.link.flavour.decode_param_value`), in a cache read with
    :meth:`Link.param`. Retries and timeouts are the caller's
    (:func:`companion.link.params.read_params`).

Signing
    With ``signing_key`` (see :func:`companion.link.signing.load_signing_key`) every outgoing
    packet is signed and every incoming packet without a valid signature is refused.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import select
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self

import msgspec
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

from companion.link.clock import MissionClock
from companion.link.config import LinkConfig, LinkError
from companion.link.events import EventKind, LinkEvent
from companion.link.flavour import (
    MODES,
    Flavour,
    ModeSpec,
    detect_flavour,
    heartbeat_custom_mode,
    mode_by_name,
    mode_name,
)
from companion.link.guidance import (
    WindEstimator,
    ned_yaw_to_enu_heading,
    tas_per_eas_from_pressure,
)
from companion.link.identity import Identity
from companion.link.signing import enable_signing
from companion.link.streaming import (
    SetpointSource,
    SetpointStreamer,
    TrackingError,
)
from companion.link.telemetry import (
    AutopilotStatus,
    Geodetic,
    LinkCounters,
    ParamValue,
    VehicleState,
    param_value_from_message,
    vehicle_state_from_global_position,
)
from companion.link.transport import Transport, open_transport
from companion.priority import prioritise_this_thread

__all__ = ["Link", "LinkConfig", "LinkError", "SetpointSource", "TrackingError",
           "telemetry_intervals_s"]

log = logging.getLogger(__name__)

COMPONENT_ID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
#: The companion's system id while it has not yet adopted its autopilot's.
UNADOPTED_SYSID = 255
_PARAM_ID_LEN = 16
_PREARM_BIT = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
_ARMED_FLAG = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
_NOT_AUTOPILOTS = {
    mavlink2.MAV_TYPE_GCS,
    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink2.MAV_TYPE_GIMBAL,
    mavlink2.MAV_TYPE_ADSB,
    mavlink2.MAV_TYPE_CAMERA,
}
_ACK_OK = {mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS}
_MODE_RETRY_S = 1.0
_RECENT_STATES = 2048  # states kept for states_since (minutes of telemetry at 10 Hz)
_MODE_GIVE_UP_S = 15.0
#: Host seconds between two set_mode attempts the autopilot answered TEMPORARILY_REJECTED.
_MODE_REJECTED_RETRY_S = 0.2
#: Host rate cap of the slow telemetry streams (clock offset, pre-arm, airspeed, origin).
_SLOW_MAX_HOST_HZ = 2.0
#: The streams are asked for again when the clock's rate moved by more than this factor.
_RATE_REQUEST_FACTOR = 1.5
_V2_MARKER = mavlink2.PROTOCOL_MARKER_V2
_V2_MIN_LEN = mavlink2.HEADER_LEN_V2 + 2  # header and CRC, empty payload
_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED


def telemetry_intervals_s(config: LinkConfig, flavour: Flavour,
                          rate: float) -> dict[int, float]:
    """Message id -> the interval (autopilot seconds) the link asks for, at clock ``rate``.

    Each stream runs at its rate of autopilot time, bounded in host time: at ``rate``
    autopilot seconds per host second, an interval is at least ``rate / cap`` (cap
    ``config.telemetry_max_host_hz`` for the pose, ``_SLOW_MAX_HOST_HZ`` for the others).

    Examples
    --------
    >>> cfg = LinkConfig(telemetry_hz=10.0, telemetry_max_host_hz=25.0)
    >>> ivs = telemetry_intervals_s(cfg, Flavour.PX4, 10.0)
    >>> ivs[mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]  # 2.5 Hz of a speed-up-10 SITL
    0.4
    >>> telemetry_intervals_s(cfg, Flavour.PX4, 1.0)[mavlink2.MAVLINK_MSG_ID_ATTITUDE]
    0.1
    """
    rate = max(rate, 1e-3)

    def interval(hz: float, cap_host_hz: float) -> float:
        return max(1.0 / hz, rate / cap_host_hz)

    pose = interval(config.telemetry_hz, config.telemetry_max_host_hz)
    return {
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: pose,
        mavlink2.MAVLINK_MSG_ID_ATTITUDE: pose,  # turn rate and yaw for the next position
        mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: interval(1.0, _SLOW_MAX_HOST_HZ),
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS: interval(1.0, _SLOW_MAX_HOST_HZ),
        mavlink2.MAVLINK_MSG_ID_VFR_HUD: interval(2.0, _SLOW_MAX_HOST_HZ),
        # the static pressure: the air's density for the wind estimate's prior on TAS / EAS
        mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE: interval(1.0, _SLOW_MAX_HOST_HZ),
        # PX4: the local origin (constant, smoothed over samples); ArduPilot: not used, and
        # asked for slowly so that it is not streamed at its default rate
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: interval(
            1.0 if flavour is not Flavour.ARDUPILOT else 0.2, _SLOW_MAX_HOST_HZ),
    }


@dataclass
class _ModeRequest:
    spec: ModeSpec
    started_host_s: float
    last_sent_host_s: float = -math.inf
    reason: str = ""


class Link:
    """MAVLink link from the companion to one autopilot (see the module docstring).

    Use :meth:`open`; the constructor takes an already open :class:`Transport`.
    """

    def __init__(
        self,
        transport: Transport,
        sysid: int | None = None,
        *,
        url: str = "",
        home: Geodetic | None = None,
        signing_key: bytes | None = None,
        config: LinkConfig | None = None,
        on_event: Callable[[LinkEvent], None] | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self._transport = transport
        self.url = url or "the link"
        self._identity = Identity(sysid, self.url)
        self.config = config or LinkConfig()
        self._monotonic = monotonic
        self._on_event = on_event
        self.events: queue.Queue[LinkEvent] = queue.Queue(maxsize=10_000)
        self.clock = MissionClock(monotonic, offset_s=self.config.clock_offset_s)
        self._home = home
        self._home_from_autopilot = home is None
        self._lock = threading.RLock()
        self._tx_lock = threading.Lock()
        self._acks: dict[int, tuple[int, float]] = {}
        self._params: dict[str, ParamValue] = {}
        self._ack_cond = threading.Condition(self._lock)
        self._counters = LinkCounters()
        own = sysid if sysid is not None else UNADOPTED_SYSID
        self._tx = mavlink2.MAVLink(None, srcSystem=own, srcComponent=COMPONENT_ID)
        self._rx = mavlink2.MAVLink(None, srcSystem=own, srcComponent=COMPONENT_ID)
        self._rx.robust_parsing = True
        self.signing = signing_key is not None
        if signing_key is not None:
            enable_signing(self._tx, self._rx, signing_key, wall_clock())
        self._status: AutopilotStatus | None = None
        self._state: VehicleState | None = None
        self._recent: deque[VehicleState] = deque(maxlen=_RECENT_STATES)
        self._airspeed_mps = math.nan
        self._tas_per_eas_prior = 1.0  # from SCALED_PRESSURE; 1 until (or unless) reported
        self._wind = WindEstimator()
        self._turn_rate_rad_s = math.nan
        self._heading_att_rad: float | None = None
        self._local_origin_en: tuple[float, float] | None = None
        self._last_hb_host_s: float | None = None
        self._lost = False
        self._telemetry_rate: float | None = None  # the clock rate the streams were asked for
        self._mode_request: _ModeRequest | None = None
        self._closing = threading.Event()
        self._handlers: dict[int, Callable[[Any, float], None]] = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink2.MAVLINK_MSG_ID_SYS_STATUS: self._on_sys_status,
            mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: self._on_system_time,
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._on_global_position,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._on_local_position,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE: self._on_attitude,
            mavlink2.MAVLINK_MSG_ID_VFR_HUD: self._on_vfr_hud,
            mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE: self._on_scaled_pressure,
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION: self._on_home_position,
            mavlink2.MAVLINK_MSG_ID_COMMAND_ACK: self._on_command_ack,
            mavlink2.MAVLINK_MSG_ID_STATUSTEXT: self._on_statustext,
            mavlink2.MAVLINK_MSG_ID_PARAM_VALUE: self._on_param_value,
        }
        self._frame_ids = frozenset(self._handlers)  # decoded; other types are filtered
        self._io_thread = threading.Thread(target=self._io_loop, name=f"link-io-{url or sysid}",
                                           daemon=True)
        self._streamer = SetpointStreamer(self, monotonic=monotonic)
        self._io_thread.start()

    # ==================================================================================
    # facade
    # ==================================================================================
    @classmethod
    def open(
        cls,
        url: str,
        sysid: int | None = None,
        *,
        baud: int = 115200,
        home: Geodetic | None = None,
        signing_key: bytes | None = None,
        config: LinkConfig | None = None,
        on_event: Callable[[LinkEvent], None] | None = None,
    ) -> Self:
        """Open ``url`` (udpin:/udpout:/tcp:/serial device) as component 191 of the autopilot.

        Parameters
        ----------
        url : str
            pymavlink connection string, e.g. ``udpout:127.0.0.1:14550``, ``tcp:host:5760``,
            ``/dev/ttyACM0`` (with ``baud``).
        sysid : int, optional
            The autopilot's (and so the companion's) MAVLink system id; None (default):
            adopt the system of the autopilot that answers on ``url`` (module docstring).
        home : Geodetic, optional
            The mission home that ENU positions are measured from; default: the autopilot's
            HOME_POSITION.
        signing_key : bytes, optional
            32-byte MAVLink 2 signing key; unsigned incoming packets are then refused.
        config : LinkConfig, optional
        on_event : callable, optional
            Called (on the link's threads: keep it short) with every :class:`LinkEvent`, in
            addition to :attr:`events`.
        """
        transport = open_transport(url, baud=baud, sysid=sysid or UNADOPTED_SYSID,
                                   component=COMPONENT_ID)
        return cls(transport, sysid, url=url, home=home, signing_key=signing_key, config=config,
                   on_event=on_event)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, *, hand_back: bool = True, hand_back_timeout_s: float = 2.0) -> None:
        """Stop streaming and shut down.

        With ``hand_back`` and the vehicle in the companion's control mode, LOITER is
        requested first and the HEARTBEAT awaited (at most ``hand_back_timeout_s``), so an
        ArduPlane is not left holding the last course forever.
        """
        if self._closing.is_set():
            return
        in_control = self.in_control()
        self._streamer.close()
        if hand_back and in_control:
            spec = MODES[self._flavour_or_generic()]["loiter"]
            self._request_mode(spec, "close")
            want = heartbeat_custom_mode(self._flavour_or_generic(), spec)
            self._send_mode(spec)
            self.wait_for(lambda: self._mode_is(want), hand_back_timeout_s)
        self._closing.set()
        if self._io_thread is not threading.current_thread():
            self._io_thread.join(timeout=2.0)
        self._transport.close()

    @property
    def flavour(self) -> Flavour | None:
        """The autopilot's flavour, once its HEARTBEAT was seen."""
        status = self._status
        return status.flavour if status else None

    @property
    def status(self) -> AutopilotStatus | None:
        """Latest HEARTBEAT / SYS_STATUS summary."""
        return self._status

    @property
    def state(self) -> VehicleState | None:
        """Latest vehicle state (ENU from the mission home), or None before the first one."""
        return self._state

    def states_since(self, t_s: float) -> list[VehicleState]:
        """The states newer than mission time ``t_s``, oldest first, of the last
        ``_RECENT_STATES`` received: a consumer that was busy (planning an epoch) replays what
        it missed, so nothing it watches for (a boundary crossed and left) falls between
        two looks."""
        with self._lock:
            out = []
            for state in reversed(self._recent):
                if state.t_s <= t_s:
                    break
                out.append(state)
        return out[::-1]

    @property
    def home(self) -> Geodetic | None:
        """The geodetic origin of the ENU positions."""
        return self._home

    @property
    def link_lost(self) -> bool:
        """True while the autopilot's HEARTBEAT is missing."""
        return self._lost

    @property
    def streaming(self) -> bool:
        """True while a setpoint source is active."""
        return self._streamer.active

    @property
    def tracking(self) -> TrackingError | None:
        """Cross/along-track error of the vehicle against the reference at the last tick."""
        return self._streamer.tracking

    @property
    def wind(self) -> WindEstimator:
        """The wind (and true over reported airspeed) fitted to telemetry in flight (every
        mode: GLOBAL_POSITION_INT's velocity, its heading, VFR_HUD's airspeed)."""
        return self._wind

    @property
    def course_lag_s(self) -> float:
        """ArduPilot: the autopilot's course-hold lag as estimated in flight (s)."""
        return self._streamer.course_lag_s

    @property
    def local_origin_en(self) -> tuple[float, float] | None:
        """The autopilot's LOCAL_NED origin in mission ENU metres (None: not yet seen)."""
        return self._local_origin_en

    @property
    def counters(self) -> LinkCounters:
        """A copy of the packet counters."""
        with self._lock:
            return msgspec.structs.replace(self._counters, tx_setpoints=self._streamer.sent)

    @property
    def sysid(self) -> int:
        """The autopilot's (and so the companion's) system id; 0 until adopted."""
        return self._identity.sysid

    @property
    def sysid_pinned(self) -> bool:
        """True when the system id was given, False when it is adopted."""
        return self._identity.pinned

    @property
    def heard_autopilots(self) -> dict[int, Flavour]:
        """Every autopilot system whose HEARTBEAT arrived on this URL, with its flavour."""
        with self._lock:
            return self._identity.heard

    def wait_ready(self, timeout_s: float = 30.0, *, require_unix_time: bool = True) -> Flavour:
        """Block until HEARTBEAT, clock (rate and, by default, Unix time) and position are in.

        The Unix time (SYSTEM_TIME.time_unix_usec, GPS time on a real autopilot) is the
        time base vehicles share for a common TOT; without it :meth:`MissionClock.now` runs
        on the autopilot's boot time. A link that adopts its autopilot's system id also
        listens ``config.identify_host_s`` past the first autopilot HEARTBEAT for others.

        Raises
        ------
        LinkError
            If that does not happen within ``timeout_s`` host seconds (the message names
            what is missing), or when more than one autopilot answers on the URL and no
            ``sysid`` picked one (the message names each system heard).
        """
        def checks() -> list[tuple[str, bool]]:
            return [("heartbeat", self._status is not None),
                    ("listening for other autopilots", self._identity.settled(
                        self._monotonic(), self.config.identify_host_s)),
                    ("clock rate", self.clock.rate_known),
                    ("Unix time (no GPS time yet?)",
                     self.clock.has_unix or not require_unix_time),
                    ("position", self._state is not None)]

        ready = self.wait_for(lambda: all(ok for _, ok in checks()), timeout_s)
        with self._lock:
            problem = self._identity.problem()
        if problem is not None:
            raise LinkError(problem)
        if not ready:
            missing = [name for name, ok in checks() if not ok]
            raise LinkError(f"autopilot {self.sysid or '(none yet)'} on {self.url} not ready "
                            f"after {timeout_s} s: no {', '.join(missing)}")
        flavour = self.flavour
        assert flavour is not None
        return flavour

    def command_long(self, command: int, *params: float, timeout_s: float | None = None,
                     retries: int | None = None) -> int:
        """Send COMMAND_LONG (up to 7 params) and return the COMMAND_ACK result.

        Raises
        ------
        LinkError
            No COMMAND_ACK after all attempts.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))

        def build(confirmation: int) -> Any:
            return self._tx.command_long_encode(self.sysid, self.config.autopilot_component,
                                                command, confirmation, *p)

        return self._command(command, build, timeout_s, retries)

    def command_int(self, command: int, *, frame: int = mavlink2.MAV_FRAME_GLOBAL,
                    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                    x: int = 0, y: int = 0, z: float = 0.0, timeout_s: float | None = None,
                    retries: int | None = None) -> int:
        """Send COMMAND_INT and return the COMMAND_ACK result (see :meth:`command_long`)."""

        def build(_confirmation: int) -> Any:
            return self._tx.command_int_encode(self.sysid, self.config.autopilot_component,
                                               frame, command, 0, 0, *params, x, y, z)

        return self._command(command, build, timeout_s, retries)

    def set_mode(self, role_or_name: str, *, timeout_s: float = 5.0) -> None:
        """Put the autopilot in a mode: a role (control, loiter, takeoff, rtl) or a name.

        Waits for the HEARTBEAT to show it. Raises :class:`LinkError` otherwise.

        A MAV_RESULT_TEMPORARILY_REJECTED (PX4 refusing OFFBOARD while it does not yet see the
        setpoint stream) is retried every ``_MODE_REJECTED_RETRY_S`` host seconds, not at once: an
        autopilot is never flooded with mode commands.
        """
        spec = self._mode_spec(role_or_name)
        flavour = self._flavour_or_generic()
        want = heartbeat_custom_mode(flavour, spec)
        deadline = self._monotonic() + timeout_s
        while self._monotonic() < deadline:
            sent_at = self._monotonic()
            result = self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, spec.base_mode,
                                       spec.custom_mode, spec.custom_sub_mode,
                                       timeout_s=min(1.0, timeout_s))
            if result in _ACK_OK and self.wait_for(lambda: self._mode_is(want), 1.0):
                return
            if result not in _ACK_OK and result != mavlink2.MAV_RESULT_TEMPORARILY_REJECTED:
                raise LinkError(f"mode {spec.name} refused (MAV_RESULT {result})")
            pause = min(_MODE_REJECTED_RETRY_S - (self._monotonic() - sent_at),
                        deadline - self._monotonic())
            if pause > 0.0:
                self.wait_for(lambda: self._closing.is_set(), pause)
        raise LinkError(f"mode {spec.name} not reached within {timeout_s} s")

    def arm(self, *, timeout_s: float = 5.0) -> None:
        """Arm and wait for the HEARTBEAT to show it."""
        self._arm_disarm(True, timeout_s)

    def disarm(self, *, timeout_s: float = 5.0) -> None:
        """Disarm and wait for the HEARTBEAT to show it."""
        self._arm_disarm(False, timeout_s)

    def stream(self, source: SetpointSource, *, altitude_m: float,
               time_origin_s: float = 0.0) -> None:
        """Start (or replace) the setpoint stream.

        Parameters
        ----------
        source : callable
            ``source(t_s) -> setpoint | None`` with ``t_s = clock.now() - time_origin_s``;
            the setpoint needs ``t_s, east_m, north_m, heading_rad, speed_mps,
            turn_rate_rad_s`` (ENU, mission frame). It is called on the stream thread.
        altitude_m : float
            Flight altitude above the autopilot's home.
        time_origin_s : float, optional
            Subtracted from :meth:`MissionClock.now` before calling the source; the default
            0 hands the source the mission-clock time itself (the autopilot's Unix time).
        """
        self._streamer.start(source, altitude_m=altitude_m, time_origin_s=time_origin_s)
        self._emit(EventKind.STREAM_STARTED, f"rate {self.config.rate_hz} Hz")

    def stop_stream(self, *, loiter: bool = True) -> None:
        """Stop streaming; command LOITER if the vehicle is in the control mode and ``loiter``."""
        if self._streamer.stop():
            self._emit(EventKind.STREAM_STOPPED, "on request")
        if loiter and self.in_control():
            self._request_mode(MODES[self._flavour_or_generic()]["loiter"], "stop_stream")

    def set_param(self, name: str, value: float, *, timeout_s: float = 2.0) -> bool:
        """PARAM_SET ``name`` (REAL32) and wait for its PARAM_VALUE echo.

        Returns False (not an error) when no echo with that value came in time.
        """
        sent_at = self._monotonic()
        self.send(self._tx.param_set_encode(self.sysid, self.config.autopilot_component,
                                             name.encode("ascii"), float(value),
                                             mavlink2.MAV_PARAM_TYPE_REAL32))

        def echoed() -> bool:
            got = self._params.get(name)
            return got is not None and got.host_s >= sent_at and abs(got.value - value) < 1e-3

        return self.wait_for(echoed, timeout_s)

    def request_param(self, name: str) -> float:
        """Send PARAM_REQUEST_READ for ``name`` (by id: ``param_index`` -1); the host time sent.

        The answer (a PARAM_VALUE, if the autopilot has that parameter) lands in the cache
        read by :meth:`param`; an autopilot without it says nothing.

        Raises
        ------
        LinkError
            ``name`` is longer than MAVLink's 16-character ``param_id`` or not ASCII.
        """
        try:
            param_id = name.encode("ascii")
        except UnicodeEncodeError:
            raise LinkError(f"parameter name {name!r} is not ASCII") from None
        if not param_id or len(param_id) > _PARAM_ID_LEN:
            raise LinkError(f"parameter name {name!r}: 1 to {_PARAM_ID_LEN} characters")
        sent_at = self._monotonic()
        self.send(self._tx.param_request_read_encode(
            self.sysid, self.config.autopilot_component, param_id, -1))
        return sent_at

    def param(self, name: str) -> ParamValue | None:
        """The latest PARAM_VALUE of ``name`` the autopilot sent, or None."""
        with self._lock:
            return self._params.get(name)

    def streamed_for_s(self) -> float:
        """Autopilot seconds since the current stream's first setpoint was sent (0: none)."""
        return self._streamer.streamed_for_s()

    # ==================================================================================
    # commands
    # ==================================================================================
    def _command(self, command: int, build: Callable[[int], Any], timeout_s: float | None,
                 retries: int | None) -> int:
        timeout = self.config.command_timeout_s if timeout_s is None else timeout_s
        attempts = max(1, self.config.command_retries if retries is None else retries)
        for attempt in range(attempts):
            sent_at = self._monotonic()
            self.send(build(attempt))
            result = self._wait_ack(command, sent_at, timeout)
            if result is not None:
                return result
        raise LinkError(f"no COMMAND_ACK for command {command} after {attempts} attempts")

    def _wait_ack(self, command: int, sent_at: float, timeout_s: float) -> int | None:
        def acked() -> bool:
            return command in self._acks and self._acks[command][1] >= sent_at

        with self._ack_cond:
            if self._ack_cond.wait_for(acked, timeout_s):
                return self._acks[command][0]
        return None

    def _arm_disarm(self, arm: bool, timeout_s: float) -> None:
        result = self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)
        if result not in _ACK_OK:
            raise LinkError(f"{'arm' if arm else 'disarm'} refused (MAV_RESULT {result})")
        if not self.wait_for(lambda: bool(self._status and self._status.armed == arm), timeout_s):
            raise LinkError(f"autopilot did not report {'armed' if arm else 'disarmed'}")

    def _mode_spec(self, role_or_name: str) -> ModeSpec:
        flavour = self._flavour_or_generic()
        if role_or_name in MODES[flavour]:
            return MODES[flavour][role_or_name]
        spec = mode_by_name(flavour, role_or_name)
        if spec is None:
            raise LinkError(f"unknown mode {role_or_name!r} for {flavour.value}")
        return spec

    def _send_mode(self, spec: ModeSpec) -> None:
        """Fire-and-forget MAV_CMD_DO_SET_MODE (used by the I/O thread: no ack wait)."""
        self.send(self._tx.command_long_encode(
            self.sysid, self.config.autopilot_component, mavlink2.MAV_CMD_DO_SET_MODE, 0,
            spec.base_mode, spec.custom_mode, spec.custom_sub_mode, 0, 0, 0, 0))

    def _request_mode(self, spec: ModeSpec, reason: str) -> None:
        """Ask for a mode and keep asking (each second) until the HEARTBEAT shows it."""
        with self._lock:
            self._mode_request = _ModeRequest(spec, self._monotonic(), reason=reason)

    def _service_mode_request(self, host_s: float) -> None:
        req = self._mode_request
        if req is None:
            return
        flavour = self._flavour_or_generic()
        if self._mode_is(heartbeat_custom_mode(flavour, req.spec)):
            self._mode_request = None
            return
        if host_s - req.started_host_s > _MODE_GIVE_UP_S:
            log.error("autopilot %d never reached mode %s", self.sysid, req.spec.name)
            self._mode_request = None
            return
        if host_s - req.last_sent_host_s >= _MODE_RETRY_S and not self._lost:
            req.last_sent_host_s = host_s
            self._send_mode(req.spec)

    # ==================================================================================
    # sending
    # ==================================================================================
    def send(self, msg: Any) -> None:
        """Pack (signed when signing is on) and send one MAVLink message object."""
        with self._tx_lock:
            buf = msg.pack(self._tx)
            self._tx.seq = (self._tx.seq + 1) % 256
            self._transport.write(bytes(buf))
        with self._lock:
            self._counters.tx_messages += 1

    def _send_heartbeat(self) -> None:
        self.send(self._tx.heartbeat_encode(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE))

    def _request_telemetry(self) -> None:
        rate = self.clock.rate if self.clock.rate_known else 1.0
        self._telemetry_rate = rate
        intervals = telemetry_intervals_s(self.config, self._flavour_or_generic(), rate)
        for msg_id, interval_s in intervals.items():
            self.send(self._tx.command_long_encode(
                self.sysid, self.config.autopilot_component,
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_s * 1e6, 0, 0, 0, 0,
                0))
        self.send(self._tx.command_long_encode(
            self.sysid, self.config.autopilot_component, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))

    def _check_telemetry_rate(self) -> None:
        """Ask for the streams again when the clock's rate left the band they were set for."""
        asked = self._telemetry_rate
        if asked is None or self._lost or not self.clock.rate_known:
            return
        ratio = max(self.clock.rate, 1e-3) / asked
        if not 1.0 / _RATE_REQUEST_FACTOR <= ratio <= _RATE_REQUEST_FACTOR:
            self._request_telemetry()

    # ==================================================================================
    # I/O thread
    # ==================================================================================
    def _io_loop(self) -> None:
        prioritise_this_thread()  # telemetry feeds the clock the stream runs on
        next_hb = self._monotonic()
        backoff_until = -math.inf
        while not self._closing.is_set():
            host = self._monotonic()
            if host >= next_hb:
                self._send_heartbeat()
                period = 1.0 / (self.config.heartbeat_hz * max(self.clock.rate, 1.0))
                next_hb = host + period
            timeout = max(0.0, min(next_hb - host, 0.05))
            if host < backoff_until:
                self._closing.wait(timeout)
            else:
                try:
                    self._receive(timeout)
                except Exception as exc:  # a transport hiccup must not kill the link
                    log.warning("link %d receive error: %s", self.sysid, exc)
                    backoff_until = self._monotonic() + 0.5
            self._periodic(self._monotonic())

    def _receive(self, timeout_s: float) -> None:
        fd = self._transport.fileno()
        if fd is None:
            self._closing.wait(min(timeout_s, 0.005))
        else:
            readable, _, _ = select.select([fd], [], [], timeout_s)
            if not readable:
                return
        for _ in range(256):  # drain what is there, bounded
            data = self._transport.recv()
            if not data:
                return
            self._parse(data, self._monotonic())

    def _parse(self, data: bytes, host_s: float) -> None:
        if self._rx.buf_len() == 0:
            data = self._take_frames(data, host_s)
            if not data:
                return
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # robust parsing should not raise; count it if it does
            msgs = []
            self._drop_partial()
        if self._transport.datagram and self._rx.buf_len() > 0:
            # MAVLink over UDP never splits a packet across datagrams: a partial packet
            # left over is garbage, and keeping it would swallow the next datagram
            self._drop_partial()
        for msg in msgs:
            self._accept(msg, host_s)

    def _take_frames(self, data: bytes, host_s: float) -> bytes:
        """Handle the whole MAVLink 2 packets at the start of ``data``; the rest is returned.

        A packet of a type the link uses is decoded directly (pymavlink's ``decode``: CRC,
        signature, fields), one of another type with a valid CRC is dropped undecoded
        (``rx_filtered``). At the first byte that does not start a whole, well-flagged
        packet of a known type the rest is left to pymavlink's parser (it resynchronises
        and counts what is wrong), as it is when signing is on.
        """
        i, n = 0, len(data)
        wanted, decode_all = self._frame_ids, self.signing
        filtered = 0
        while n - i >= _V2_MIN_LEN and data[i] == _V2_MARKER:
            flags = data[i + 2]
            if flags & ~_SIGNED:
                break
            end = i + _V2_MIN_LEN + data[i + 1] + (
                mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN if flags & _SIGNED else 0)
            if end > n:
                break
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            if msg_id in wanted or decode_all:
                try:
                    msg = self._rx.decode(bytearray(data[i:end]))
                except mavlink2.MAVError as exc:
                    msg = mavlink2.MAVLink_bad_data(bytearray(data[i:end]), exc.message)
                self._accept(msg, host_s)
            else:
                cls = mavlink2.mavlink_map.get(msg_id)
                crc_at = i + mavlink2.HEADER_LEN_V2 + data[i + 1]
                if cls is None or (data[crc_at] | data[crc_at + 1] << 8) != x25crc(
                        data[i + 1:crc_at] + bytes((cls.crc_extra,))).crc:
                    break  # unknown or corrupt: pymavlink's parser counts it
                filtered += 1
            i = end
        if filtered:
            with self._lock:
                self._counters.rx_filtered += filtered
        return data[i:]

    def _drop_partial(self) -> None:
        self._rx.buf = bytearray()
        self._rx.buf_index = 0
        self._rx.expected_length = mavlink2.HEADER_LEN_V1 + 2
        with self._lock:
            self._counters.rx_corrupt += 1

    def _accept(self, msg: Any, host_s: float) -> None:
        msg_id = msg.get_msgId()
        with self._lock:
            if msg_id == mavlink2.MAVLINK_MSG_ID_BAD_DATA:
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    self._counters.rx_unsigned_refused += 1
                else:
                    self._counters.rx_corrupt += 1
                return
            if msg_id == mavlink2.MAVLINK_MSG_ID_UNKNOWN:
                self._counters.rx_unknown += 1
                return
            if msg_id not in self._frame_ids:  # decoded by pymavlink's parser after all
                self._counters.rx_filtered += 1
                return
            if (msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT
                    and msg.get_srcComponent() == self.config.autopilot_component
                    and msg.type not in _NOT_AUTOPILOTS):
                self._hear_autopilot(msg.get_srcSystem(), msg.autopilot, host_s)
            if (msg.get_srcSystem() != self.sysid
                    or msg.get_srcComponent() != self.config.autopilot_component):
                self._counters.rx_foreign += 1
                return
            self._counters.rx_messages += 1
        handler = self._handlers.get(msg_id)
        if handler is None:
            return
        try:
            handler(msg, host_s)
        except Exception:  # a well-framed packet with absurd field values
            log.exception("link %d: cannot handle message id %d", self.sysid, msg_id)
            with self._lock:
                self._counters.rx_corrupt += 1

    def _hear_autopilot(self, sysid: int, autopilot: int, host_s: float) -> None:
        """Note an autopilot HEARTBEAT of any system; adopt the first one (lock held)."""
        flavour = detect_flavour(autopilot)
        heard = self._identity.hear(sysid, flavour, host_s)
        if heard == "adopted":
            self._tx.srcSystem = sysid  # from now on the companion speaks as its autopilot
            log.info("link on %s: adopted system %d (%s)", self.url, sysid, flavour.title)
        elif heard == "other":
            log.warning("link on %s: system %d (%s) also answers; it is ignored", self.url,
                        sysid, flavour.title)

    def _periodic(self, host_s: float) -> None:
        self._check_telemetry_rate()
        self._check_link(host_s)
        self._check_stream()
        self._service_mode_request(host_s)

    def _check_link(self, host_s: float) -> None:
        last = self._last_hb_host_s
        if last is None or self._lost:
            return
        limit = self.config.link_timeout_s * max(1.0, 1.0 / max(self.clock.rate, 1e-3))
        if host_s - last > limit:
            self._lost = True
            log.warning("link %d: autopilot heartbeat lost for %.1f s", self.sysid, host_s - last)
            self._emit(EventKind.LINK_LOST, f"no heartbeat for {host_s - last:.1f} s")

    def _check_stream(self) -> None:
        age = self._streamer.check_stall()
        if age is None:
            return
        self._emit(EventKind.STREAM_STALLED, f"no fresh setpoint for {age:.2f} s")
        if self.in_control():
            spec = MODES[self._flavour_or_generic()]["loiter"]
            self._send_mode(spec)
            self._request_mode(spec, "watchdog")
            self._emit(EventKind.LOITER_COMMANDED, f"{spec.name} after stall")

    # ==================================================================================
    # message handlers (I/O thread)
    # ==================================================================================
    def _on_heartbeat(self, msg: Any, host_s: float) -> None:
        if msg.type in _NOT_AUTOPILOTS:
            return
        prev = self._status
        flavour = detect_flavour(msg.autopilot)
        armed = bool(msg.base_mode & _ARMED_FLAG)
        status = AutopilotStatus(
            host_s=host_s, flavour=flavour, autopilot=msg.autopilot, vehicle_type=msg.type,
            armed=armed, custom_mode=msg.custom_mode,
            mode=mode_name(flavour, msg.custom_mode), system_status=msg.system_status,
            prearm_ok=prev.prearm_ok if prev else None)
        with self._lock:
            self._status = status
            self._last_hb_host_s = host_s
            restored = self._lost
            self._lost = False
            self._ack_cond.notify_all()
        if prev is None:
            self._emit(EventKind.FLAVOUR_DETECTED,
                       f"{flavour.value} (autopilot {msg.autopilot}, type {msg.type})")
            self._request_telemetry()
        if restored:
            self._on_restored(status)
        if prev is not None:
            self._report_changes(prev, status, restored)

    def _on_restored(self, status: AutopilotStatus) -> None:
        log.warning("link %d: autopilot heartbeat back (mode %s)", self.sysid, status.mode)
        self._emit(EventKind.LINK_RESTORED, f"mode {status.mode}")
        self.clock.resync()
        self._request_telemetry()
        control = MODES[status.flavour]["control"]
        if (self.config.auto_reengage and self._streamer.active and status.armed
                and status.custom_mode != heartbeat_custom_mode(status.flavour, control)):
            self._request_mode(control, "re-engage after link loss")

    def _report_changes(self, prev: AutopilotStatus, status: AutopilotStatus,
                        restored: bool) -> None:
        if prev.armed != status.armed:
            self._emit(EventKind.ARMED if status.armed else EventKind.DISARMED, status.mode)
        if prev.custom_mode == status.custom_mode:
            return
        self._emit(EventKind.MODE_CHANGED, f"{prev.mode} -> {status.mode}")
        control = heartbeat_custom_mode(status.flavour, MODES[status.flavour]["control"])
        if status.custom_mode == control:
            self._emit(EventKind.CONTROL_ENGAGED, status.mode)
        elif prev.custom_mode == control and not restored and self._mode_request is None:
            self._emit(EventKind.CONTROL_LOST, f"autopilot now in {status.mode}")

    def _on_sys_status(self, msg: Any, host_s: float) -> None:
        ok = bool(msg.onboard_control_sensors_health & _PREARM_BIT)
        with self._lock:
            if self._status is not None:
                self._status = msgspec.structs.replace(self._status, prearm_ok=ok)
            self._ack_cond.notify_all()

    def _on_system_time(self, msg: Any, host_s: float) -> None:
        self.clock.observe_system_time(msg.time_unix_usec, msg.time_boot_ms, host_s)
        with self._lock:
            self._ack_cond.notify_all()

    def _on_global_position(self, msg: Any, host_s: float) -> None:
        self.clock.observe_boot(msg.time_boot_ms, host_s)
        if self._home is None:
            return
        state = vehicle_state_from_global_position(
            t_s=self.clock.to_unix_s(msg.time_boot_ms), lat_e7=msg.lat, lon_e7=msg.lon,
            alt_mm=msg.alt, relative_alt_mm=msg.relative_alt, vx_cms=msg.vx, vy_cms=msg.vy,
            vz_cms=msg.vz, hdg_cdeg=msg.hdg, home=self._home,
            heading_fallback_rad=self._heading_att_rad, airspeed_mps=self._airspeed_mps,
            turn_rate_rad_s=self._turn_rate_rad_s)
        with self._lock:
            prev, self._state = self._state, state
            self._recent.append(state)
            self._ack_cond.notify_all()
        if prev is not None and 0.0 < state.t_s - prev.t_s < 2.0:
            self._wind.update(state.vel_east_mps, state.vel_north_mps, state.airspeed_mps,
                              state.heading_rad, state.t_s - prev.t_s,
                              prior_k=self._tas_per_eas_prior)

    def _on_local_position(self, msg: Any, host_s: float) -> None:
        state = self._state
        if state is None:
            return
        dt = self.clock.to_unix_s(msg.time_boot_ms) - state.t_s
        if abs(dt) > 0.5:
            return
        # the global fix moved to the local sample's instant: no bias from pairing them
        offset = (state.east_m + state.vel_east_mps * dt - msg.y,
                  state.north_m + state.vel_north_mps * dt - msg.x)
        old = self._local_origin_en
        if old is not None:  # smooth over position noise
            offset = (0.9 * old[0] + 0.1 * offset[0], 0.9 * old[1] + 0.1 * offset[1])
        self._local_origin_en = offset

    def _on_attitude(self, msg: Any, host_s: float) -> None:
        self.clock.observe_boot(msg.time_boot_ms, host_s)
        self._heading_att_rad = ned_yaw_to_enu_heading(msg.yaw)
        self._turn_rate_rad_s = -float(msg.yawspeed)

    def _on_vfr_hud(self, msg: Any, host_s: float) -> None:
        self._airspeed_mps = float(msg.airspeed)

    def _on_scaled_pressure(self, msg: Any, host_s: float) -> None:
        self._tas_per_eas_prior = tas_per_eas_from_pressure(msg.press_abs)

    def _on_home_position(self, msg: Any, host_s: float) -> None:
        if self._home_from_autopilot:
            self._home = Geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)

    def _on_command_ack(self, msg: Any, host_s: float) -> None:
        with self._lock:
            self._acks[msg.command] = (msg.result, host_s)
            refused = msg.result not in _ACK_OK
            if refused:
                self._counters.acks_refused += 1
            self._ack_cond.notify_all()
        streamed = msg.command in (mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING,
                                   mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED)
        if refused and not streamed:
            self._emit(EventKind.COMMAND_REFUSED, f"command {msg.command} result {msg.result}")

    def _on_param_value(self, msg: Any, host_s: float) -> None:
        param = param_value_from_message(
            param_id=msg.param_id, param_value=msg.param_value, param_type=msg.param_type,
            param_index=msg.param_index, param_count=msg.param_count,
            flavour=self._flavour_or_generic(), host_s=host_s)
        with self._lock:
            self._params[param.name] = param
            self._ack_cond.notify_all()

    def _on_statustext(self, msg: Any, host_s: float) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8",
                                                                                 "replace")
        self._emit(EventKind.STATUSTEXT, text.rstrip("\x00"))

    # ==================================================================================
    # helpers
    # ==================================================================================
    def _flavour_or_generic(self) -> Flavour:
        return self.flavour or Flavour.GENERIC

    def _mode_is(self, custom_mode: int) -> bool:
        status = self._status
        return status is not None and status.custom_mode == custom_mode

    def in_control(self) -> bool:
        """True when the autopilot is armed and in the companion's control mode."""
        status = self._status
        if status is None or not status.armed:
            return False
        return self._mode_is(heartbeat_custom_mode(status.flavour,
                                                   MODES[status.flavour]["control"]))

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (woken by telemetry) until ``predicate()`` is true; False at the deadline.

        Host seconds; a condition wait with a deadline, never a fixed sleep.
        """
        deadline = self._monotonic() + timeout_s
        with self._ack_cond:
            while not predicate():
                remaining = deadline - self._monotonic()
                if remaining <= 0 or self._closing.is_set():
                    return predicate()
                self._ack_cond.wait(min(remaining, 0.05))
            return True

    def _emit(self, kind: EventKind, detail: str = "") -> None:
        t_s = self.clock.now() if self.clock.has_unix else math.nan
        event = LinkEvent(kind=kind, host_s=self._monotonic(), t_s=t_s, detail=detail)
        log.info("link %d: %s %s", self.sysid, kind.value, detail)
        with contextlib.suppress(queue.Full):
            self.events.put_nowait(event)
        if self._on_event is not None:
            try:
                self._on_event(event)
            except Exception:
                log.exception("link %d: event callback raised", self.sysid)

