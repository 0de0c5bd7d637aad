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
- :func:`bank_speed_command` (ArduPlane GUIDED, the default): the same cross-track field
  closed by the companion itself into a bank angle, sent as SET_ATTITUDE_TARGET (roll
  only), with the reference's curvature fed forward; the airspeed with the wind fed forward
  (:class:`WindEstimator`).

Why a bank angle (measured on ArduPlane 4.7-dev SITL, read in its ``mode_guided.cpp``)
-----------------------------------------------------------------------------------------
43002 is held by a proportional course loop, ``bank = GUIDED_P x course error`` (stock
5000 cd/rad: 0.87 degree of bank per degree of error, no I, no feed-forward), within
``atan(param3 / g)``. A turn of the TG's rate at 27 m/s needs 25 degrees of bank, so the
plane turns only while it is 29 degrees off course: every turn is entered late, the
course error is saturated against ``param3`` and the track swings 60-100 m (p95) around the
reference. SET_ATTITUDE_TARGET in GUIDED sets the bank directly (``forced_rpy_cd.x``, held
for 3 s, within ``ROLL_LIMIT_DEG``; type_mask with only the roll-rate bit clear forces the
roll alone, so pitch and throttle stay with TECS and the commanded altitude and airspeed).
The companion then feeds forward the bank of the reference's own turn,
``phi_ff = atan(V_g omega_ff / g)`` with ``omega_ff = kappa_r V_g / cos(crab)``: the
reference's curvature ``kappa_r = omega_r / V_r`` (taken ``roll_lag_s`` ahead, as the roll loop
lags) at the vehicle's ground speed, so a vehicle off the reference's speed in a wind still
flies its radius, and the crab angle of the wind estimate (the bank turns the air velocity:
``V_a psi' = V_g chi' / cos(crab)``); it closes the field in course rate:
``omega_cmd = omega_ff + wrap(chi_d - chi) / course_time_s``, ``chi_d = psi_r -
atan(e_cross / L) + I``, ``phi = atan(V_g omega_cmd / g)`` within ``bank_max_rad``. On a
straight line this is ``e'' + e'/T + V e / (L T) = 0``: damping ``0.5 sqrt(L / (V T))``
(1 at ``L = 4 V T``). The course command (43002) is still sent (every ``refresh_s``): it is
what ArduPlane flies if the bank stream stops for 3 s.

