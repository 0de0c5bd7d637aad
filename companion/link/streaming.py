"""The setpoint stream: one thread that samples the TG and sends what the flavour needs.

Contract
--------
:class:`SetpointStreamer` calls ``source(t_s)`` (``t_s = clock.now() - time_origin_s``) at
``rate_hz`` per autopilot second (at most ``max_host_rate_hz`` per host second, fewer for
the stamped setpoints of PX4: :func:`stream_period_s`) and sends

- PX4 / GENERIC: SET_POSITION_TARGET_LOCAL_NED (position, velocity, yaw, yaw rate; NED from
  the autopilot's local origin), stamped with the autopilot's boot time of the setpoint;
- ARDUPILOT, ``ardupilot_lateral = "roll"`` (default): SET_ATTITUDE_TARGET every tick
  (roll only: type_mask with the roll-rate bit clear, ArduPlane's "partial, including
  roll"; pitch and throttle stay with TECS) from
  :func:`~companion.link.guidance.bank_speed_command`, COMMAND_INT 43000 (airspeed, the wind
  fed forward by :class:`~companion.link.guidance.WindEstimator`) re-sent when it changes by
  more than a dead band or every ``refresh_s``, 43002 (the field's course, what ArduPlane
  holds if the bank stream stops for 3 s) every ``refresh_s``;
- ARDUPILOT, ``"course"``: COMMAND_INT 43002 (course over ground) + 43000 (airspeed) from
  :func:`~companion.link.guidance.course_speed_command`, re-sent when they change by more
  than a dead band or every ``refresh_s``, with the autopilot's course lag estimated in
  flight (:class:`~companion.link.guidance.CourseLagEstimator`);
- ARDUPILOT, both: 43001 (altitude, GLOBAL_RELATIVE_ALT_INT) every 5 ``refresh_s``.

Only *fresh* setpoints are sent: one whose ``t_s`` is later than the last one sent. The
owner's I/O thread calls :meth:`SetpointStreamer.check_stall` periodically; when no fresh
setpoint came for ``stall_timeout_s`` mission seconds and ``stall_min_host_s`` host seconds
(the source raised, returned None, froze
its time, or hangs inside the call) the stream is stopped there and then, and the owner hands
the vehicle back. A source still running when its stream was stopped has its result
discarded.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import msgspec
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link.clock import MissionClock
from companion.link.config import LinkConfig
from companion.link.flavour import Flavour
from companion.link.guidance import (
    CourseLagEstimator,
    CourseSpeed,
    SetpointLike,
    WindEstimator,
    bank_speed_command,
    course_speed_command,
    local_ned_target,
)
from companion.link.telemetry import VehicleState
from companion.priority import prioritise_this_thread

__all__ = [
    "SetpointSource",
    "SetpointStreamer",
    "StreamHost",
    "TrackingError",
    "stream_period_s",
]

log = logging.getLogger(__name__)

SetpointSource = Callable[[float], SetpointLike | None]

_LATE_TOLERANCE = 0.5  # a tick later than half a period re-anchors the schedule
_BANK_SHIFT_MAX_S = 10.0  # the bank law follows the path turns at most this far off its time
_ALTITUDE_REFRESH = 5  # ArduPlane: 43001 every 5 refresh periods
# position + velocity + yaw + yaw rate; accelerations ignored
_LOCAL_NED_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
#: SET_ATTITUDE_TARGET, roll only: ArduPlane forces the roll of ``q`` when the attitude or
#: the roll-rate bit is clear, and the pitch too when the attitude bit is (so: roll rate
#: clear, attitude ignored); throttle ignored
_ROLL_ONLY_MASK = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
)


class StreamHost(Protocol):
    """What the streamer needs from the link that owns it."""

    config: LinkConfig
    clock: MissionClock

    @property
    def sysid(self) -> int: ...
    @property
    def state(self) -> VehicleState | None: ...
    @property
    def flavour(self) -> Flavour | None: ...
    @property
    def local_origin_en(self) -> tuple[float, float] | None: ...
    @property
    def wind(self) -> WindEstimator: ...
    def send(self, msg: Any) -> None: ...
    def in_control(self) -> bool: ...


class TrackingError(msgspec.Struct, frozen=True):
    """Vehicle vs reference at one stream tick (metres; + cross = left, + along = ahead)."""

    t_s: float
    cross_track_m: float
    along_track_m: float


@dataclass
class _Stream:
    """One stream's state (guarded by ``SetpointStreamer._lock``)."""

    source: SetpointSource
    time_origin_s: float
    altitude_m: float
    last_fresh_t_s: float
    last_fresh_host_s: float
    first_sent_t_s: float | None = None
    last_sp_t_s: float = -math.inf
    sent: int = 0
    guidance: CourseSpeed | None = None  # last ArduPlane law step (carries the integral)
    guidance_t_s: float = 0.0
    last_course: CourseSpeed | None = None
    last_course_host_s: float = -math.inf
    last_speed_sent: float = math.nan
    last_speed_host_s: float = -math.inf
    last_alt_host_s: float = -math.inf


