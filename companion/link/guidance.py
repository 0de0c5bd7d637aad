"""Pure setpoint conversions: TG reference -> what each autopilot flavour is sent.

Contract
--------
Input: a trajectory-generator setpoint at mission time t (any object with ``t_s``,
``east_m``, ``north_m``, ``heading_rad`` (ENU: 0 = east, counter-clockwise), ``speed_mps``,
``turn_rate_rad_s``; :class:`SetpointLike`), plus, for ArduPilot, the vehicle's ENU state.

- :func:`local_ned_target` (PX4 / generic): position, velocity, yaw and yaw rate for
  SET_POSITION_TARGET_LOCAL_NED. ENU -> NED: ``x = north``, ``y = east``, ``z = -up``,
  ``yaw_ned = pi/2 - heading_enu``, ``yaw_rate_ned = -turn_rate_enu``.
- :func:`course_speed_command` (ArduPlane GUIDED): the course over ground and airspeed to
  send as MAV_CMD_GUIDED_CHANGE_HEADING (43002, ``HEADING_TYPE_COURSE_OVER_GROUND``) and
  MAV_CMD_GUIDED_CHANGE_SPEED (43000).

Why heading + speed for ArduPlane, not DO_REPOSITION lead points
-----------------------------------------------------------------
ArduPlane ignores the latitude/longitude of SET_POSITION_TARGET_GLOBAL_INT. DO_REPOSITION
makes it fly its own straight "direct to" line from wherever it is to the point, at its own
cruise airspeed, then circle the point; it carries no timing, and every DO_REPOSITION cancels
the held GUIDED_CHANGE_* commands. The paper's TG reference is a *trajectory* (a position
that moves in time; TOT depends on being at it on time), so the companion must close the
loop on both the cross-track and the along-track error. Course + speed commands give it both
handles directly, at the stream rate:

- lateral: a vector-field path-following law around the reference's tangent line,
  ``chi_cmd = psi_r - atan(e_cross / L) + omega_r * tau + I``, with look-ahead
  ``L = max(V_r * lookahead_s, lookahead_min_m)``. For a straight reference this field is
  globally convergent (any start turns toward the line and the approach angle shrinks as
  the error does, never overshooting 90 degrees); ``omega_r * tau`` is the TG's feed-forward
  turn rate times the autopilot's heading lag (or, with a preview, the heading change of
  the reference over the next ``tau``), so turns are not entered late; ``I`` is a
  slow, clamped integral of the cross-track error (``dI/dt = -e_cross / (L * integral_s)``,
  only while ``|e_cross| < L``), which removes the steady offset in a constant-rate turn;
- the autopilot's course lag ``tau`` is not known to the companion (ArduPlane's depends on
  its tuning), so :class:`CourseLagEstimator` measures it in flight: it fits the
  first-order course-hold model ``omega = (chi_cmd - chi) / tau`` to telemetry (course,
  turn rate) and the commands in force, using only informative, unsaturated samples;
- longitudinal: ``V_cmd = V_r - e_along / along_time_s - J``, saturated to
  ``[speed_min, speed_max]``: ahead of the reference slows down, behind speeds up. ``J`` is
  a slow, clamped integral of the along-track error (``dJ/dt = e_along / (along_time_s *
  along_integral_s)``, only while ``|e_along| < V_r * along_time_s`` and not further into a
  saturated command): 43000 sets the *airspeed*, and a real ArduPlane flies over the ground
  faster than it (true airspeed above the equivalent airspeed it holds, wind, TECS bias;
  measured on its SITL at 684 m AMSL: 5-6 %), which a proportional law alone leaves as a
  steady lead (12 m, an arrival 0.45 s early);
- the turn is limited through 43002's ``param3`` (lateral acceleration) to
  ``V * turn_rate_max`` with ``V`` the larger of the commanded airspeed and the measured
  ground speed: at a ground speed above the command (the same 5-6 %, or a command lowered
  to wait for the reference), ``V_cmd * turn_rate_max`` would hold the plane below the TG's
  own turn rate and every tight turn overshoot.

A lead-point helper (:func:`lead_point`) is kept for autopilots that only take positions;
its point lies ``lead_s`` seconds ahead along the reference heading, far beyond where the
plane would reach it (and begin to circle) before the next update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

__all__ = [
    "CourseLagEstimator",
    "CourseSpeed",
    "GuidanceConfig",
    "LocalNedTarget",
    "SetpointLike",
    "course_speed_command",
    "enu_heading_to_ned_yaw",
    "lead_point",
    "local_ned_target",
    "ned_yaw_to_enu_heading",
    "wrap_pi",
]


class SetpointLike(Protocol):
    """What the link needs of a TG setpoint (companion.trajectory's ``Setpoint`` fits)."""

    @property
    def t_s(self) -> float: ...
    @property
    def east_m(self) -> float: ...
    @property
    def north_m(self) -> float: ...
    @property
    def heading_rad(self) -> float: ...
    @property
    def speed_mps(self) -> float: ...
    @property
    def turn_rate_rad_s(self) -> float: ...


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to ``[-pi, pi)``."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def enu_heading_to_ned_yaw(heading_rad: float) -> float:
    """ENU heading (0 = east, CCW) -> NED yaw (0 = north, clockwise), wrapped to [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - heading_rad)


def ned_yaw_to_enu_heading(yaw_rad: float) -> float:
    """NED yaw (0 = north, clockwise) -> ENU heading (0 = east, CCW), wrapped to [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - yaw_rad)


@dataclass(frozen=True)
class LocalNedTarget:
    """SET_POSITION_TARGET_LOCAL_NED fields (MAV_FRAME_LOCAL_NED, metres, m/s, rad, rad/s)."""

    x_m: float
    y_m: float
    z_m: float
    vx_mps: float
    vy_mps: float
    vz_mps: float
    yaw_rad: float
    yaw_rate_rad_s: float


def local_ned_target(
    sp: SetpointLike,
    *,
    altitude_m: float,
    origin_east_m: float = 0.0,
    origin_north_m: float = 0.0,
) -> LocalNedTarget:
    """The NED target for a TG setpoint.

    Parameters
    ----------
    sp : SetpointLike
        TG setpoint (mission ENU).
    altitude_m : float
        Height above the autopilot's local origin (z = -altitude_m).
    origin_east_m, origin_north_m : float
        The autopilot's local NED origin expressed in mission ENU metres.
    """
    vx = sp.speed_mps * math.sin(sp.heading_rad)  # north
    vy = sp.speed_mps * math.cos(sp.heading_rad)  # east
    return LocalNedTarget(
        x_m=sp.north_m - origin_north_m,
        y_m=sp.east_m - origin_east_m,
        z_m=-altitude_m,
        vx_mps=vx,
        vy_mps=vy,
        vz_mps=0.0,
        yaw_rad=enu_heading_to_ned_yaw(sp.heading_rad),
        yaw_rate_rad_s=-sp.turn_rate_rad_s,
    )


@dataclass(frozen=True)
class GuidanceConfig:
    """Gains and limits of the ArduPlane course + speed law (see the module docstring).

    Attributes
    ----------
    speed_min_mps, speed_max_mps : float or None
        Airspeed command saturation: pass the vehicle's range (the bundled SITL and
        ArduPlane refuse speeds outside it). None: ``speed_band`` around the reference speed.
    turn_rate_max_rad_s : float or None
        The vehicle's turn-rate limit; 43002's lateral-acceleration limit is V times it.
        None: ``fallback_turn_rate_rad_s``.
    speed_band : float
        Relative speed band ``V_r * (1 -/+ speed_band)`` used when the range is unknown.
    fallback_turn_rate_rad_s : float
        Turn rate behind the acceleration limit when the vehicle's is unknown.
    lookahead_s, lookahead_min_m : float
        Look-ahead of the cross-track law: ``L = max(V_r * lookahead_s, lookahead_min_m)``.
    heading_lag_s : float
        The autopilot's course response time; the TG turn rate times it is fed forward.
        The prior of the in-flight estimate (:class:`CourseLagEstimator`).
    along_time_s : float
        Time constant of the along-track (timing) correction.
    integral_s, integral_max_rad : float
        Integral time and clamp of the cross-track integral term.
    along_integral_s, along_integral_max_mps : float
        Integral time and clamp of the along-track integral term (0 s: off).
    """

    speed_min_mps: float | None = None
    speed_max_mps: float | None = None
    turn_rate_max_rad_s: float | None = None
    speed_band: float = 0.25
    fallback_turn_rate_rad_s: float = math.radians(20.0)
    lookahead_s: float = 4.0
    lookahead_min_m: float = 40.0
    heading_lag_s: float = 2.0
    along_time_s: float = 8.0
    integral_s: float = 12.0
    integral_max_rad: float = math.radians(20.0)
    along_integral_s: float = 20.0
    along_integral_max_mps: float = 3.0


@dataclass(frozen=True)
class CourseSpeed:
    """An ArduPlane GUIDED command pair and the errors it was computed from."""

    course_rad: float  # ENU
    speed_mps: float
    accel_limit_mps2: float
    cross_track_m: float  # + = vehicle left of the reference
    along_track_m: float  # + = vehicle ahead of the reference
    integral_rad: float = 0.0  # the cross-track integral after this step (feed it back)
    along_integral_mps: float = 0.0  # the along-track integral after this step (feed back)

    @property
    def course_compass_deg(self) -> float:
        """The course as 43002's ``param2``: compass degrees in ``[0, 360)``."""
        deg = math.degrees(enu_heading_to_ned_yaw(self.course_rad)) % 360.0
        return 0.0 if deg >= 360.0 else deg


def course_speed_command(
    sp: SetpointLike,
    east_m: float,
    north_m: float,
    config: GuidanceConfig,
    *,
    integral_rad: float = 0.0,
    dt_s: float = 0.0,
    heading_lag_s: float | None = None,
    preview: SetpointLike | None = None,
    along_integral_mps: float = 0.0,
    ground_speed_mps: float | None = None,
) -> CourseSpeed:
    """Course and airspeed that bring the vehicle onto the moving reference ``sp``.

    Parameters
    ----------
    sp : SetpointLike
        Reference at the current mission time.
    east_m, north_m : float
        The vehicle's ENU position at (about) the same time.
    config : GuidanceConfig
        Gains and limits.
    integral_rad, dt_s : float
        The previous step's :attr:`CourseSpeed.integral_rad` and the autopilot seconds
        since it (0 disables the integral update).
    heading_lag_s : float, optional
        The autopilot's course lag (e.g. from :class:`CourseLagEstimator`); default
        ``config.heading_lag_s``.
    preview : SetpointLike, optional
        The reference one lag ahead (``t + tau``). Its heading change replaces the
        feed-forward ``omega_r * tau``, so a turn is entered (and left) ``tau`` early, as a
        lagging autopilot needs; equal to it inside a constant-rate turn.
    along_integral_mps : float
        The previous step's :attr:`CourseSpeed.along_integral_mps` (updated with ``dt_s``).
    ground_speed_mps : float, optional
        The vehicle's measured ground speed: the lateral-acceleration limit is the larger
        of it and the commanded airspeed times the turn-rate limit.
    """
    c, s = math.cos(sp.heading_rad), math.sin(sp.heading_rad)
    de, dn = east_m - sp.east_m, north_m - sp.north_m
    along = de * c + dn * s
    cross = -de * s + dn * c
    v_ref = max(sp.speed_mps, 0.1)
    lookahead = max(v_ref * config.lookahead_s, config.lookahead_min_m)
    if abs(cross) < lookahead and dt_s > 0.0:
        integral_rad -= cross / (lookahead * config.integral_s) * min(dt_s, 1.0)
    lim = config.integral_max_rad
    integral_rad = min(max(integral_rad, -lim), lim)
    course = sp.heading_rad - math.atan(cross / lookahead) + integral_rad
    lag = config.heading_lag_s if heading_lag_s is None else heading_lag_s
    if preview is not None and math.isfinite(preview.heading_rad):
        course += wrap_pi(preview.heading_rad - sp.heading_rad)
    else:
        course += sp.turn_rate_rad_s * lag
    lo, hi = _speed_limits(v_ref, config)
    wanted = v_ref - along / config.along_time_s - along_integral_mps
    if config.along_integral_s > 0.0 and dt_s > 0.0 and abs(along) < v_ref * config.along_time_s:
        step = along / (config.along_time_s * config.along_integral_s) * min(dt_s, 1.0)
        # no wind-up further into a saturated command (ahead at the floor, behind at the top)
        if not ((step > 0.0 and wanted <= lo) or (step < 0.0 and wanted >= hi)):
            along_integral_mps += step
    amax = config.along_integral_max_mps
    along_integral_mps = min(max(along_integral_mps, -amax), amax)
    speed = min(max(v_ref - along / config.along_time_s - along_integral_mps, lo), hi)
    turn_max = config.turn_rate_max_rad_s or config.fallback_turn_rate_rad_s
    v_turn = speed if ground_speed_mps is None else max(speed, ground_speed_mps)
    return CourseSpeed(
        course_rad=wrap_pi(course),
        speed_mps=speed,
        accel_limit_mps2=v_turn * turn_max,
        cross_track_m=cross,
        along_track_m=along,
        integral_rad=integral_rad,
        along_integral_mps=along_integral_mps,
    )


def _speed_limits(v_ref: float, config: GuidanceConfig) -> tuple[float, float]:
    lo = config.speed_min_mps
    hi = config.speed_max_mps
    if lo is None:
        lo = v_ref * (1.0 - config.speed_band)
    if hi is None:
        hi = v_ref * (1.0 + config.speed_band)
    return lo, max(lo, hi)


def lead_point(sp: SetpointLike, *, lead_s: float, min_lead_m: float = 0.0) -> tuple[float, float]:
    """A point ``max(V * lead_s, min_lead_m)`` ahead of ``sp`` along its heading (ENU m)."""
    dist = max(sp.speed_mps * lead_s, min_lead_m)
    return (
        sp.east_m + dist * math.cos(sp.heading_rad),
        sp.north_m + dist * math.sin(sp.heading_rad),
    )


class CourseLagEstimator:
    """Online estimate of an autopilot's course-hold time constant ``tau``.

    Model: ``omega = (chi_cmd - chi) / tau`` (a proportional course hold, what ArduPlane's
    GUIDED heading control and the bundled SITL both are to first order). ``1 / tau`` is the
    exponentially weighted least-squares slope of measured turn rate on course error, fed
    only with samples whose error is between ``min_error_rad`` (informative) and
    ``max_error_rad`` (the turn is not saturated by the bank limit). Until
    ``min_weight`` seconds of such samples came in, :attr:`lag_s` is the prior; forgetting
    scales both sums alike, so a long straight leg without information keeps the estimate.

    Parameters
    ----------
    prior_s : float
        Lag used before the estimate is trusted.
    bounds_s : tuple of float
        Clamp of the estimate.
    memory_s : float
        Autopilot seconds of exponential forgetting.
    """

    def __init__(self, prior_s: float, *, bounds_s: tuple[float, float] = (0.2, 6.0),
                 memory_s: float = 30.0, min_error_rad: float = math.radians(1.5),
                 max_error_rad: float = math.radians(25.0), min_weight: float = 2.0) -> None:
        self._prior_s = prior_s
        self._bounds_s = bounds_s
        self._memory_s = memory_s
        self._min_error, self._max_error = min_error_rad, max_error_rad
        self._min_weight = min_weight
        self._see = 0.0  # sum of e^2
        self._swe = 0.0  # sum of omega * e
        self._weight = 0.0  # seconds of informative samples
        self._trusted = False

    @property
    def lag_s(self) -> float:
        """The current estimate of ``tau`` in seconds."""
        if not self._trusted or self._swe <= 0.0:
            return self._prior_s
        lo, hi = self._bounds_s
        return min(max(self._see / self._swe, lo), hi)

    def update(self, course_cmd_rad: float, course_rad: float, turn_rate_rad_s: float,
               dt_s: float) -> None:
        """Add one telemetry sample taken ``dt_s`` after the previous one."""
        if not (dt_s > 0.0 and math.isfinite(turn_rate_rad_s)):
            return
        dt = min(dt_s, 1.0)
        decay = math.exp(-dt / self._memory_s)
        self._see *= decay
        self._swe *= decay
        self._weight *= decay
        err = wrap_pi(course_cmd_rad - course_rad)
        if not self._min_error <= abs(err) <= self._max_error:
            return
        self._see += err * err * dt
        self._swe += turn_rate_rad_s * err * dt
        self._weight += dt
        self._trusted = self._trusted or self._weight >= self._min_weight
