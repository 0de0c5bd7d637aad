"""Team time over target TOT* from the members' coordination functions (Sec. III-C, eq. (8)).

Contract
--------
Input: a mapping member id -> :class:`~companion.intercept.coordination.CoordinationFunction`
(each built by that member from its own candidates; TOTs to the target's radar boundary, as
durations from the common plan start).

Output: :class:`TeamTOT`: ``TOT* = argmin_T sum_i J_i(T)`` subject to ``T in cap_i S_TOT,i``,
the total cost there, and per member the candidate path, speed ``V = L / (TOT* - n * orbit
time)`` (within the member's speed range), length, orbit count and loiter extension.

The sum of piecewise-linear, lower semicontinuous envelopes is linear between consecutive
breakpoints of all members, so evaluating it at every piece endpoint of every member is exact.
Members are processed in sorted id order and ties go to the smallest TOT (costs within a
relative 1e-9 of the minimum count as tied), so the result is identical for identical inputs
whatever the mapping's order. Raises :class:`NoCommonTOT` when the feasible sets do not
intersect.
"""

from __future__ import annotations

__all__ = ["MemberChoice", "NoCommonTOT", "TeamTOT", "team_tot"]

import math
from collections.abc import Mapping

import msgspec
import numpy as np
from numpy.typing import NDArray

from companion.intercept.coordination import (
    CoordinationFunction,
    Interval,
    _evaluate_pieces,
    segment_cost,
)

_TIE_REL = 1e-9


class MemberChoice(msgspec.Struct, frozen=True, kw_only=True):
    """What one member flies to meet TOT*.

    Attributes
    ----------
    candidate : int
        Index of the chosen candidate path (into the member's ``lengths_m``).
    speed_mps : float
        Constant speed ``V``, within the member's ``[speed_min_mps, speed_max_mps]``.
    length_m : float
        The chosen path's length to the radar boundary (without the loiter extension).
    extension_m : float
        Loiter extension ``orbits * 2 pi V / c`` flown at the start of the path (0 if none).
    orbits : int
        Number of full loiter circles at the start.
    cost : float
        The member's true cost at TOT* (eq. (3) with the exposure scaling; orbits included).
    """

    candidate: int
    speed_mps: float
    length_m: float
    extension_m: float
    orbits: int
    cost: float


class TeamTOT(msgspec.Struct, frozen=True, kw_only=True):
    """The team's agreed time over target and each member's choice.

    Attributes
    ----------
    tot_s : float
        TOT* in seconds from the plan start, at the target's radar boundary.
    total_cost : float
        Sum of the members' true costs at TOT*.
    choices : dict of str to MemberChoice
        Per member id, in sorted id order.
    """

    tot_s: float
    total_cost: float
    choices: dict[str, MemberChoice]


class NoCommonTOT(ValueError):  # noqa: N818 - the name is the interface contract's
    """The members' feasible TOT sets have no common point.

    Attributes
    ----------
    members : tuple of str
        The members whose feasible sets miss the largest number of other members' sets (both
        of a two-member team; every member if each pair overlaps but the team has no common
        point), plus any member with an empty set. These are the ones worth more candidates.
    pairs : tuple of (str, str)
        Every pair of members whose feasible sets do not overlap.
    feasible_s : dict of str to list of (lo, hi)
        Every member's feasible TOT set.
    k : dict of str to int
        Candidates per member when the failure was final (filled by ``plan_team``).
    """

    def __init__(
        self,
        message: str,
        *,
        members: tuple[str, ...],
        feasible_s: dict[str, list[Interval]],
        pairs: tuple[tuple[str, str], ...] = (),
        k: dict[str, int] | None = None,
    ) -> None:
        super().__init__(message)
        self.members = members
        self.pairs = pairs
        self.feasible_s = feasible_s
        self.k = dict(k or {})