class SetpointStreamer:
    """Owns the stream thread (see the module docstring)."""

    def __init__(self, host: StreamHost, *,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self._host = host
        self._monotonic = monotonic
        self._lock = threading.Lock()
        self._stream: _Stream | None = None
        self._closing = threading.Event()
        self._wake = threading.Event()
        self._tracking: TrackingError | None = None
        self._course_lag = CourseLagEstimator(host.config.guidance.heading_lag_s)
        self._lag_sample_t_s = -math.inf
        self.sent = 0
        self._thread = threading.Thread(target=self._loop, name=f"link-stream-{host.sysid}",
                                        daemon=True)
        self._thread.start()

    # -- control (any thread) ------------------------------------------------------------
    @property
    def active(self) -> bool:
        """True while a source is streaming."""
        return self._stream is not None

    @property
    def tracking(self) -> TrackingError | None:
        """Vehicle vs reference at the last tick."""
        return self._tracking

    @property
    def course_lag_s(self) -> float:
        """ArduPilot: the autopilot's course-hold lag as estimated in flight (s)."""
        return self._course_lag.lag_s

    def start(self, source: SetpointSource, *, altitude_m: float, time_origin_s: float) -> None:
        """Start streaming ``source`` (replacing any current stream)."""
        stream = _Stream(source=source, time_origin_s=time_origin_s, altitude_m=altitude_m,
                         last_fresh_t_s=self._host.clock.now(),
                         last_fresh_host_s=self._monotonic())
        with self._lock:
            self._stream = stream
        self._wake.set()

    def stop(self) -> bool:
        """Stop streaming; True if a stream was active."""
        with self._lock:
            had = self._stream is not None
            self._stream = None
        return had

    def streamed_for_s(self) -> float:
        """Autopilot seconds since the current stream's first setpoint (0: none yet)."""
        with self._lock:
            first = self._stream.first_sent_t_s if self._stream is not None else None
        return 0.0 if first is None else self._host.clock.now() - first

    def check_stall(self) -> float | None:
        """Stop a stream that produced nothing fresh for too long; its age (mission s) if so.

        Too long = more than ``stall_timeout_s`` of mission time *and* more than
        ``stall_min_host_s`` of host time: at a high SITL speed-up a busy host must not
        look like a dead planner.
        """
        now, host = self._host.clock.now(), self._monotonic()
        cfg = self._host.config
        with self._lock:
            st = self._stream
            if (st is None or not now - st.last_fresh_t_s > cfg.stall_timeout_s
                    or not host - st.last_fresh_host_s > cfg.stall_min_host_s):
                return None
            self._stream = None
        return now - st.last_fresh_t_s

    def close(self) -> None:
        """Stop the stream and its thread."""
        self.stop()
        self._closing.set()
        self._wake.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    # -- stream thread -------------------------------------------------------------------
    def _loop(self) -> None:
        prioritise_this_thread()
        cfg, clock = self._host.config, self._host.clock
        next_tick = self._monotonic()
        while not self._closing.is_set():
            st = self._stream
            if st is None:
                self._wake.wait(0.1)
                self._wake.clear()
                next_tick = self._monotonic()
                continue
            self._tick(st)
            period = stream_period_s(cfg, self._host.flavour, clock.rate)
            next_tick += period
            host = self._monotonic()
            if next_tick < host + _LATE_TOLERANCE * period:
                # late (a busy host, a slow source): restart the schedule from now rather
                # than catch up with a burst of back-to-back setpoints
                next_tick = host + period
            self._closing.wait(max(0.0, next_tick - host))

    def _tick(self, st: _Stream) -> None:
        clock = self._host.clock
        try:
            sp = st.source(clock.now() - st.time_origin_s)
        except Exception:
            log.exception("link %d: setpoint source raised", self._host.sysid)
            return
        if sp is None:
            return
        with self._lock:
            if self._stream is not st:
                return  # stopped (or stalled) while the source ran
            if not sp.t_s > st.last_sp_t_s:
                return  # not fresh: never re-send a stale setpoint
            st.last_sp_t_s = sp.t_s
            st.last_fresh_t_s = now = clock.now()
            st.last_fresh_host_s = self._monotonic()
        if self._host.flavour is Flavour.ARDUPILOT:
            if self._host.config.ardupilot_lateral == "roll":
                ahead_s = self._bank_ahead_s(st, sp)
                self._send_ardupilot_bank(st, sp, self._preview(st, sp, ahead_s), now)
            else:
                lag_s = self._course_lag.lag_s
                self._send_ardupilot(st, sp, self._preview(st, sp, lag_s), now)
        else:
            self._send_local_ned(st, sp, now)
        with self._lock:
            st.sent += 1
            self.sent += 1
            if st.first_sent_t_s is None:
                st.first_sent_t_s = now

    def _send_local_ned(self, st: _Stream, sp: SetpointLike, now: float) -> None:
        host = self._host
        origin = host.local_origin_en or (0.0, 0.0)
        tgt = local_ned_target(sp, altitude_m=st.altitude_m, origin_east_m=origin[0],
                               origin_north_m=origin[1])
        # stamped on the autopilot's boot clock at the setpoint's own time, so an autopilot
        # that compares it with its time (the bundled SITL does) can undo the latency
        boot_s = host.clock.to_boot_s(sp.t_s + st.time_origin_s)
        boot_ms = int(max(boot_s, 0.0) * 1000) & 0xFFFFFFFF
        host.send(mavlink2.MAVLink_set_position_target_local_ned_message(
            boot_ms, host.sysid, host.config.autopilot_component, mavlink2.MAV_FRAME_LOCAL_NED,
            _LOCAL_NED_MASK, tgt.x_m, tgt.y_m, tgt.z_m, tgt.vx_mps, tgt.vy_mps, tgt.vz_mps,
            0.0, 0.0, 0.0, tgt.yaw_rad, tgt.yaw_rate_rad_s))
        self._record_tracking(sp, now)

    def _preview(self, st: _Stream, sp: SetpointLike, ahead_s: float) -> SetpointLike | None:
        """The reference ``ahead_s`` ahead (ArduPilot feed-forward), or None."""
        if not self._host.config.preview:
            return None
        try:
            return st.source(sp.t_s + ahead_s)
        except Exception:
            return None

    def _bank_ahead_s(self, st: _Stream, sp: SetpointLike) -> float:
        """How far ahead of ``sp`` the bank law's turn is taken: the roll lag, from where
        the vehicle is along the path rather than from where the reference is (a vehicle
        behind it, in a wind it cannot make good, turns where the path turns, not where
        the reference does), within ``_BANK_SHIFT_MAX_S``."""
        lag = self._host.config.guidance.roll_lag_s
        if st.guidance is None or not math.isfinite(st.guidance.along_track_m):
            return lag
        shift = st.guidance.along_track_m / max(sp.speed_mps, 1.0)
        return lag + min(max(shift, -_BANK_SHIFT_MAX_S), _BANK_SHIFT_MAX_S)

    def _send_ardupilot_bank(self, st: _Stream, sp: SetpointLike,
                             preview: SetpointLike | None, now_s: float) -> None:
        host, cfg = self._host, self._host.config
        state = host.state
        pos = self._predicted_position(now_s)
        if pos is None or state is None:
            return
        dt = min(max(now_s - state.t_s, 0.0), 1.0)
        turn = state.turn_rate_rad_s if math.isfinite(state.turn_rate_rad_s) else 0.0
        course = state.course_rad if state.ground_speed_mps > 1.0 else state.heading_rad
        prev = st.guidance
        wind = host.wind if cfg.wind_feedforward else None
        cmd = bank_speed_command(
            sp, pos[0], pos[1], course + turn * dt, state.ground_speed_mps, cfg.guidance,
            integral_rad=prev.integral_rad if prev else 0.0,
            along_integral_mps=prev.along_integral_mps if prev else 0.0,
            dt_s=sp.t_s - st.guidance_t_s if prev else 0.0, preview=preview,
            wind_en=wind.wind_en if wind is not None else None,
            tas_per_eas=wind.tas_per_eas if wind is not None else 1.0)
        st.guidance, st.guidance_t_s = cmd, sp.t_s
        self._tracking = TrackingError(sp.t_s, cmd.cross_track_m, cmd.along_track_m)
        boot_ms = int(max(host.clock.to_boot_s(host.clock.now()), 0.0) * 1000) & 0xFFFFFFFF
        half = 0.5 * cmd.roll_rad
        host.send(mavlink2.MAVLink_set_attitude_target_message(
            boot_ms, host.sysid, cfg.autopilot_component, _ROLL_ONLY_MASK,
            [math.cos(half), math.sin(half), 0.0, 0.0], 0.0, 0.0, 0.0, 0.0))
        now = self._monotonic()
        refresh = host.clock.host_seconds(cfg.refresh_s)
        if st.last_course is None or now - st.last_course_host_s >= refresh:
            host.send(_command_int(host, mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING,
                                   mavlink2.HEADING_TYPE_COURSE_OVER_GROUND,
                                   cmd.course_compass_deg, cmd.accel_limit_mps2))
            st.last_course, st.last_course_host_s = cmd, now
        self._send_speed_altitude(st, cmd, now, refresh)

    def _send_speed_altitude(self, st: _Stream, cmd: CourseSpeed, now: float,
                             refresh: float) -> None:
        host, cfg = self._host, self._host.config
        if (now - st.last_speed_host_s >= refresh
                or not abs(cmd.speed_mps - st.last_speed_sent) <= cfg.speed_deadband_mps):
            host.send(_command_int(host, mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED,
                                   mavlink2.SPEED_TYPE_AIRSPEED, cmd.speed_mps, 0.0))
            st.last_speed_sent, st.last_speed_host_s = cmd.speed_mps, now
        if now - st.last_alt_host_s >= _ALTITUDE_REFRESH * refresh:
            # held by ArduPlane, but a GUIDED re-entry (after a failsafe) forgets it
            host.send(_command_int(host, mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0.0, 0.0, 0.0,
                                   frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                   z=st.altitude_m))
            st.last_alt_host_s = now

    def _send_ardupilot(self, st: _Stream, sp: SetpointLike, preview: SetpointLike | None,
                        now_s: float) -> None:
        host, cfg = self._host, self._host.config
        pos = self._predicted_position(now_s)
        if pos is None:
            return
        self._observe_course_lag(st)
        prev = st.guidance
        state = host.state
        cmd = course_speed_command(
            sp, pos[0], pos[1], cfg.guidance,
            integral_rad=prev.integral_rad if prev else 0.0,
            along_integral_mps=prev.along_integral_mps if prev else 0.0,
            dt_s=sp.t_s - st.guidance_t_s if prev else 0.0,
            heading_lag_s=self._course_lag.lag_s, preview=preview,
            ground_speed_mps=state.ground_speed_mps if state is not None else None)
        st.guidance, st.guidance_t_s = cmd, sp.t_s
        self._tracking = TrackingError(sp.t_s, cmd.cross_track_m, cmd.along_track_m)
        now = self._monotonic()
        refresh = host.clock.host_seconds(cfg.refresh_s)
        last = st.last_course
        if (last is None or now - st.last_course_host_s >= refresh
                or abs(cmd.course_compass_deg - last.course_compass_deg) % 360.0
                > cfg.course_deadband_deg):
            host.send(_command_int(host, mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING,
                                   mavlink2.HEADING_TYPE_COURSE_OVER_GROUND,
                                   cmd.course_compass_deg, cmd.accel_limit_mps2))
            st.last_course, st.last_course_host_s = cmd, now
        self._send_speed_altitude(st, cmd, now, refresh)

    def _observe_course_lag(self, st: _Stream) -> None:
        """Feed the course-lag estimator with each new telemetry sample in GUIDED."""
        state = self._host.state
        if state is None or st.last_course is None or state.t_s <= self._lag_sample_t_s:
            return
        dt = state.t_s - self._lag_sample_t_s
        self._lag_sample_t_s = state.t_s
        if dt < 2.0 and state.ground_speed_mps > 1.0 and self._host.in_control():
            self._course_lag.update(st.last_course.course_rad, state.course_rad,
                                    state.turn_rate_rad_s, dt)

    def _predicted_position(self, now_s: float) -> tuple[float, float] | None:
        """The vehicle's ENU position at mission time ``now_s``, dead-reckoned from its last
        state (<= 1 s) along the arc of its turn rate (the telemetry may be a few samples
        per autopilot second)."""
        state = self._host.state
        if state is None:
            return None
        dt = min(max(now_s - state.t_s, 0.0), 1.0)
        ve, vn, w = state.vel_east_mps, state.vel_north_mps, state.turn_rate_rad_s
        if math.isfinite(w) and abs(w * dt) > 1e-6:
            along, side = math.sin(w * dt) / w, (1.0 - math.cos(w * dt)) / w
        else:
            along, side = dt, 0.0
        return (state.east_m + ve * along - vn * side, state.north_m + vn * along + ve * side)

    def _record_tracking(self, sp: SetpointLike, now_s: float) -> None:
        pos = self._predicted_position(now_s)
        if pos is None:
            return
        c, s = math.cos(sp.heading_rad), math.sin(sp.heading_rad)
        de, dn = pos[0] - sp.east_m, pos[1] - sp.north_m
        self._tracking = TrackingError(sp.t_s, -de * s + dn * c, de * c + dn * s)


def stream_period_s(config: LinkConfig, flavour: Flavour | None, rate: float) -> float:
    """Host seconds between two setpoints at clock ``rate`` (autopilot s per host s).

    ``rate_hz`` per autopilot second, at most ``max_host_rate_hz`` per host second for
    ArduPilot (its course law), ``stamped_max_host_hz`` for the stamped setpoints of PX4 /
    GENERIC but never fewer than ``stamped_min_hz`` per autopilot second.

    Examples
    --------
    >>> cfg = LinkConfig(rate_hz=20.0)
    >>> round(1.0 / stream_period_s(cfg, Flavour.ARDUPILOT, 10.0))  # 20 Hz of its time
    200
    >>> round(1.0 / stream_period_s(cfg, Flavour.PX4, 10.0))  # 5 Hz of its time
    50
    >>> round(1.0 / stream_period_s(cfg, Flavour.PX4, 1.0))
    20
    """
    rate = max(rate, 1e-3)
    hz = config.rate_hz * rate
    if flavour is Flavour.ARDUPILOT:
        return 1.0 / min(hz, config.max_host_rate_hz)
    floor = min(config.stamped_min_hz, config.rate_hz) * rate
    return 1.0 / max(min(hz, config.stamped_max_host_hz), floor)


def _command_int(host: StreamHost, command: int, p1: float, p2: float, p3: float, *,
                 frame: int = mavlink2.MAV_FRAME_GLOBAL, z: float = 0.0) -> Any:
    return mavlink2.MAVLink_command_int_message(
        host.sysid, host.config.autopilot_component, frame, command, 0, 0, p1, p2, p3, 0, 0,
        0, z)


