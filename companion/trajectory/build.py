"""Trajectory generator: waypoint path -> flyable trajectory of the same length (Sec. III-D).

Contract
--------
Input: waypoints ``(n, 2)`` ENU m (the last one on the target's radar boundary), the constant
speed ``V`` (m/s) and the TG's turn-rate bound ``c`` (rad/s; the caller already applied a
margin below the vehicle's limit), optionally the vehicle's current heading (ENU math
convention) and loiter orbits. Output: a :class:`~companion.trajectory.Trajectory` that starts
on the first waypoint, ends on the last waypoint with the last leg's heading at
``duration_s = length_m / V``, has ``|u1| <= c`` everywhere, a continuous heading and a C1
position (eq. (8) with ``u2 = 0``).

Algorithm
---------
1. Every interior corner gets a member of the kappa family
   (:mod:`companion.trajectory.corner`): kappa = 1 is the paper's Algorithm 1 (tangent
   fillet, cuts the corner), kappa = 0 its Algorithm 2 (turn away, arc on the inscribed circle
   through the waypoint, turn back). In ``mode="matched"`` kappa is solved per corner
   (``brentq``) so that the manoeuvre is exactly as long as the two leg pieces it replaces
   (Anderson & Beard 2002), hence the trajectory is as long as the path and the TOT of the
   path survives smoothing.
2. Look-ahead over short legs: a manoeuvre may use at most its share of each adjacent leg
   (what both neighbours want if it fits, the slack split evenly; proportional to their
   wants if not), so manoeuvres never overlap; one forward sweep then hands each corner what
   its neighbours left unused. A corner whose share admits no family member is bridged by one
   shortest Dubins path from its incoming to its outgoing leg; consecutive such corners share
   one bridge when the leg between them is what is too short (a long leg keeps them apart).
   A bridge's footprints are tried on a few fractions of its shares, and where its signed
   length error changes sign the footprint of zero error is found by ``brentq``.
3. ``initial_heading_rad``: the trajectory starts at the first waypoint with that heading and a
   Dubins path joins the first leg within its share (at most 4 R along it). If the length
   that turn adds cannot be compensated (step 4), the same is tried with the turn joining
   leg 1, 2, ... directly (within 8 R of path), least remaining error kept.
4. Length bookkeeping: each manoeuvre's length error (manoeuvre length minus the path length
   it replaces) is known in closed form; in ``"matched"`` mode the sum of the errors of
   bridges, of the initial turn and of corners clamped by their share is compensated by moving
   the other corners along their family (each within its share), first to last. Whatever
   cannot be compensated stays visible in ``Trajectory.length_error_m`` and per corner.
5. ``loiter_turns`` full orbits of radius R in ``loiter_direction`` are flown first, from the
   first waypoint at the start heading (each exactly ``2 pi R`` long, ``2 pi / c`` seconds).

R is ``V / c`` unless ``turn_radius_m`` gives a larger one for the path's manoeuvres (the
paper's R, but fixed across speeds: see :func:`build_trajectory`).

Modes: ``"matched"`` (default), ``"min_time"`` (kappa = 1 everywhere), ``"through"``
(kappa = 0), or a fixed ``kappa`` in [0, 1] for every corner; in the last three no length is
compensated (their errors are the point of the comparison of Fig. 12).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from companion.trajectory.corner import CornerFamily, corner_family, feasible_ranges
from companion.trajectory.dubins import (
    WORDS,
    Piece,
    dubins_lengths,
    dubins_word,
    dubins_word_length,
    pieces_length_m,
)
from companion.trajectory.primitives import Primitive, end_state, evaluate, make_primitive
from companion.trajectory.trajectory import CornerReport, SpeedRamp, Trajectory

__all__ = ["BuildCache", "build_trajectories", "build_trajectory"]

_MODES = ("matched", "min_time", "through")
_MIN_TURN_RAD = 1e-12
_BRIDGE_FRACTIONS = (0.125, 0.25, 0.5, 0.75, 1.0)
_INITIAL_REACH_R = 4.0


@dataclass
class _Legs:
    start_m: NDArray[np.float64]  # (m, 2) start point of each leg
    unit: NDArray[np.float64]  # (m, 2)
    length_m: NDArray[np.float64]  # (m,)
    heading_rad: NDArray[np.float64]  # (m,)
    index: list[int]  # caller's waypoint index of each leg's start (then the last's end)

    def point(self, leg: int, along_m: float) -> tuple[float, float]:
        p = self.start_m[leg] + along_m * self.unit[leg]
        return float(p[0]), float(p[1])


@dataclass
class _Manoeuvre:
    """One corner manoeuvre or Dubins bridge, from leg ``leg_in`` to leg ``leg_out``."""

    leg_in: int  # -1 for the initial turn (starts at waypoint 0)
    leg_out: int
    foot_in_m: float  # distance before the end of leg_in where it starts
    foot_out_m: float  # distance after the start of leg_out where it ends
    kind: str  # "family" | "bridge" | "initial"
    theta_rad: float = 0.0  # signed turn of a family corner
    fam: CornerFamily | None = None
    ranges: list[tuple[float, float]] = field(default_factory=list)
    d_m: float = math.nan
    pieces: list[Piece] = field(default_factory=list)
    replaced_m: float = 0.0
    limit_m: float = math.nan  # family: footprint reserved on each leg (ranges lie within)

    def reserved_in_m(self) -> float:
        """Length of leg_out's start this manoeuvre may use (now or when compensating)."""
        return self.limit_m if self.fam is not None else self.foot_out_m

    def reserved_out_m(self) -> float:
        """Length of leg_in's end this manoeuvre may use."""
        return self.limit_m if self.fam is not None else self.foot_in_m

    def excess_m(self) -> float:
        if self.fam is not None:
            return self.fam.excess_m(self.d_m)
        return pieces_length_m(self.pieces) - self.replaced_m


