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
4. still no common TOT: ``NoCommonTOT`` with the members, their feasible sets and their ``k``.

Pure: the callable is the only outside contact (it usually wraps
``companion.planner.k_best_paths``).
"""

from __future__ import annotations

__all__ = ["MemberSpec", "TeamPlan", "plan_team"]

import math
from collections.abc import Callable, Mapping

import msgspec
import numpy as np
from numpy.typing import ArrayLike

from companion.intercept.coordination import CoordinationFunction, coordination_function
from companion.intercept.team import NoCommonTOT, TeamTOT, team_tot

CandidateSource = Callable[[str, int], tuple[ArrayLike, ArrayLike]]


class MemberSpec(msgspec.Struct, frozen=True, kw_only=True):
    """A team member's flight envelope for the intercept manager.

    Attributes
    ----------
    speed_min_mps, speed_max_mps : float
        Speed range, ``0 < min < max``.
    speed_nom_mps : float, optional
        Speed at which the candidates' threat costs hold; default the middle of the range.
    turn_rate_rad_s : float, optional
        The trajectory generator's turn rate ``c`` (loiter circles take ``2 pi / c``); needed
        only when orbits are allowed.
    orbit_threat_per_m : float
        Threat cost per metre of loiter orbit at the nominal speed (0: the start is safe).
    """

    speed_min_mps: float
    speed_max_mps: float
    speed_nom_mps: float | None = None
    turn_rate_rad_s: float | None = None
    orbit_threat_per_m: float = 0.0


class TeamPlan(msgspec.Struct, frozen=True, kw_only=True):
    """Result of :func:`plan_team`.

    Attributes
    ----------
    team : TeamTOT
        TOT* and every member's choice (``orbits`` / ``extension_m`` say who loiters).
    functions : dict of str to CoordinationFunction
        The functions TOT* was computed from (what each member publishes).
    k : dict of str to int
        Candidates each member last asked for (a member whose source ran out holds fewer).
    instantiations : int
        How many times the team's TOT* was attempted (1 = first try succeeded).
    used_orbits : bool
        Whether the loiter stage was needed.
    """

    team: TeamTOT
    functions: dict[str, CoordinationFunction]
    k: dict[str, int]
    instantiations: int
    used_orbits: bool


def plan_team(
    candidates: CandidateSource,
    members: Mapping[str, MemberSpec],
    *,
    kappa: float,
    k: int = 10,
    k_max: int = 80,
    max_orbits: int = 0,
    orbit_cost_tol: float = 1.0,
) -> TeamPlan:
    """Find a common TOT for a team, raising k and then adding loiter orbits as needed.

    Parameters
    ----------
    candidates : callable ``(member_id, k) -> (lengths_m, threat_costs)``
        The ``k`` best candidates of a member (fewer if it has no more), to the radar boundary.
    members : mapping of str to MemberSpec
        The team (at least one member).
    kappa : float
        Length weight of eq. (3).
    k, k_max : int
        Initial and largest number of candidates per member (``1 <= k <= k_max``).
    max_orbits : int
        Largest number of loiter circles offered in the last stage (0: no loiter stage).
    orbit_cost_tol : float
        Chord tolerance of the loiter variants' cost.

    Returns
    -------
    TeamPlan

    Raises
    ------
    NoCommonTOT
        When neither more candidates nor orbits give a common TOT.
    """
    if not 1 <= k <= k_max:
        raise ValueError(f"need 1 <= k <= k_max, got k={k}, k_max={k_max}")
    if max_orbits > 0:
        missing = [m for m, s in members.items() if not s.turn_rate_rad_s]
        if missing:
            raise ValueError(f"max_orbits > 0 needs turn_rate_rad_s for {sorted(missing)}")
    ids = sorted(members)
    ks = dict.fromkeys(ids, k)
    data = {m: _fetch(candidates, m, k) for m in ids}
    exhausted = {m for m in ids if len(data[m][0]) < k}

    def build(orbits: int) -> dict[str, CoordinationFunction]:
        return {m: _function(data[m], members[m], kappa, orbits, orbit_cost_tol) for m in ids}

    attempts = 0
    functions = build(0)
    while True:
        attempts += 1
        try:
            result = team_tot(functions)
        except NoCommonTOT as err:
            raise_ = [m for m in err.members if m not in exhausted and ks[m] < k_max]
            if not raise_:
                last = err
                break
            for m in raise_:
                ks[m] = min(2 * ks[m], k_max)
                data[m] = _fetch(candidates, m, ks[m])
                if len(data[m][0]) < ks[m]:
                    exhausted.add(m)
                functions[m] = _function(data[m], members[m], kappa, 0, orbit_cost_tol)
            continue
        return TeamPlan(
            team=result, functions=functions, k=ks, instantiations=attempts, used_orbits=False
        )
    if max_orbits > 0:
        attempts += 1
        functions = build(max_orbits)
        try:
            result = team_tot(functions)
        except NoCommonTOT as err:
            last = err
        else:
            return TeamPlan(
                team=result, functions=functions, k=ks, instantiations=attempts, used_orbits=True
            )
    raise NoCommonTOT(
        f"{last} after raising k (k={ks}, k_max={k_max}) and max_orbits={max_orbits}",
        members=last.members,
        feasible_s=last.feasible_s,
        pairs=last.pairs,
        k=ks,
    )


def _fetch(candidates: CandidateSource, member: str, k: int) -> tuple[list[float], list[float]]:
    lengths, threats = candidates(member, k)
    return _floats(lengths, k), _floats(threats, k)


def _floats(values: ArrayLike, k: int) -> list[float]:
    out: list[float] = np.asarray(values, dtype=float).reshape(-1)[:k].tolist()
    return out


def _function(
    data: tuple[list[float], list[float]],
    spec: MemberSpec,
    kappa: float,
    orbits: int,
    tol: float,
) -> CoordinationFunction:
    nom = spec.speed_nom_mps or 0.5 * (spec.speed_min_mps + spec.speed_max_mps)
    return coordination_function(
        data[0],
        data[1],
        speed_min_mps=spec.speed_min_mps,
        speed_max_mps=spec.speed_max_mps,
        speed_nom_mps=nom,
        kappa=kappa,
        orbit_time_s=2.0 * math.pi / spec.turn_rate_rad_s if spec.turn_rate_rad_s else None,
        max_orbits=orbits,
        orbit_threat_per_m=spec.orbit_threat_per_m,
        orbit_cost_tol=tol,
    )
