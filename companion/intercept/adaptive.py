"""Adaptive intercept manager: raise k, then loiter orbits, until the team has a common TOT.

Contract
--------
The paper (Sec. III-C) notes the intercept manager fails when the feasible TOT sets do not
intersect, and that "the algorithm could be modified so that if the algorithm fails, k is
increased until the algorithm succeeds". :func:`plan_team` does that, then goes one step
beyond the paper:

1. every member starts with ``k`` candidates from ``candidates(member_id, k) -> (lengths_m,
   threat_costs)`` (paths truncated at the target's radar boundary, best first);
2. while :func:`~companion.intercept.team.team_tot` raises ``NoCommonTOT``, ``k`` is doubled
   (capped at ``k_max``) for the members it names (those whose feasible sets miss the most
   other members' sets), and their candidates are fetched again; a
   member whose callable returns fewer paths than asked has no more and is not raised again;
3. if that is exhausted and ``max_orbits > 0``, every member's function is rebuilt with loiter
   variants (``1..max_orbits`` full circles at the start, each adding exactly ``2 pi / c``
   seconds; see :mod:`companion.intercept.coordination`);
4. still none and ``max_delay_s > 0``: as many circles as the gap between the members'
   feasible sets needs, computed, not tried one by one. No member can arrive before
   ``t_lo``, the latest of the members' earliest TOTs, so member ``i`` (orbit time ``T_i``)
   needs at least ``ceil((t_lo - max S_i) / T_i)`` circles; each member is offered the
   circle counts that put its feasible set into the window ``[t_lo, t_lo + W]`` (``W`` two
   orbit times, doubled while there is no common TOT), never more than
   ``max_delay_s / T_i`` circles (the team's patience: what a member may add to its flight
   by loitering);
5. still no common TOT: ``NoCommonTOT`` with the members, their feasible sets and their ``k``
   (and, when the delay bound is what failed, who would have had to wait how long).

Pure: the callables are the only outside contact (``candidates`` usually slices a member's
``k_max`` boundary-truncated k-best paths, which are exactly the k-best prefixes).
"""

from __future__ import annotations

__all__ = ["TeamPlan", "plan_team"]

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from companion.intercept.coordination import CoordinationFunction, coordination_function
from companion.intercept.team import NoCommonTOT, TeamTOT, team_tot

CandidateSource = Callable[[str, int], tuple[ArrayLike, ArrayLike]]
LimitSource = Callable[[str], Mapping[str, float]]


class TeamPlan(NamedTuple):
    """Result of :func:`plan_team` (unpacks as ``tot, k_used, functions``).

    Attributes
    ----------
    tot : TeamTOT
        TOT* and every member's choice (``orbits`` / ``extension_m`` say who loiters).
    k_used : int
        The largest ``k`` any member asked for; each member's own is
        ``len(functions[m].lengths_m)``.
    functions : dict of str to CoordinationFunction
        The functions TOT* was computed from (what each member publishes); loiter variants
        were needed iff their ``max_orbits > 0``.
    """

    tot: TeamTOT
    k_used: int
    functions: dict[str, CoordinationFunction]


def plan_team(
    members: Sequence[str],
    candidates: CandidateSource,
    limits: LimitSource,
    *,
    kappa: float,
    k: int = 10,
    k_max: int = 80,
    max_orbits: int = 0,
    orbit_cost_tol: float = 1.0,
    max_delay_s: float = 0.0,
) -> TeamPlan:
    """Find a common TOT for a team, raising k and then adding loiter orbits as needed.

    Parameters
    ----------
    members : sequence of str
        The team's member ids (at least one; order does not matter).
    candidates : callable ``(member_id, k) -> (lengths_m, threat_costs)``
        The ``k`` best candidates of a member (fewer if it has no more), to the radar boundary.
    limits : callable ``member_id -> mapping``
        The member's keyword arguments for :func:`coordination_function`: ``speed_min_mps``,
        ``speed_max_mps``, ``speed_nom_mps``, and optionally ``orbit_time_s`` (``2 pi / c``,
        needed when ``max_orbits > 0``) and ``orbit_threat_per_m``.
    kappa : float
        Length weight of eq. (3).
    k, k_max : int
        Initial and largest number of candidates per member (``1 <= k <= k_max``).
    max_orbits : int
        Largest number of loiter circles offered in the last stage (0: no loiter stage).
    orbit_cost_tol : float
        Chord tolerance of the loiter variants' cost.
    max_delay_s : float
        Longest loiter a member may fly in the last stage (0: no such stage); members
        without ``orbit_time_s`` never loiter.

    Returns
    -------
    TeamPlan

    Raises
    ------
    NoCommonTOT
        When neither more candidates nor orbits give a common TOT (``err.k`` holds each
        member's last ``k``).
    """
    if not 1 <= k <= k_max:
        raise ValueError(f"need 1 <= k <= k_max, got k={k}, k_max={k_max}")
    ids = sorted(members)
    lim: dict[str, dict[str, Any]] = {m: dict(limits(m)) for m in ids}
    ks = dict.fromkeys(ids, k)
    data = {m: _fetch(candidates, m, k) for m in ids}
    exhausted = {m for m in ids if len(data[m][0]) < k}

    def build(m: str, orbits: int) -> CoordinationFunction:
        loiters = bool(lim[m].get("orbit_time_s"))  # a member without an orbit time never does
        return coordination_function(
            data[m][0], data[m][1], kappa=kappa, max_orbits=orbits if loiters else 0,
            orbit_cost_tol=orbit_cost_tol, **lim[m],
        )  # fmt: skip

    functions = {m: build(m, 0) for m in ids}
    while True:
        try:
            return TeamPlan(team_tot(functions), max(ks.values()), functions)
        except NoCommonTOT as err:
            last = err
            raise_ = [m for m in err.members if m not in exhausted and ks[m] < k_max]
        if not raise_:
            break
        for m in raise_:
            ks[m] = min(2 * ks[m], k_max)
            data[m] = _fetch(candidates, m, ks[m])
            if len(data[m][0]) < ks[m]:
                exhausted.add(m)
            functions[m] = build(m, 0)
    plain = dict(functions)
    if max_orbits > 0:
        functions = {m: build(m, max_orbits) for m in ids}
        try:
            return TeamPlan(team_tot(functions), max(ks.values()), functions)
        except NoCommonTOT as err:
            last = err
    if max_delay_s > 0.0:
        try:
            tot, functions = _loiter_to_meet(plain, data, lim, kappa, orbit_cost_tol, max_delay_s)
            return TeamPlan(tot, max(ks.values()), functions)
        except NoCommonTOT as err:
            last = err
    raise NoCommonTOT(
        f"{last} after raising k (k={ks}, k_max={k_max}), max_orbits={max_orbits} and "
        f"max_delay_s={max_delay_s:g}",
        members=last.members,
        feasible_s=last.feasible_s,
        pairs=last.pairs,
        k=ks,
    )