def _clean(waypoints_m: ArrayLike) -> tuple[NDArray[np.float64], list[int]]:
    w = np.asarray(waypoints_m, dtype=float)
    if w.ndim != 2 or w.shape[1] != 2 or not np.all(np.isfinite(w)):
        raise ValueError(f"waypoints_m must be a finite (n, 2) array, got shape {w.shape}")
    keep = [0]
    scale = 1e-9 * (1.0 + float(np.max(np.abs(w)))) if w.size else 0.0
    for i in range(1, len(w)):
        if float(np.hypot(*(w[i] - w[keep[-1]]))) > scale:
            keep.append(i)
    if len(keep) < 2:
        raise ValueError("waypoints_m needs at least two distinct waypoints")
    return w[keep], keep


def _legs(w: NDArray[np.float64], index: list[int]) -> _Legs:
    vec = np.diff(w, axis=0)
    length = np.hypot(vec[:, 0], vec[:, 1])
    return _Legs(w[:-1], vec / length[:, None], length, np.arctan2(vec[:, 1], vec[:, 0]), index)


def _wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


def _validate(
    speed_mps: float,
    turn_rate_rad_s: float,
    loiter_turns: int,
    loiter_direction: int,
    mode: str,
    kappa: float | None,
) -> str:
    if not (math.isfinite(speed_mps) and speed_mps > 0.0):
        raise ValueError(f"speed_mps must be positive, got {speed_mps!r}")
    if not (math.isfinite(turn_rate_rad_s) and turn_rate_rad_s > 0.0):
        raise ValueError(f"turn_rate_rad_s must be positive, got {turn_rate_rad_s!r}")
    if int(loiter_turns) != loiter_turns or loiter_turns < 0:
        raise ValueError(f"loiter_turns must be a non-negative integer, got {loiter_turns!r}")
    if loiter_direction not in (1, -1):
        raise ValueError(f"loiter_direction must be +1 or -1, got {loiter_direction!r}")
    if mode not in _MODES:
        raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
    if kappa is not None:
        if mode != "matched":
            raise ValueError("give either mode='min_time'/'through' or kappa, not both")
        if not 0.0 <= kappa <= 1.0:
            raise ValueError(f"kappa must be in [0, 1], got {kappa!r}")
        return "kappa"
    return mode


def _desired_d(fam: CornerFamily, mode: str, kappa: float | None) -> float:
    if mode == "matched":
        return fam.matched_d_m()
    k = 1.0 if mode == "min_time" else 0.0 if mode == "through" else float(kappa or 0.0)
    return fam.d_of_kappa(k)


def _shares(
    wants: list[tuple[float | None, float | None]], length_m: NDArray[np.float64]
) -> list[tuple[float, float]]:
    """Per leg, the footprint limits of the manoeuvres at its start and at its end."""
    out = []
    for (a, b), ell in zip(wants, length_m, strict=True):
        ell = float(ell)
        if a is None or b is None:
            out.append((ell, ell))
            continue
        a, b = min(a, ell), min(b, ell)
        if a + b <= ell:
            slack = 0.5 * (ell - a - b)
            out.append((a + slack, b + slack))
        else:
            out.append((ell * a / (a + b), ell * b / (a + b)))
    return out


def _pose(legs: _Legs, leg: int, along_m: float) -> tuple[float, float, float]:
    e, n = legs.point(leg, along_m)
    return e, n, float(legs.heading_rad[leg])


