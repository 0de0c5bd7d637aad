"""The trajectory value: primitives computed once, sampled offline or one setpoint at a time.

Contract
--------
A :class:`Trajectory` is an immutable sequence of
:class:`~companion.trajectory.primitives.Primitive` flown at one constant speed
``speed_mps`` with ``|u1| <= turn_rate_rad_s`` (eq. 8). Time is
``t_s = s_m / speed_mps`` from the trajectory's start; the last primitive ends on the last
waypoint at ``duration_s = length_m / speed_mps``. Sampling = bisection on the primitives'
start times + the closed form of the primitive (no integration, no accumulated error).

- :meth:`Trajectory.sample` one :class:`Setpoint` at ``t_s`` (``math`` only, cheap);
- :meth:`Trajectory.sample_array` arrays at a fixed ``dt_s`` (numpy), the last sample exactly
  at ``duration_s``.

With a :class:`SpeedRamp` (``ramp``) the trajectory starts at the speed ``v0`` the vehicle
has (the previous reference's) and changes to ``speed_mps`` at a constant acceleration, so its
reference never asks for a speed step the airframe cannot fly. The geometry is the same; only
the time law changes: ``s(t) = v0 t + a t^2 / 2`` until the ramp ends, ``speed_mps`` after,
and the turn rate of an arc is ``v(t) / R`` (below the bound while accelerating).

Outside ``[0, duration_s]`` a trajectory holds its start state (t < 0) or flies on straight
at its final heading (t > duration): a fixed-wing vehicle cannot stop.
Headings in setpoints and arrays are wrapped to [-pi, pi] (ENU math convention).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion.trajectory.primitives import Primitive, TrackShape, end_state, evaluate

__all__ = ["CornerReport", "Setpoint", "SpeedRamp", "Trajectory"]

_TWO_PI = 2.0 * math.pi


class Setpoint(NamedTuple):
    """One reference state of the trajectory generator (ENU metres, ENU math heading)."""

    t_s: float
    east_m: float
    north_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_rad_s: float


@dataclass(frozen=True, slots=True)
class CornerReport:
    """How one waypoint of the path was smoothed.

    Attributes
    ----------
    waypoint_index : int
        Index of the waypoint in the caller's array (0 for the turn from the initial heading).
    turn_angle_rad : float
        Signed turn angle of the path at the waypoint (+ = left), in [-pi, pi].
    method : str
        ``"family"`` (a kappa-family member, Algorithms 1/2), ``"bridge"`` (a Dubins path over
        legs too short for the family, possibly spanning several waypoints, see ``group``),
        ``"initial"`` (Dubins turn from the initial heading onto the first leg) or
        ``"straight"`` (negligible turn, nothing flown).
    kappa : float
        The paper's kappa in [0, 1] of a family member; NaN otherwise.
    offset_m : float
        ``d``: distance from the waypoint to the inscribed circle (family only; NaN otherwise).
    footprint_m : float
        Distance before the waypoint at which the manoeuvre leaves the incoming leg.
    length_error_m : float
        Manoeuvre length minus the path length it replaces; for a group, all of it is on the
        group's first member and the others report 0.
    max_deviation_m : float
        Largest distance of the manoeuvre from the legs it spans.
    waypoint_miss_m : float
        Closest distance of the trajectory to this waypoint.
    group : tuple of int
        Waypoint indices smoothed by the same manoeuvre.
    """

    waypoint_index: int
    turn_angle_rad: float
    method: str
    kappa: float
    offset_m: float
    footprint_m: float
    length_error_m: float
    max_deviation_m: float
    waypoint_miss_m: float
    group: tuple[int, ...]


class _Table(NamedTuple):
    """Per-primitive lists for the scalar closed form (plus one trailing straight)."""

    t0: list[float]
    e0: list[float]
    n0: list[float]
    h0: list[float]
    sin0: list[float]
    cos0: list[float]
    w: list[float]
    r: list[float]
    v: float


@dataclass(frozen=True, slots=True)
class SpeedRamp:
    """Constant-acceleration change from ``v0_mps`` to ``v_mps`` at ``accel_mps2`` (> 0), then
    constant ``v_mps``: the time law ``s(t)`` of a trajectory that starts at another speed."""

    v0_mps: float
    v_mps: float
    accel_mps2: float

    def __post_init__(self) -> None:
        if not (self.v0_mps > 0.0 and self.v_mps > 0.0 and self.accel_mps2 > 0.0):
            raise ValueError(f"SpeedRamp needs positive speeds and acceleration, got {self!r}")

    @property
    def duration_s(self) -> float:
        """Time the speed change takes, s."""
        return abs(self.v_mps - self.v0_mps) / self.accel_mps2

    @property
    def length_m(self) -> float:
        """Distance flown during the speed change, m."""
        return 0.5 * (self.v0_mps + self.v_mps) * self.duration_s

    @property
    def _signed_accel(self) -> float:
        return math.copysign(self.accel_mps2, self.v_mps - self.v0_mps)

    def s_at(self, t_s: float) -> float:
        """Distance flown after ``t_s`` >= 0 seconds, m."""
        tr = self.duration_s
        if t_s <= tr:
            return self.v0_mps * t_s + 0.5 * self._signed_accel * t_s * t_s
        return self.length_m + self.v_mps * (t_s - tr)

    def s_array(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`s_at` on an array of times >= 0."""
        tr = self.duration_s
        tc = np.minimum(t_s, tr)
        ramp = self.v0_mps * tc + 0.5 * self._signed_accel * tc * tc
        return np.asarray(ramp + self.v_mps * np.maximum(t_s - tr, 0.0), dtype=float)

    def speed_at(self, t_s: float) -> float:
        """Speed at ``t_s`` >= 0, m/s."""
        if t_s >= self.duration_s:
            return self.v_mps
        return self.v0_mps + self._signed_accel * t_s

    def speed_array(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`speed_at` on an array of times >= 0."""
        tc = np.minimum(t_s, self.duration_s)
        return np.asarray(self.v0_mps + self._signed_accel * tc, dtype=float)

    def t_at(self, s_m: float) -> float:
        """Time at which ``s_m`` >= 0 metres have been flown, s."""
        if s_m >= self.length_m:
            return self.duration_s + (s_m - self.length_m) / self.v_mps
        a = self._signed_accel  # v0 t + a t^2 / 2 = s, the root reached first
        disc = max(self.v0_mps * self.v0_mps + 2.0 * a * s_m, 0.0)
        return 2.0 * s_m / (self.v0_mps + math.sqrt(disc))

    @staticmethod
    def cruise_speed(path_m: float, flying_s: float, v0_mps: float, accel_mps2: float) -> float:
        """The cruise speed ``v`` whose ramp from ``v0_mps`` flies ``path_m`` in ``flying_s``.

        ``path_m + (v - v0) |v - v0| / (2 a) = v * flying_s`` (the ramp's deficit or surplus
        of distance against flying at ``v`` throughout), solved in closed form. Returns nan
        when no such speed exists (the path is too short for the ramp at any speed).
        """
        a, v0, f, p = accel_mps2, v0_mps, flying_s, path_m
        if not (f > 0.0 and p > 0.0):
            return math.nan
        if abs(p / f - v0) <= 1e-12 * v0:
            return v0
        if p / f > v0:  # accelerate: v^2 - 2 (v0 + a f) v + v0^2 + 2 a p = 0, smaller root
            b = v0 + a * f
            disc = b * b - v0 * v0 - 2.0 * a * p
            return b - math.sqrt(disc) if disc >= 0.0 else math.nan
        b = v0 - a * f  # decelerate: v^2 - 2 (v0 - a f) v + v0^2 - 2 a p = 0, larger root
        disc = b * b - v0 * v0 + 2.0 * a * p
        if disc < 0.0:
            return math.nan
        v = b + math.sqrt(disc)
        return v if 0.0 < v <= v0 else math.nan


def make_table(prims: tuple[Primitive, ...], speed_mps: float) -> _Table:
    """Lookup lists for :func:`sample_table` (the last entry extends the final heading)."""
    t0, e0, n0, h0, w, r = [], [], [], [], [], []
    for p in prims:
        t0.append(p.s0_m / speed_mps)
        e0.append(p.east_m)
        n0.append(p.north_m)
        h0.append(p.heading_rad)
        w.append(p.turn_rate_rad_s)
        r.append(speed_mps / p.turn_rate_rad_s if p.turn_rate_rad_s else 0.0)
    e_end, n_end, h_end = end_state(prims[-1])
    t0.append(prims[-1].end_s_m / speed_mps)
    e0.append(e_end)
    n0.append(n_end)
    h0.append(h_end)
    w.append(0.0)
    r.append(0.0)
    return _Table(
        t0, e0, n0, h0, [math.sin(h) for h in h0], [math.cos(h) for h in h0], w, r, speed_mps
    )


def sample_table(tab: _Table, i: int, t_s: float) -> Setpoint:
    """Setpoint at time ``t_s`` within table entry ``i`` (closed form, ``math`` only)."""
    tau = t_s - tab.t0[i]
    w = tab.w[i]
    if w == 0.0:
        h = tab.h0[i]
        dist = tab.v * tau
        return Setpoint(
            t_s,
            tab.e0[i] + dist * tab.cos0[i],
            tab.n0[i] + dist * tab.sin0[i],
            math.remainder(h, _TWO_PI),
            tab.v,
            0.0,
        )
    h = tab.h0[i] + w * tau
    r = tab.r[i]
    return Setpoint(
        t_s,
        tab.e0[i] + r * (math.sin(h) - tab.sin0[i]),
        tab.n0[i] - r * (math.cos(h) - tab.cos0[i]),
        math.remainder(h, _TWO_PI),
        tab.v,
        w,
    )


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A flyable, turn-rate-limited trajectory through a waypoint path.

    Built by :func:`companion.trajectory.build_trajectory`; see its docstring for the algorithm.

    Attributes
    ----------
    waypoints_m : (n, 2) array
        The waypoint path (ENU m) as given.
    speed_mps, turn_rate_rad_s : float
        Constant speed V and the turn-rate bound c; ``radius_m = V / c``.
    primitives : tuple of Primitive
        Contiguous straights and arcs, first to last.
    corners : tuple of CornerReport
        One per interior waypoint (indices 1 .. n-2), in order.
    initial_turn : CornerReport or None
        The turn from ``initial_heading_rad`` onto the first leg, if any.
    path_length_m : float
        Length of the waypoint polyline.
    loiter_length_m : float
        Length of the loiter orbits flown at the start (``turns * 2 pi R``).
    mode : str
        ``"matched"``, ``"min_time"``, ``"through"`` or ``"kappa"`` (one kappa for all corners).
    ramp : SpeedRamp or None
        The speed change at the start (from the speed the vehicle has); None: ``speed_mps``
        from the start.
    """

    waypoints_m: NDArray[np.float64]
    speed_mps: float
    turn_rate_rad_s: float
    primitives: tuple[Primitive, ...]
    corners: tuple[CornerReport, ...]
    initial_turn: CornerReport | None
    path_length_m: float
    loiter_length_m: float
    mode: str
    ramp: SpeedRamp | None = None
    _table: _Table = field(init=False, repr=False)
    _starts_m: NDArray[np.float64] = field(init=False, repr=False)
    _shape: TrackShape | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_table", make_table(self.primitives, self.speed_mps))
        object.__setattr__(self, "_starts_m", np.array([p.s0_m for p in self.primitives]))

    @property
    def radius_m(self) -> float:
        """Minimum turn radius R = V / c, m."""
        return self.speed_mps / self.turn_rate_rad_s

    @property
    def length_m(self) -> float:
        """Total length of the trajectory (loiter included), m."""
        return self.primitives[-1].end_s_m

    @property
    def target_length_m(self) -> float:
        """The length the trajectory should have: path length + loiter length, m."""
        return self.path_length_m + self.loiter_length_m

    @property
    def length_error_m(self) -> float:
        """``length_m - target_length_m`` (0 when length matching succeeded), m."""
        return self.length_m - self.target_length_m

    @property
    def duration_s(self) -> float:
        """Time to fly the trajectory (at ``speed_mps``, after the ramp if any), s."""
        if self.ramp is None:
            return self.length_m / self.speed_mps
        return self.ramp.t_at(self.length_m)

    @property
    def max_turn_rate_rad_s(self) -> float:
        """Largest |u1| over the primitives (at the fastest speed flown on each), rad/s."""
        ramp = self.ramp
        if ramp is None or ramp.v0_mps <= self.speed_mps:
            return max(abs(p.turn_rate_rad_s) for p in self.primitives)
        return max(
            abs(p.turn_rate_rad_s)
            * (ramp.speed_at(ramp.t_at(p.s0_m)) if p.s0_m < ramp.length_m else self.speed_mps)
            / self.speed_mps
            for p in self.primitives
        )

    def table_time(self, t_s: float) -> float:
        """The time of the constant-speed lookup table at which the vehicle is at ``t_s``
        (``s(t) / speed_mps``; ``t_s`` itself without a ramp or before the start)."""
        if self.ramp is None or t_s <= 0.0:
            return t_s
        return self.ramp.s_at(t_s) / self.speed_mps

    def at_speed(self, sp: Setpoint, t_s: float) -> Setpoint:
        """A table setpoint re-timed to ``t_s`` with the ramp's speed and turn rate there."""
        if self.ramp is None:
            return sp
        v = self.ramp.speed_at(max(t_s, 0.0))
        rate = sp.turn_rate_rad_s * v / self.speed_mps
        return sp._replace(t_s=t_s, speed_mps=v, turn_rate_rad_s=rate)

    def clearance_m(self, points_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Exact distance (m) from each of ``P`` points ``(P, 2)`` to the trajectory's track
        from its start to ``duration_s`` (closed form per primitive, no sampling): ``(P,)``."""
        shape = self._shape
        if shape is None:  # the track's columns, once (a candidate is checked several times)
            tab = self._table  # the primitives' columns, the last entry their end
            xy = np.column_stack([tab.e0, tab.n0])
            shape = TrackShape.of(
                xy[:-1],
                xy[1:],
                np.asarray(tab.h0[:-1]),
                np.asarray(tab.w[:-1]) / self.speed_mps,
                np.diff(self._starts_m, append=self.length_m),
            )
            object.__setattr__(self, "_shape", shape)
        return shape.clearance(points_m)

    def __getstate__(self) -> dict[str, object]:
        """Pickled without the cached track shape (rebuilt on the first clearance asked)."""
        return {k: v for k, v in self.__dict__.items() if k != "_shape"}

    @property
    def track_box_m(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(lo, hi)`` ENU corners of a box holding the whole track (each arc lies within its
        diameter of its start), m."""
        xy = np.column_stack([self._table.e0, self._table.n0])
        k = self.max_curvature_1pm
        reach = 2.0 / k if k > 0.0 else 0.0
        return xy.min(axis=0) - reach, xy.max(axis=0) + reach

    @property
    def max_curvature_1pm(self) -> float:
        """Largest ``|u1| / V`` over the primitives (1 / the tightest radius), 1/m."""
        return float(np.max(np.abs(self._table.w))) / self.speed_mps

    @property
    def max_deviation_m(self) -> float:
        """Largest deviation from the waypoint path over all manoeuvres, m."""
        reports = [*self.corners, *([self.initial_turn] if self.initial_turn else [])]
        return max((c.max_deviation_m for c in reports), default=0.0)

    @property
    def table(self) -> _Table:
        """The precomputed lookup lists used by :meth:`sample` and the follower."""
        return self._table

    def index_at(self, t_s: float) -> int:
        """Index of the table entry in force at ``t_s`` (bisection)."""
        return max(0, bisect.bisect_right(self._table.t0, t_s) - 1)

    def sample(self, t_s: float) -> Setpoint:
        """The setpoint at ``t_s`` seconds from the start (cheap, ``math`` only)."""
        t = self.table_time(t_s) if t_s > 0.0 else 0.0
        sp = sample_table(self._table, self.index_at(t), t)
        if self.ramp is not None:
            return self.at_speed(sp, t_s)
        return sp if t_s > 0.0 else sp._replace(t_s=t_s)

    def sample_array(self, dt_s: float) -> dict[str, NDArray[np.float64]]:
        """The trajectory sampled every ``dt_s`` seconds, plus exactly at ``duration_s``.

        Returns
        -------
        dict of (k,) arrays
            ``t_s``, ``east_m``, ``north_m``, ``heading_rad`` (wrapped to [-pi, pi]),
            ``speed_mps``, ``turn_rate_rad_s``.
        """
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        dur = self.duration_s
        t = np.arange(0.0, dur, dt_s)
        if t.size == 0 or dur - t[-1] > 1e-9 * max(1.0, dur):
            t = np.append(t, dur)
        else:
            t[-1] = dur
        if self.ramp is None:
            s_m, speed = t * self.speed_mps, np.full_like(t, self.speed_mps)
        else:
            s_m, speed = self.ramp.s_array(t), self.ramp.speed_array(t)
        out = evaluate(self.primitives, self._starts_m, s_m)
        out["heading_rad"] = np.remainder(out["heading_rad"] + math.pi, _TWO_PI) - math.pi
        out["turn_rate_rad_s"] = out["turn_rate_rad_s"] * speed / self.speed_mps
        return {"t_s": t, **out, "speed_mps": speed}