def _loiter_to_meet(
    plain: Mapping[str, CoordinationFunction],
    data: Mapping[str, tuple[list[float], list[float]]],
    lim: Mapping[str, Mapping[str, float]],
    kappa: float,
    orbit_cost_tol: float,
    max_delay_s: float,
) -> tuple[TeamTOT, dict[str, CoordinationFunction]]:
    """Stage 4 of :func:`plan_team`: the circle counts the gap between the feasible sets
    needs, in a window after the latest earliest TOT that doubles until the delay bound."""
    ids = sorted(plain)
    spans = {m: plain[m].feasible_s for m in ids}
    empty = tuple(m for m in ids if not spans[m])
    if empty:
        raise NoCommonTOT(
            f"no feasible TOT for {list(empty)}", members=empty,
            feasible_s={m: list(spans[m]) for m in ids},
        )  # fmt: skip
    t_lo = max(spans[m][0][0] for m in ids)
    orbit = {m: float(lim[m].get("orbit_time_s") or 0.0) for m in ids}
    most = {m: int(max_delay_s / orbit[m] + 1e-9) if orbit[m] > 0.0 else 0 for m in ids}
    least = {m: _circles_to_reach(spans[m][-1][1], t_lo, orbit[m]) for m in ids}
    short = {m: t_lo - spans[m][-1][1] for m in ids if least[m] > most[m]}
    if short:  # someone would have to wait longer than the team's patience
        waits = ", ".join(f"{m} {short[m]:.0f} s" for m in sorted(short))
        raise NoCommonTOT(
            f"no common TOT for team {ids} within max_delay_s = {max_delay_s:g} s: the "
            f"others arrive {t_lo:.1f} s at the earliest and {waits} too early",
            members=tuple(sorted(short)),
            feasible_s={m: list(spans[m]) for m in ids},
        )
    width = 2.0 * max(orbit.values())
    reach = max_delay_s + max(spans[m][-1][1] - spans[m][0][0] for m in ids)
    while True:
        functions = {}
        for m in ids:
            top = min(most[m], _circles_to_reach(spans[m][0][0], t_lo + width, orbit[m]) - 1)
            top = max(top, least[m])
            if top == 0:
                functions[m] = plain[m]
                continue
            extra: dict[str, Any] = {**lim[m], "min_orbits": least[m], "max_orbits": top}
            functions[m] = coordination_function(
                data[m][0], data[m][1], kappa=kappa, orbit_cost_tol=orbit_cost_tol, **extra
            )
        try:
            return team_tot(functions), functions
        except NoCommonTOT:
            if width >= reach:
                raise
        width *= 2.0


def _circles_to_reach(t_s: float, goal_s: float, orbit_s: float) -> int:
    """Fewest whole circles of ``orbit_s`` that bring ``t_s`` to ``goal_s`` or later."""
    if t_s >= goal_s:
        return 0
    if orbit_s <= 0.0:
        return 1 << 30
    return int(np.ceil((goal_s - t_s) / orbit_s - 1e-12))


def _fetch(candidates: CandidateSource, member: str, k: int) -> tuple[list[float], list[float]]:
    lengths, threats = candidates(member, k)
    return _floats(lengths, k), _floats(threats, k)


def _floats(values: ArrayLike, k: int) -> list[float]:
    out: list[float] = np.asarray(values, dtype=float).reshape(-1)[:k].tolist()
    return out