class BuildCache:
    """Results of the TG's pure sub-problems (Dubins bridges, corner solves) by their exact
    inputs, to share between :func:`build_trajectory` calls whose paths have legs or corners
    in common: one vehicle's candidates, or one path built at several speeds on one
    ``turn_radius_m``. Sharing one changes no result, only the time."""

    def __init__(self) -> None:
        self.bridges: dict[tuple[object, ...], _Manoeuvre] = {}
        self.corners: dict[tuple[object, ...], object] = {}
        # whole manoeuvre plans by path and geometry: with ``turn_radius_m`` fixed, the plan
        # does not depend on the speed, so a path built at several speeds is planned once
        self.plans: dict[tuple[object, ...], list[_Manoeuvre]] = {}

    def plan(
        self,
        w: NDArray[np.float64],
        legs: _Legs,
        radius_m: float,
        mode: str,
        kappa: float | None,
        initial_heading_rad: float | None,
    ) -> list[_Manoeuvre]:
        """:func:`_plan_best` of the cleaned waypoints ``w`` (``legs`` are theirs), memoised
        (the manoeuvres returned are shared: read them, never change them)."""
        key = (w.tobytes(), radius_m, mode, kappa, initial_heading_rad)
        hit = self.plans.get(key)
        if hit is None:
            hit = self.plans[key] = _plan_best(
                legs, radius_m, mode, kappa, initial_heading_rad, self
            )
        return hit

    def ranges(self, fam: CornerFamily, limit_m: float) -> list[tuple[float, float]]:
        key = ("ranges", fam, limit_m)
        hit = self.corners.get(key)
        if hit is None:
            hit = self.corners[key] = feasible_ranges(fam, limit_m)
        return list(hit)  # type: ignore[call-overload]

    def closest_excess(
        self, fam: CornerFamily, ranges: list[tuple[float, float]], target_m: float
    ) -> float:
        key = ("excess", fam, tuple(ranges), target_m)
        hit = self.corners.get(key)
        if hit is None:
            hit = self.corners[key] = _closest_excess(fam, ranges, target_m)
        return float(hit)  # type: ignore[arg-type]

    def desired_d(self, fam: CornerFamily, mode: str, kappa: float | None) -> float:
        key = ("desired", fam, mode, kappa)
        hit = self.corners.get(key)
        if hit is None:
            hit = self.corners[key] = _desired_d(fam, mode, kappa)
        return float(hit)  # type: ignore[arg-type]


def _bridge_memo(memo: BuildCache | None, legs: _Legs, leg_in: int, leg_out: int, limit_in: float,
                 limit_out: float, radius_m: float, start: tuple[float, float, float] | None,
                 matched: bool = True) -> _Manoeuvre:
    """:func:`_bridge`, memoised on everything it reads (the legs it spans, exactly): the
    candidates of one vehicle mostly share their first legs, and so their initial turn."""
    if memo is None:
        return _bridge(legs, leg_in, leg_out, limit_in, limit_out, radius_m, start, matched)
    lo = max(leg_in, 0)
    if start is not None:  # what _bridge does first: an initial turn reaches 4 R at most
        limit_out = min(limit_out, _INITIAL_REACH_R * radius_m)
    key = (leg_in, leg_out, limit_in, limit_out, radius_m, start, matched,
           legs.start_m[lo:leg_out + 1].tobytes(), legs.unit[lo:leg_out + 1].tobytes(),
           legs.length_m[:leg_out + 1].tobytes(), legs.heading_rad[lo:leg_out + 1].tobytes())
    hit = memo.bridges.get(key)
    if hit is None:
        hit = _bridge(legs, leg_in, leg_out, limit_in, limit_out, radius_m, start, matched)
        memo.bridges[key] = hit
    return replace(hit, pieces=list(hit.pieces), ranges=list(hit.ranges))


def _bridge(legs: _Legs, leg_in: int, leg_out: int, limit_in: float, limit_out: float,
            radius_m: float, start: tuple[float, float, float] | None, matched: bool = True
            ) -> _Manoeuvre:
    """Dubins bridge from leg_in (or the ``start`` pose) to leg_out, least |length error|.

    Footprints are tried on a grid of fractions of the shares; where the signed length error
    changes sign between two footprints on the outgoing leg, the footprint of zero error is
    found by ``brentq`` (the bridge is then length-matched). The shortest Dubins word is
    tried first; only if that bridge stays too short (and ``matched``) are the other words
    tried too.
    """
    skipped = float(np.sum(legs.length_m[leg_in + 1:leg_out])) if leg_in >= 0 else 0.0
    if start is not None:
        skipped = float(np.sum(legs.length_m[:leg_out]))
        limit_out = min(limit_out, _INITIAL_REACH_R * radius_m)
    ins = [0.0] if start is not None else [f * limit_in for f in _BRIDGE_FRACTIONS]
    kind = "initial" if start is not None else "bridge"
    best: _Manoeuvre | None = None
    # f_in -> every word's length at the grid's footprints
    grids: dict[float, list[tuple[tuple[float, float, float], list[float]]]] = {}
    for words in ([None], list(range(len(WORDS)))):
        for f_in in ins:
            for word in words:
                best = _better(best, _bridge_search(legs, leg_in, leg_out, f_in, limit_out,
                                                    skipped, radius_m, start, kind, word,
                                                    grids))
            assert best is not None
            if abs(best.excess_m()) <= 1e-6 * radius_m:
                return best
        assert best is not None
        if best.excess_m() > 0.0 or not matched:
            break  # too long: other words are longer still
    assert best is not None
    return best


def _better(best: _Manoeuvre | None, cand: _Manoeuvre | None) -> _Manoeuvre | None:
    if cand is None:
        return best
    if best is None or abs(cand.excess_m()) < abs(best.excess_m()) - 1e-9:
        return cand
    return best