Wind (the speed law of both)
----------------------------
43000 sets the airspeed; the TG's speed is a ground speed. With a wind estimate ``w`` and
the ratio ``k`` of true airspeed to the reported (equivalent) airspeed, the command for a
ground speed ``V_g`` along the reference heading ``t`` is ``|V_g t - w| / k``: a headwind
leg asks for more airspeed before the vehicle falls behind. :class:`WindEstimator` fits
``v_ground = k a h + w`` (``a`` the reported airspeed, ``h`` the heading's unit vector) to
telemetry by exponentially weighted least squares, with a weak prior on ``k`` (the standard
atmosphere's at the static pressure the autopilot reports, :func:`tas_per_eas_from_pressure`:
real ArduPlane's true airspeed is 5 % above the one it holds at 684 m AMSL, which a prior of 1
reads as 1.3 m/s of wind; 1 when no pressure is reported) and
``w`` (0) so a straight leg (heading constant: ``k`` and the wind along it not separable)
keeps the estimate sane.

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

GRAVITY_MPS2 = 9.80665

__all__ = [
    "GRAVITY_MPS2",
    "CourseLagEstimator",
    "CourseSpeed",
    "GuidanceConfig",
    "LocalNedTarget",
    "SetpointLike",
    "WindEstimator",
    "bank_speed_command",
    "course_speed_command",
    "enu_heading_to_ned_yaw",
    "lead_point",
    "local_ned_target",
    "ned_yaw_to_enu_heading",
    "tas_per_eas_from_pressure",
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
    course_time_s : float
        Bank law: time constant of the course-rate correction ``wrap(chi_d - chi) / T``.
    roll_lag_s : float
        Bank law: how far ahead the reference's turn rate is fed forward (the autopilot's
        roll response, ArduPlane stock RLL2SRV_TCONST 0.25 s plus the link's latency).
    bank_max_rad : float or None
        Bank law: the largest bank commanded (the autopilot's roll limit, less a margin).
        None: ``turn_catchup`` times the bank of the turn-rate limit at the ground speed.
    turn_catchup : float
        Bank law: a turn may be flown this many times the vehicle's turn-rate limit to
        catch up with the reference (the TG turns at a margin below the limit).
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
    course_time_s: float = 1.0
    roll_lag_s: float = 0.5
    bank_max_rad: float | None = None
    turn_catchup: float = 1.5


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
    roll_rad: float = math.nan  # bank law only: MAVLink roll, + = right wing down (clockwise)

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
    along, cross, integral_rad, course = _field(sp, east_m, north_m, config, integral_rad, dt_s)
    lag = config.heading_lag_s if heading_lag_s is None else heading_lag_s
    if preview is not None and math.isfinite(preview.heading_rad):
        course += wrap_pi(preview.heading_rad - sp.heading_rad)
    else:
        course += sp.turn_rate_rad_s * lag
    speed, along_integral_mps = _speed_command(sp, along, config, along_integral_mps, dt_s,
                                               None, 1.0)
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


def _field(sp: SetpointLike, east_m: float, north_m: float, config: GuidanceConfig,
           integral_rad: float, dt_s: float) -> tuple[float, float, float, float]:
    """Along- and cross-track errors, the updated cross-track integral and the field's
    course ``psi_r - atan(e_cross / L) + I`` (module docstring)."""
    c, s = math.cos(sp.heading_rad), math.sin(sp.heading_rad)
    de, dn = east_m - sp.east_m, north_m - sp.north_m
    along = de * c + dn * s
    cross = -de * s + dn * c
    lookahead = max(max(sp.speed_mps, 0.1) * config.lookahead_s, config.lookahead_min_m)
    if abs(cross) < lookahead and dt_s > 0.0:
        integral_rad -= cross / (lookahead * config.integral_s) * min(dt_s, 1.0)
    lim = config.integral_max_rad
    integral_rad = min(max(integral_rad, -lim), lim)
    return along, cross, integral_rad, sp.heading_rad - math.atan(cross / lookahead) + integral_rad


def _speed_command(sp: SetpointLike, along: float, config: GuidanceConfig,
                   along_integral_mps: float, dt_s: float,
                   wind_en: tuple[float, float] | None, tas_per_eas: float) -> tuple[float, float]:
    """The airspeed command and the updated along-track integral (module docstring).

    The ground speed wanted along the reference, ``V_r - e_along / T - J``, becomes an
    airspeed through the wind estimate (none: the same number)."""
    v_ref = max(sp.speed_mps, 0.1)
    lo, hi = _speed_limits(v_ref, config)

    def airspeed(ground_mps: float) -> float:
        if wind_en is None:
            return ground_mps
        c, s = math.cos(sp.heading_rad), math.sin(sp.heading_rad)
        return math.hypot(ground_mps * c - wind_en[0], ground_mps * s - wind_en[1]) / tas_per_eas

    wanted = airspeed(v_ref - along / config.along_time_s - along_integral_mps)
    if config.along_integral_s > 0.0 and dt_s > 0.0 and abs(along) < v_ref * config.along_time_s:
        step = along / (config.along_time_s * config.along_integral_s) * min(dt_s, 1.0)
        # no wind-up further into a saturated command (ahead at the floor, behind at the top)
        if not ((step > 0.0 and wanted <= lo) or (step < 0.0 and wanted >= hi)):
            along_integral_mps += step
    amax = config.along_integral_max_mps
    along_integral_mps = min(max(along_integral_mps, -amax), amax)
    wanted = airspeed(v_ref - along / config.along_time_s - along_integral_mps)
    return min(max(wanted, lo), hi), along_integral_mps


def bank_speed_command(
    sp: SetpointLike,
    east_m: float,
    north_m: float,
    course_rad: float,
    ground_speed_mps: float,
    config: GuidanceConfig,
    *,
    integral_rad: float = 0.0,
    dt_s: float = 0.0,
    preview: SetpointLike | None = None,
    along_integral_mps: float = 0.0,
    wind_en: tuple[float, float] | None = None,
    tas_per_eas: float = 1.0,
) -> CourseSpeed:
    """Bank angle and airspeed that bring the vehicle onto the moving reference ``sp``.

    Parameters
    ----------
    sp : SetpointLike
        Reference at the current mission time.
    east_m, north_m, course_rad, ground_speed_mps : float
        The vehicle's ENU position, course over ground (ENU rad) and ground speed, at (about)
        the same time.
    config : GuidanceConfig
        Gains and limits.
    integral_rad, along_integral_mps, dt_s : float
        The previous step's integrals and the autopilot seconds since it (0: no update).
    preview : SetpointLike, optional
        The reference ``config.roll_lag_s`` ahead: its turn rate is fed forward.
    wind_en : tuple of float, optional
        Wind (east, north, m/s) estimate; ``tas_per_eas`` the ratio of true airspeed to the
        airspeed the autopilot holds (:class:`WindEstimator`).

    Returns
    -------
    CourseSpeed
        ``roll_rad`` (MAVLink sign: + = right wing down) and ``speed_mps`` to send;
        ``course_rad`` is the field's course ``chi_d`` (the 43002 fallback); errors and
        integrals as :func:`course_speed_command`'s.
    """
    along, cross, integral_rad, chi_d = _field(sp, east_m, north_m, config, integral_rad, dt_s)
    ahead = preview if preview is not None and math.isfinite(preview.turn_rate_rad_s) else sp
    v_g = max(ground_speed_mps, 1.0)
    # the path's curvature at the vehicle's ground speed: off the reference's speed (a wind
    # the speed law cannot absorb) the reference's turn rate would fly another radius
    curvature = ahead.turn_rate_rad_s / max(ahead.speed_mps, 1.0)
    omega = (curvature * v_g / _cos_crab(course_rad, v_g, wind_en)
             + wrap_pi(chi_d - course_rad) / config.course_time_s)
    turn_max = config.turn_rate_max_rad_s or config.fallback_turn_rate_rad_s
    bank_max = config.bank_max_rad
    if bank_max is None:
        bank_max = math.atan(v_g * turn_max * config.turn_catchup / GRAVITY_MPS2)
    bank = min(max(math.atan(v_g * omega / GRAVITY_MPS2), -bank_max), bank_max)
    speed, along_integral_mps = _speed_command(sp, along, config, along_integral_mps, dt_s,
                                               wind_en, tas_per_eas)
    return CourseSpeed(
        course_rad=wrap_pi(chi_d),
        speed_mps=speed,
        accel_limit_mps2=max(speed, ground_speed_mps) * turn_max,
        cross_track_m=cross,
        along_track_m=along,
        integral_rad=integral_rad,
        along_integral_mps=along_integral_mps,
        roll_rad=-bank,
    )


def _cos_crab(course_rad: float, ground_speed_mps: float,
              wind_en: tuple[float, float] | None) -> float:
    """Cosine of the angle between the air and the ground velocity (1 without a wind):
    a ground-track turn ``V_g chi'`` needs the lateral acceleration ``V_g chi' / cos`` of
    the air velocity, ``V_a psi'``, which the bank sets (``tan phi = V_a psi' / g``)."""
    if wind_en is None:
        return 1.0
    ge, gn = ground_speed_mps * math.cos(course_rad), ground_speed_mps * math.sin(course_rad)
    ae, an = ge - wind_en[0], gn - wind_en[1]
    air = math.hypot(ae, an)
    if not air > 1.0:
        return 1.0
    return max((ae * ge + an * gn) / (air * ground_speed_mps), 0.5)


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


class WindEstimator:
    """Online fit of ``v_ground = k a h + w`` (module docstring, "Wind").

    ``a`` is the airspeed the autopilot reports (and holds: VFR_HUD), ``h`` the unit vector of
    its heading (ENU), ``v_ground`` its ground velocity (ENU m/s); the unknowns are the
    wind ``w`` (ENU m/s) and ``k``, true over reported airspeed (air density, the
    autopilot's own bias). Exponentially weighted least squares over ``memory_s`` autopilot
    seconds, regularised towards ``k = 1`` with the weight of ``prior_k_s`` seconds of samples
    and towards ``w = 0`` with ``prior_wind_s``: along a straight leg (``k`` and the wind
    along it confounded, as in a take-off) the difference goes mostly to the wind, so the
    wind the planner reserves speed for is not underestimated, and the fit still predicts the
    ground speed along that heading, which is what the speed law needs.

    Parameters
    ----------
    memory_s : float
        Autopilot seconds of exponential forgetting.
    prior_k_s, prior_wind_s : float
        Weights of the priors on ``k`` and on the wind, in seconds of samples.
    min_airspeed_mps : float
        Samples with a lower (or unknown) airspeed are skipped (on the ground, sensor out).
    """

    def __init__(self, *, memory_s: float = 60.0, prior_k_s: float = 10.0,
                 prior_wind_s: float = 0.5, min_airspeed_mps: float = 5.0) -> None:
        self._memory_s = memory_s
        self._prior_k_s, self._prior_wind_s = prior_k_s, prior_wind_s
        self._min_airspeed = min_airspeed_mps
        self._ata = [[0.0] * 3 for _ in range(3)]
        self._atb = [0.0] * 3
        self._a_sq = 0.0  # weighted sum of a^2 (scales the prior on k)
        self._weight = 0.0
        self._k = 1.0
        self._prior_k = 1.0
        self._wind = (0.0, 0.0)

    @property
    def wind_en(self) -> tuple[float, float]:
        """The wind estimate (east, north) in m/s."""
        return self._wind

    @property
    def tas_per_eas(self) -> float:
        """The estimate of ``k``."""
        return self._k

    @property
    def weight_s(self) -> float:
        """Seconds of samples behind the estimate (decayed)."""
        return self._weight

    def update(self, vel_east_mps: float, vel_north_mps: float, airspeed_mps: float,
               heading_rad: float, dt_s: float, *, prior_k: float = 1.0) -> None:
        """Add one sample taken ``dt_s`` autopilot seconds after the previous one;
        ``prior_k`` the value ``k`` is regularised towards (:func:`tas_per_eas_from_pressure` at the
        vehicle's altitude: most of ``k`` is air density, known before any turn)."""
        if not (dt_s > 0.0 and math.isfinite(airspeed_mps) and airspeed_mps >= self._min_airspeed
                and math.isfinite(vel_east_mps) and math.isfinite(vel_north_mps)
                and math.isfinite(heading_rad)):
            return
        dt = min(dt_s, 1.0)
        decay = math.exp(-dt / self._memory_s)
        for old in self._ata:
            for j in range(3):
                old[j] *= decay
        self._atb = [b * decay for b in self._atb]
        self._weight *= decay
        self._a_sq *= decay
        he, hn = airspeed_mps * math.cos(heading_rad), airspeed_mps * math.sin(heading_rad)
        for x, y in (((he, 1.0, 0.0), vel_east_mps), ((hn, 0.0, 1.0), vel_north_mps)):
            for i in range(3):
                self._atb[i] += x[i] * y * dt
                for j in range(3):
                    self._ata[i][j] += x[i] * x[j] * dt
        self._weight += dt
        self._a_sq += airspeed_mps * airspeed_mps * dt
        if math.isfinite(prior_k) and 0.5 < prior_k < 2.0:
            self._prior_k = prior_k
        self._solve()

    def _solve(self) -> None:
        mean_a_sq = self._a_sq / self._weight if self._weight > 0.0 else 0.0
        lam_k, lam_w = self._prior_k_s * mean_a_sq, self._prior_wind_s
        m = [row[:] for row in self._ata]
        b = self._atb[:]
        m[0][0] += lam_k
        b[0] += lam_k * self._prior_k
        m[1][1] += lam_w
        m[2][2] += lam_w
        x = _solve3(m, b)
        if x is not None and 0.5 < x[0] < 2.0:
            self._k, self._wind = x[0], (x[1], x[2])


def tas_per_eas_from_pressure(press_abs_hpa: float) -> float:
    """True over equivalent airspeed at the static pressure ``press_abs_hpa`` (SCALED_PRESSURE),
    the air's density from the standard atmosphere's troposphere (``sqrt(rho_0 / rho)``,
    ``rho / rho_0 = (p / p_0) ** 0.80974``): what ArduPilot's EAS2TAS gives without a
    measured outside temperature. 1 for a pressure that is not a flight's (100-1100 hPa).

    >>> round(tas_per_eas_from_pressure(1013.25), 3), round(tas_per_eas_from_pressure(933.7), 3)
    (1.0, 1.034)
    """
    p = float(press_abs_hpa)
    if not (math.isfinite(p) and 100.0 <= p <= 1100.0):
        return 1.0
    return float((1013.25 / p) ** (0.809738 / 2.0))


def _solve3(m: list[list[float]], b: list[float]) -> tuple[float, float, float] | None:
    """``m x = b`` for a 3 x 3 system (Cramer's rule); None when singular."""
    def det(a: list[list[float]]) -> float:
        return (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
                - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
                + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]))

    d = det(m)
    if not abs(d) > 1e-12:
        return None
    out = []
    for col in range(3):
        mc = [[b[i] if j == col else m[i][j] for j in range(3)] for i in range(3)]
        out.append(det(mc) / d)
    return out[0], out[1], out[2]