def team_tot(functions: Mapping[str, CoordinationFunction]) -> TeamTOT:
    """Team-optimal TOT* over the intersection of the members' feasible sets.

    Parameters
    ----------
    functions : mapping of str to CoordinationFunction
        One per team member (at least one).

    Returns
    -------
    TeamTOT

    Raises
    ------
    NoCommonTOT
        If the intersection of the feasible sets is empty.
    ValueError
        If ``functions`` is empty.

    Examples
    --------
    >>> from companion.intercept import coordination_function
    >>> f = lambda L, J: coordination_function([L], [J], speed_min_mps=100.0,
    ...     speed_max_mps=150.0, speed_nom_mps=125.0, kappa=0.25)
    >>> team_tot({"b": f(30000.0, 500.0), "a": f(36000.0, 500.0)}).tot_s
    240.0
    """
    if not functions:
        raise ValueError("team_tot needs at least one member")
    ids = sorted(functions)
    segs = [np.asarray(functions[m].segments, dtype=float).reshape(-1, 4) for m in ids]
    points = _candidate_points(segs)
    total = np.zeros(points.shape)
    for seg in segs:
        total += _evaluate_pieces(seg, points)
    if points.size == 0 or not np.isfinite(total).any():
        raise _no_common(ids, functions)
    best = float(total.min())
    i = int(np.flatnonzero(total <= best + _TIE_REL * max(1.0, abs(best)))[0])
    tot = float(points[i])
    choices = {m: _choose(functions[m], seg, tot) for m, seg in zip(ids, segs, strict=True)}
    return TeamTOT(
        tot_s=tot, total_cost=math.fsum(c.cost for c in choices.values()), choices=choices
    )


def _candidate_points(segs: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Sorted unique piece endpoints inside the intersection of the members' hulls."""
    if any(s.shape[0] == 0 for s in segs):
        return np.empty(0)
    lo = max(float(s[:, 0].min()) for s in segs)
    hi = min(float(s[:, 1].max()) for s in segs)
    pts = np.unique(np.concatenate([s[:, :2].ravel() for s in segs]))
    return pts[(pts >= lo) & (pts <= hi)]


def _choose(cf: CoordinationFunction, seg: NDArray[np.float64], tot: float) -> MemberChoice:
    """The member's piece at ``tot`` (lowest value; ties: lower candidate, fewer orbits)."""
    lo, hi, c_lo, c_hi = seg.T
    inside = (lo <= tot) & (tot <= hi)
    width = np.where(hi > lo, hi - lo, 1.0)
    val = np.where(inside, c_lo + (tot - lo) / width * (c_hi - c_lo), np.inf)
    vmin = float(val.min())
    near = np.flatnonzero(val <= vmin + _TIE_REL * max(1.0, abs(vmin)))
    cand_arr = np.asarray(cf.segment_candidate)[near]
    orb_arr = np.asarray(cf.segment_orbits)[near]
    j = int(near[np.lexsort((orb_arr, cand_arr))[0]])
    cand, orbits = cf.segment_candidate[j], cf.segment_orbits[j]
    length = cf.lengths_m[cand]
    loiter_s = orbits * (cf.orbit_time_s or 0.0)
    speed = min(max(length / (tot - loiter_s), cf.speed_min_mps), cf.speed_max_mps)
    cost = segment_cost(
        length,
        cf.threat_costs[cand],
        length / speed + loiter_s,
        orbits=orbits,
        speed_nom_mps=cf.speed_nom_mps,
        kappa=cf.kappa,
        orbit_time_s=cf.orbit_time_s,
        orbit_threat_per_m=cf.orbit_threat_per_m,
    )
    return MemberChoice(
        candidate=int(cand),
        speed_mps=float(speed),
        length_m=float(length),
        extension_m=float(loiter_s * speed),
        orbits=int(orbits),
        cost=float(cost),
    )


def _no_common(ids: list[str], functions: Mapping[str, CoordinationFunction]) -> NoCommonTOT:
    """The failure, naming the members that miss the most other members' sets."""
    feasible = {m: list(functions[m].feasible_s) for m in ids}
    pairs = tuple(
        (ma, mb)
        for a, ma in enumerate(ids)
        for mb in ids[a + 1 :]
        if not _overlap(feasible[ma], feasible[mb])
    )
    misses = {m: sum(m in p for p in pairs) for m in ids}
    worst = max(misses.values())
    empty = {m for m in ids if not feasible[m]}
    members = tuple(m for m in ids if m in empty or (worst > 0 and misses[m] == worst))
    members = members or tuple(ids)  # pairwise overlaps, yet no common point (gaps)
    spans = "; ".join(f"{m}: {_fmt(feasible[m])}" for m in ids)
    return NoCommonTOT(
        f"no common TOT for team {ids}: members {list(members)} miss the others ({spans})",
        members=members,
        feasible_s=feasible,
        pairs=pairs,
    )


def _overlap(a: list[Interval], b: list[Interval]) -> bool:
    return any(max(lo1, lo2) <= min(hi1, hi2) for lo1, hi1 in a for lo2, hi2 in b)


def _fmt(intervals: list[Interval]) -> str:
    return ", ".join(f"[{lo:.1f}, {hi:.1f}] s" for lo, hi in intervals) or "empty"