def _bridge_search(legs: _Legs, leg_in: int, leg_out: int, f_in: float, limit_out: float,
                   skipped: float, radius_m: float, start: tuple[float, float, float] | None,
                   kind: str, word: int | None,
                   grids: dict[float, list[tuple[tuple[float, float, float], list[float]]]]
                   | None = None) -> _Manoeuvre | None:
    """Best bridge of one start footprint and one Dubins word (None: the shortest).

    The search compares lengths only (:func:`dubins_lengths`, exactly the lengths of the
    paths); the pieces of the one bridge returned are built at the end. ``grids`` keeps
    every word's length at the grid footprints of each ``f_in`` (the searches of one bridge
    share them: the same numbers, computed once)."""
    a = start if start is not None else _pose(legs, leg_in, float(legs.length_m[leg_in]) - f_in)
    inf = math.inf

    def pick(lengths: list[float]) -> tuple[float, int]:
        """(length, word) of ``word`` or, for None, of the shortest (the first of equals)."""
        if word is not None:
            return lengths[word], word
        best = min(lengths)
        return best, lengths.index(best)

    def entry(f_out: float, length: float, w: int) -> tuple[float, float, int] | None:
        """(footprint, excess, word) of a bridge ending ``f_out`` along leg_out, or None."""
        if length == inf:
            return None
        replaced = f_in + skipped + f_out
        if length <= 1e-12 < replaced:
            return None  # it flies nothing: the path came back to the start's pose
        return f_out, length - replaced, w

    def err(f_out: float) -> float:
        end = _pose(legs, leg_out, f_out)
        length = (min(dubins_lengths(a, end, radius_m)) if word is None
                  else dubins_word_length(a, end, radius_m, word))
        return math.nan if length == inf else length - (f_in + skipped + f_out)

    def better(best: tuple[float, float, int] | None, cand: tuple[float, float, int] | None
               ) -> tuple[float, float, int] | None:  # as _better, on (foot, excess, word)
        if cand is None:
            return best
        if best is None or abs(cand[1]) < abs(best[1]) - 1e-9:
            return cand
        return best

    feet = [f * limit_out for f in _BRIDGE_FRACTIONS]
    if grids is None:
        grids = {}
    if f_in not in grids:
        grids[f_in] = [
            (end, dubins_lengths(a, end, radius_m))
            for end in (_pose(legs, leg_out, f) for f in feet)
        ]
    grid = [entry(f, *pick(ls)) for f, (_, ls) in zip(feet, grids[f_in], strict=True)]
    best: tuple[float, float, int] | None = None
    for lo, hi in zip(grid, grid[1:], strict=False):
        if lo is not None and hi is not None and lo[1] * hi[1] < 0.0:
            try:
                f_out = float(brentq(err, lo[0], hi[0], xtol=1e-9 * radius_m))
            except ValueError:  # the word vanished inside the bracket (NaN)
                continue
            end = _pose(legs, leg_out, f_out)
            best = better(best, entry(f_out, *pick(dubins_lengths(a, end, radius_m))))
            break
    for mv in grid:
        best = better(best, mv)
    if best is None:
        return None
    f_out, _, w = best
    pieces = dubins_word(a, _pose(legs, leg_out, f_out), radius_m, w)
    assert pieces is not None
    return _Manoeuvre(leg_in, leg_out, f_in, f_out, kind, pieces=pieces,
                      replaced_m=f_in + skipped + f_out)


def _closest_excess(fam: CornerFamily, ranges: list[tuple[float, float]], target_m: float) -> float:
    """Centre distance within ``ranges`` whose excess is closest to ``target_m``."""
    best_d, best_gap = math.nan, math.inf
    for lo, hi in ranges:
        d = fam.solve_d(target_m, lo, hi)
        gap = abs(fam.excess_m(d) - target_m)
        if gap < best_gap:
            best_d, best_gap = d, gap
    return best_d


def _closest_d(ranges: list[tuple[float, float]], d_want: float) -> float:
    cands = [min(max(d_want, lo), hi) for lo, hi in ranges]
    return min(cands, key=lambda d: abs(d - d_want))


def _total_excess(mans: list[_Manoeuvre]) -> float:
    return sum(mv.excess_m() for mv in mans)


def _plan_best(
    legs: _Legs,
    radius_m: float,
    mode: str,
    kappa: float | None,
    initial_heading_rad: float | None,
    memo: BuildCache | None = None,
) -> list[_Manoeuvre]:
    """:func:`_plan`, and where the initial turn's excess is left uncompensated, the same
    with the initial bridge joining a later leg (over at most 8 R of path), least error."""
    memo = BuildCache() if memo is None else memo
    best = _plan(legs, radius_m, mode, kappa, initial_heading_rad, 0, memo)
    if mode != "matched" or initial_heading_rad is None:
        return best
    reach = np.cumsum(legs.length_m)
    for q in range(1, len(legs.length_m)):
        if abs(_total_excess(best)) <= 1e-6 * radius_m or reach[q - 1] > 8.0 * radius_m:
            break
        if abs(_wrap(float(legs.heading_rad[q] - legs.heading_rad[q - 1]))) <= _MIN_TURN_RAD:
            continue  # leg q's start share belongs to a real corner only
        cand = _plan(legs, radius_m, mode, kappa, initial_heading_rad, q, memo)
        if abs(_total_excess(cand)) < abs(_total_excess(best)) - 1e-6 * radius_m:
            best = cand
    return best


def _plan(
    legs: _Legs,
    radius_m: float,
    mode: str,
    kappa: float | None,
    initial_heading_rad: float | None,
    initial_reach: int,
    memo: BuildCache | None = None,
) -> list[_Manoeuvre]:
    """Manoeuvres in path order, with footprints, parameters and length compensation.

    ``initial_reach`` > 0 makes the initial bridge join leg ``initial_reach`` directly.
    """
    m = len(legs.length_m)
    thetas = [_wrap(float(legs.heading_rad[j] - legs.heading_rad[j - 1])) for j in range(1, m)]
    fams: list[CornerFamily | None] = [
        corner_family(abs(t), radius_m) if abs(t) > _MIN_TURN_RAD else None for t in thetas
    ]
    memo = BuildCache() if memo is None else memo
    wants_corner = [f.footprint_m(memo.desired_d(f, mode, kappa)) if f else None for f in fams]
    theta0 = None
    if initial_heading_rad is not None:
        theta0 = _wrap(float(legs.heading_rad[0]) - initial_heading_rad)
        if abs(theta0) <= _MIN_TURN_RAD:
            theta0 = None
    want0 = min(_INITIAL_REACH_R * radius_m, float(legs.length_m[0])) if theta0 else None
    # wants[i] = (manoeuvre at the start of leg i, manoeuvre at its end)
    wants = [
        (want0 if i == 0 else wants_corner[i - 1], wants_corner[i] if i < m - 1 else None)
        for i in range(m)
    ]
    shares = _shares(wants, legs.length_m)

    mans: list[_Manoeuvre] = []
    start = None
    if theta0 is not None:
        assert initial_heading_rad is not None
        start = (float(legs.start_m[0][0]), float(legs.start_m[0][1]), initial_heading_rad)
        mans.append(_bridge_memo(memo, legs, -1, 0, 0.0, shares[0][0], radius_m, start,
                            mode == "matched"))
    run_start: int | None = -1 if start is not None else None  # leg_in of an open bridge
    out_short = False  # the open bridge's last corner was cut short by its outgoing leg
    for j, fam in enumerate(fams, start=1):  # corner j joins leg j-1 to leg j
        lim_in, lim_out = shares[j - 1][1], shares[j][0]
        if start is not None and j <= initial_reach:
            mans[-1] = _bridge_memo(memo, legs, -1, j, 0.0, lim_out, radius_m, start,
                                    mode == "matched")
            continue
        if fam is None:
            run_start = None
            continue
        ranges = memo.ranges(fam, min(lim_in, lim_out))
        if ranges:
            run_start = None
            d = (
                memo.closest_excess(fam, ranges, 0.0)
                if mode == "matched"
                else _closest_d(ranges, memo.desired_d(fam, mode, kappa))
            )
            mans.append(
                _Manoeuvre(
                    j - 1,
                    j,
                    fam.footprint_m(d),
                    fam.footprint_m(d),
                    "family",
                    theta_rad=thetas[j - 1],
                    fam=fam,
                    ranges=ranges,
                    d_m=d,
                    limit_m=min(lim_in, lim_out),
                )
            )
            continue
        need = fam.min_footprint_m()
        # Bridge over leg j-1 only if that leg is what is too short (look-ahead over short
        # legs); a long leg between two cut corners keeps both bridges apart.
        if run_start is not None and (lim_in < need or out_short):
            mans.pop()
        else:
            run_start = j - 1
        out_short = lim_out < need
        limit_in = shares[run_start][1] if run_start >= 0 else 0.0
        mans.append(_bridge_memo(memo, legs, run_start, j, limit_in, lim_out, radius_m,
                                 start if run_start == -1 else None, mode == "matched"))
    _relax(mans, legs, mode, kappa, memo)
    if mode == "matched":
        _compensate(mans, 1e-10 * radius_m, memo)
    return mans


def _relax(
    mans: list[_Manoeuvre], legs: _Legs, mode: str, kappa: float | None, memo: BuildCache
) -> None:
    """Hand each family corner the leg length its neighbours left unused, then re-pick it.

    One forward sweep: a corner may grow up to the leg length minus what the previous
    manoeuvre now uses on its incoming leg and what the next one uses on its outgoing leg, so
    manoeuvres still never overlap.
    """
    for k, mv in enumerate(mans):
        if mv.fam is None:
            continue
        prev = mans[k - 1] if k else None
        nxt = mans[k + 1] if k + 1 < len(mans) else None
        prev_out = prev.reserved_in_m() if prev is not None and prev.leg_out == mv.leg_in else 0.0
        next_in = nxt.reserved_out_m() if nxt is not None and nxt.leg_in == mv.leg_out else 0.0
        limit = min(
            float(legs.length_m[mv.leg_in]) - prev_out, float(legs.length_m[mv.leg_out]) - next_in
        )
        ranges = memo.ranges(mv.fam, limit)
        if not ranges:
            continue
        mv.ranges = ranges
        mv.limit_m = limit
        mv.d_m = (
            memo.closest_excess(mv.fam, ranges, 0.0)
            if mode == "matched"
            else _closest_d(ranges, memo.desired_d(mv.fam, mode, kappa))
        )
        mv.foot_in_m = mv.foot_out_m = mv.fam.footprint_m(mv.d_m)


def _compensate(mans: list[_Manoeuvre], tol_m: float, memo: BuildCache) -> None:
    """Move family corners along their family to cancel the summed length error."""
    total = sum(mv.excess_m() for mv in mans)
    for mv in mans:
        if abs(total) <= tol_m or mv.fam is None:
            continue
        before = mv.excess_m()
        mv.d_m = memo.closest_excess(mv.fam, mv.ranges, before - total)
        mv.foot_in_m = mv.foot_out_m = mv.fam.footprint_m(mv.d_m)
        total += mv.excess_m() - before


def _family_pieces(mv: _Manoeuvre) -> list[Piece]:
    assert mv.fam is not None
    s = 1 if mv.theta_rad > 0 else -1
    r = mv.fam.radius_m
    beta = mv.fam.beta_rad(mv.d_m)
    return [(-s, r * beta), (s, r * (mv.fam.theta_rad + 2.0 * beta)), (-s, r * beta)]


class _Builder:
    """Accumulates contiguous primitives from a running state."""

    def __init__(self, state: tuple[float, float, float], speed_mps: float, rate: float):
        self.state = state
        self.s_m = 0.0
        self.prims: list[Primitive] = []
        self.speed_mps = speed_mps
        self.rate = rate

    def add(self, turn_sign: int, length_m: float, source: str, rate: float | None = None
            ) -> None:
        if length_m <= 1e-12:
            return
        p = make_primitive(
            self.state, self.s_m, length_m, turn_sign, self.speed_mps, rate or self.rate, source
        )
        self.prims.append(p)
        self.state = end_state(p)
        self.s_m += length_m

    def straight_to(self, point: tuple[float, float], source: str) -> None:
        e, n, h = self.state
        self.add(0, (point[0] - e) * math.cos(h) + (point[1] - n) * math.sin(h), source)


def _distance_to_legs(xy: NDArray[np.float64], legs: _Legs, lo: int, hi: int
                      ) -> NDArray[np.float64]:
    a = legs.start_m[lo:hi + 1]
    u = legs.unit[lo:hi + 1]
    ell = legs.length_m[lo:hi + 1]
    along = np.clip(np.einsum("pkd,kd->pk", xy[:, None, :] - a[None, :, :], u), 0.0, ell[None, :])
    near = a[None, :, :] + along[..., None] * u[None, :, :]
    return np.hypot(*(xy[:, None, :] - near).transpose(2, 0, 1)).min(axis=1)


def _deviation(prims: list[Primitive], legs: _Legs, lo: int, hi: int, radius_m: float
               ) -> tuple[float, NDArray[np.float64]]:
    """Max distance of the primitives from legs lo..hi (segments), and the sample points.

    Sampled every 0.02 R of arc length, then every 0.0005 R around the largest sample (the
    distance is 1-Lipschitz: within 0.00025 R of the true maximum unless two separate maxima
    lie within 0.01 R of each other).
    """
    starts = np.array([p.s0_m for p in prims])
    tup = tuple(prims)

    def at(s: NDArray[np.float64]) -> NDArray[np.float64]:
        pts = evaluate(tup, starts, s)
        return np.column_stack([pts["east_m"], pts["north_m"]])

    step = 0.02 * radius_m
    s = np.concatenate([np.linspace(p.s0_m, p.end_s_m, 2 + int(p.length_m / step))
                        for p in prims])
    xy = at(s)
    dist = _distance_to_legs(xy, legs, lo, hi)
    s_best = float(s[int(np.argmax(dist))])
    fine = np.clip(np.linspace(s_best - step, s_best + step, 81), s[0], s[-1])
    return max(float(dist.max()), float(_distance_to_legs(at(fine), legs, lo, hi).max())), xy


def build_trajectory(
    waypoints_m: ArrayLike,
    *,
    speed_mps: float,
    turn_rate_rad_s: float,
    initial_heading_rad: float | None = None,
    loiter_turns: int = 0,
    loiter_direction: int = +1,
    mode: str = "matched",
    kappa: float | None = None,
    turn_radius_m: float | None = None,
    initial_speed_mps: float | None = None,
    accel_mps2: float | None = None,
    cache: BuildCache | None = None,
    measure: bool = True,
) -> Trajectory:
    """Turn a waypoint path into a flyable trajectory (paper Sec. III-D, Algorithms 1 and 2).

    Parameters
    ----------
    waypoints_m : (n, 2) array_like
        ENU metres; consecutive duplicates are ignored; at least two distinct points.
    speed_mps : float
        Constant speed V.
    turn_rate_rad_s : float
        The TG's turn-rate bound c (R = V / c).
    initial_heading_rad : float, optional
        Heading at the first waypoint (ENU math convention); default: along the first leg.
    loiter_turns : int
        Full orbits flown at the start (each ``2 pi R`` long, ``2 pi / c`` s).
    loiter_direction : {+1, -1}
        +1 counter-clockwise (left), -1 clockwise.
    mode : {"matched", "min_time", "through"}
        Length-matched kappa per corner, Algorithm 1 everywhere, or Algorithm 2 everywhere.
    kappa : float, optional
        One kappa in [0, 1] for every corner (only with ``mode="matched"``, which it replaces).
    turn_radius_m : float, optional
        Radius of the path's manoeuvres, at least ``V / c`` (the default). A larger one flies
        them below the turn-rate bound (``|u1| = V / turn_radius_m``); with the radius of the
        fastest speed the vehicle may be given, the geometry and so the length no longer
        depend on ``V``: any speed then flies the length its TOT was planned on. Loiter orbits
        keep ``V / c`` (each stays ``2 pi / c`` s).
    initial_speed_mps, accel_mps2 : float, optional
        The speed the vehicle flies at the start and the acceleration it may use: the
        trajectory then starts at that speed and changes to ``V`` at that constant rate
        (:class:`~companion.trajectory.trajectory.SpeedRamp`), a reference the airframe can
        fly. The path's arcs stay within the turn-rate bound for any speed up to
        ``turn_radius_m * c``; a loiter (radius ``V / c``) must not start faster than ``V``.
    cache : BuildCache, optional
        Sub-problems solved by earlier builds given the same cache (same result, faster).
    measure : bool
        False leaves out what only reports use: each corner's ``max_deviation_m`` and
        ``waypoint_miss_m`` (of bridges) are NaN; lengths and primitives are unchanged.

    Returns
    -------
    Trajectory

    Raises
    ------
    ValueError
        On malformed waypoints or out-of-range parameters.

    Examples
    --------
    >>> tr = build_trajectory([[0, 0], [1000, 0], [1000, 1000]], speed_mps=50.0,
    ...                       turn_rate_rad_s=0.5)
    >>> abs(tr.length_m - 2000.0) < 1e-6, round(tr.duration_s, 6)
    (True, 40.0)
    """
    return _build(
        waypoints_m,
        speed_mps=speed_mps,
        turn_rate_rad_s=turn_rate_rad_s,
        initial_heading_rad=initial_heading_rad,
        loiter_turns=loiter_turns,
        loiter_direction=loiter_direction,
        mode=mode,
        kappa=kappa,
        turn_radius_m=turn_radius_m,
        initial_speed_mps=initial_speed_mps,
        accel_mps2=accel_mps2,
        memo=cache,
        measure=measure,
    )


def build_trajectories(
    paths_m: Iterable[ArrayLike],
    *,
    speed_mps: float,
    turn_rate_rad_s: float,
    initial_heading_rad: float | None = None,
    turn_radius_m: float | None = None,
    measure: bool = True,
    cache: BuildCache | None = None,
) -> Iterator[Trajectory]:
    """:func:`build_trajectory` of each path in turn, lazily (take what you need).

    The same trajectories, primitive for primitive, as one :func:`build_trajectory` call per
    path, but cheaper for the candidates of one vehicle: the Dubins bridges (the initial turn
    from ``initial_heading_rad`` above all, which the candidates of one start mostly share)
    are solved once per distinct set of legs they span and reused.

    Parameters
    ----------
    paths_m : iterable of (n, 2) array_like
        Waypoint paths (ENU m), each as for :func:`build_trajectory`.
    speed_mps, turn_rate_rad_s, initial_heading_rad, turn_radius_m
        As for :func:`build_trajectory`, the same for every path.
    measure : bool
        False leaves out what only reports use: each corner's ``max_deviation_m`` and
        ``waypoint_miss_m`` (of bridges) are NaN; lengths and primitives are unchanged.
    cache : BuildCache, optional
        The cache the builds share (default: a new one); pass one on to later builds of the
        same paths (at other speeds, on the same ``turn_radius_m``) to reuse their plans.

    Yields
    ------
    Trajectory
        One per path, in order.
    """
    memo = BuildCache() if cache is None else cache
    for w in paths_m:
        yield _build(
            w,
            speed_mps=speed_mps,
            turn_rate_rad_s=turn_rate_rad_s,
            initial_heading_rad=initial_heading_rad,
            loiter_turns=0,
            loiter_direction=1,
            mode="matched",
            kappa=None,
            turn_radius_m=turn_radius_m,
            initial_speed_mps=None,
            accel_mps2=None,
            memo=memo,
            measure=measure,
        )


def _build(
    waypoints_m: ArrayLike,
    *,
    speed_mps: float,
    turn_rate_rad_s: float,
    initial_heading_rad: float | None,
    loiter_turns: int,
    loiter_direction: int,
    mode: str,
    kappa: float | None,
    turn_radius_m: float | None,
    initial_speed_mps: float | None,
    accel_mps2: float | None,
    memo: BuildCache | None,
    measure: bool,
) -> Trajectory:
    """The body of :func:`build_trajectory` (``memo``: Dubins bridges shared between calls)."""
    mode_used = _validate(speed_mps, turn_rate_rad_s, loiter_turns, loiter_direction, mode, kappa)
    w, index = _clean(waypoints_m)
    legs = _legs(w, index)
    min_radius_m = speed_mps / turn_rate_rad_s
    radius_m = min_radius_m if turn_radius_m is None else float(turn_radius_m)
    if not (math.isfinite(radius_m) and radius_m >= min_radius_m * (1.0 - 1e-12)):
        raise ValueError(f"turn_radius_m must be at least V / c = {min_radius_m:.6g} m, "
                         f"got {turn_radius_m!r}")
    if memo is None:
        mans = _plan_best(legs, radius_m, mode_used, kappa, initial_heading_rad)
    else:
        mans = memo.plan(w, legs, radius_m, mode_used, kappa, initial_heading_rad)
    h_start = float(legs.heading_rad[0]) if initial_heading_rad is None else initial_heading_rad
    rate = min(turn_rate_rad_s, speed_mps / radius_m)  # |u1| of the path's arcs
    b = _Builder((float(w[0][0]), float(w[0][1]), h_start), speed_mps, rate)
    for _ in range(int(loiter_turns)):
        b.add(loiter_direction, 2.0 * math.pi * min_radius_m, "loiter", turn_rate_rad_s)
    loiter_m = b.s_m
    reports: dict[int, CornerReport] = {}
    for mv in mans:
        if mv.leg_in >= 0:
            b.straight_to(
                legs.point(mv.leg_in, float(legs.length_m[mv.leg_in]) - mv.foot_in_m), "leg"
            )
        first = len(b.prims)
        pieces = _family_pieces(mv) if mv.kind == "family" else mv.pieces
        for sign, length in pieces:
            b.add(sign, length, "corner" if mv.kind == "family" else mv.kind)
        reports.update(_reports(mv, b.prims[first:], legs, w, index, radius_m, measure))
    b.straight_to((float(w[-1][0]), float(w[-1][1])), "leg")
    corners = tuple(reports.get(i, _straight_report(i, legs, index)) for i in range(1, len(w) - 1))
    ramp = None
    if initial_speed_mps is not None and accel_mps2 is not None and initial_speed_mps != speed_mps:
        if loiter_turns and initial_speed_mps > speed_mps:
            raise ValueError("a loiter cannot start faster than V: its radius is V / c")
        ramp = SpeedRamp(float(initial_speed_mps), float(speed_mps), float(accel_mps2))
    return Trajectory(
        np.asarray(waypoints_m, dtype=float),
        speed_mps,
        turn_rate_rad_s,
        tuple(b.prims),
        corners,
        reports.get(0),
        float(np.sum(legs.length_m)),
        loiter_m,
        mode_used,
        ramp,
    )


def _straight_report(i: int, legs: _Legs, index: list[int]) -> CornerReport:
    theta = _wrap(float(legs.heading_rad[i] - legs.heading_rad[i - 1]))
    return CornerReport(
        index[i], theta, "straight", math.nan, math.nan, 0.0, 0.0, 0.0, 0.0, (index[i],)
    )


def _reports(
    mv: _Manoeuvre,
    prims: list[Primitive],
    legs: _Legs,
    w: NDArray[np.float64],
    index: list[int],
    radius_m: float,
    measure: bool = True,
) -> dict[int, CornerReport]:
    """Reports of the waypoints smoothed by ``mv`` (keyed by cleaned waypoint index); without
    ``measure``, deviations and bridges' misses are NaN (not sampled)."""
    members = list(range(mv.leg_in + 1, mv.leg_out + 1))  # cleaned waypoint indices
    lo = max(mv.leg_in, 0)
    if not measure:
        dev, xy = math.nan, np.zeros((0, 2))
    elif prims:
        dev, xy = _deviation(prims, legs, lo, mv.leg_out, radius_m)
    else:
        dev, xy = 0.0, np.zeros((0, 2))
    group = tuple(index[i] for i in members)
    out = {}
    for k, i in enumerate(members):
        miss = float(np.min(np.hypot(*(xy - w[i]).T))) if len(xy) else 0.0
        if not measure:
            miss = math.nan
        if mv.kind == "family":
            assert mv.fam is not None
            miss = mv.d_m - mv.fam.radius_m
        theta = (
            _wrap(float(legs.heading_rad[i] - legs.heading_rad[i - 1]))
            if i > 0
            else _wrap(float(legs.heading_rad[0]) - float(prims[0].heading_rad))
        )
        out[i] = CornerReport(
            index[i],
            theta,
            mv.kind,
            mv.fam.kappa(mv.d_m) if mv.fam else math.nan,
            mv.d_m - mv.fam.radius_m if mv.fam else math.nan,
            mv.foot_in_m,
            mv.excess_m() if k == 0 else 0.0,
            dev,
            miss,
            group,
        )
    return out
