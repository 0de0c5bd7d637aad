"""The epoch pipeline: one vehicle's part of one planning epoch, from inputs to outputs (pure).

Contract
--------
An epoch (the paper's Fig. 2, one UAV; Sec. III) in five stages, each a method of
:class:`EpochPlanner` on plain data (no I/O, no clock, deterministic):

1. :meth:`~EpochPlanner.table`: k-best Voronoi paths from the vehicle's start at the epoch
   start to every open target (Sec. III-A) -> its :class:`CostTable` (median length, median
   threat per target: the target manager's input, what the vehicle publishes);
2. :meth:`~EpochPlanner.assignment`: G* from every member's table (Sec. III-B, eq. 5-7);
3. :meth:`~EpochPlanner.team_message`: the assigned target's candidates cut at its radar
   boundary and checked as flown (the TG's flyable lengths), and their coordination function
   (Sec. III-C) -> :class:`TeamMessage`, plus the :class:`MemberCandidates` kept for stage 5;
4. :meth:`~EpochPlanner.team`: TOT* from the team's messages (identical on every member);
5. :meth:`~EpochPlanner.trajectory` / :meth:`~EpochPlanner.late_trajectory`: the TG's
   trajectory to the boundary at TOT* (Sec. III-D).

The same planner serves ``companion plan`` (:func:`plan_epoch`: every vehicle in one
process), each vehicle's planning worker (``companion.vehicle.worker``, in a process of its
own so that planning never delays a setpoint) and the tests, so a team's negotiated plan
equals ``companion plan`` on the same inputs. Times are mission seconds where absolute
(``t_propose_s``) and durations from the epoch's start otherwise (TOT).

The planner caches the threat graph of the last threat sets it saw (the graph depends on
the threats only) and, per vehicle and target, the TG plans of stage 3's builds from the
start it last planned from (stage 5 builds one of those paths again, at another speed, on
the same geometry); those caches are its only state, and neither changes a result.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import msgspec
import numpy as np

from companion.assign import AssignmentResult, Satisficing
from companion.epoch.plan import (
    BoundaryCandidates,
    EpochInput,
    MissionPlan,
    TeamResult,
    Unreachable,
    VehicleStart,
    assign_targets,
    cost_row,
    flyable_count,
    late_trajectory,
    member_boundary,
    member_limits,
    team_plan,
    threat_graph,
    vehicle_candidates,
    vehicle_trajectory,
)
from companion.intercept import CoordinationFunction, coordination_function
from companion.mission import Mission
from companion.planner import CandidatePath, ThreatGraph
from companion.trajectory import BuildCache, Trajectory

__all__ = [
    "Assignment",
    "CostTable",
    "EpochPlanner",
    "MemberCandidates",
    "Radio",
    "TeamMessage",
    "Threats",
    "compute_assignment",
    "compute_team",
    "epoch_start",
    "exclusions",
    "plan_epoch",
    "unreachable_targets",
]


# -- what crosses between vehicles (the comms layer wraps these in versioned envelopes) ----


class CostTable(msgspec.Struct, frozen=True, kw_only=True):
    """A vehicle's table for one epoch: its median costs to every target it considered."""

    uav: str
    t_propose_s: float  # proposed epoch start (mission time)
    targets: list[str]
    median_length_m: list[float]  # inf: unreachable
    median_threat: list[float]
    visited: list[str]  # targets this vehicle knows are visited
    committed_to: str | None = None  # kept target (commit rule), not in the auction
    #: why each target of ``targets`` with an infinite median has no candidate (its
    #: ``threat`` is the id of the threat whose keep-out blocks it, if one does)
    unreachable: dict[str, Unreachable] = msgspec.field(default_factory=dict)


class TeamMessage(msgspec.Struct, frozen=True, kw_only=True):
    """A member's contribution to its team's TOT*: its coordination function.

    A member first sends its first ``planner.k`` candidates only (``more``: it has more):
    the adaptive k reads beyond them for about one team in thirty, and building the others
    was half the cost of a team message. A team that needs them (``TeamResult.needs``) gets
    every candidate in a second message (``full``), whose first ``prefix`` candidates are
    those of the first (the radio's compact form codes them apart, so they decode alike).
    """

    uav: str
    target: str
    cf: CoordinationFunction
    boundary_lengths_m: list[float]  # candidates to the radar boundary (adaptive k)
    boundary_threats: list[float]
    more: bool = False  # only the first planner.k candidates: the member has more
    prefix: int = 0  # a full message's candidates also sent in its first (0: none)


class Radio(Protocol):
    """What crossing the team's radio does to the payloads (``companion.epoch.wire``'s
    compact forms round it): every member computes on what it decodes, its own included."""

    def table(self, table: CostTable) -> CostTable: ...

    def message(self, message: TeamMessage) -> TeamMessage: ...


# -- the epoch's inputs and intermediate results ---------------------------------------------


@dataclass(frozen=True)
class Threats:
    """The threats a vehicle knows: ENU centres ``(n, 2)`` m and lethal radii ``(n,)`` m
    (None: no keep-out, the paths are planned on the threat costs alone)."""

    positions_m: np.ndarray
    lethal_radius_m: np.ndarray | None = None
    ids: tuple[str, ...] | None = None  # one per threat (reasons name them); None: indices

    @classmethod
    def of(cls, known: dict[str, tuple[tuple[float, float], float]]) -> Threats:
        """From ``{id: ((east_m, north_m), lethal_radius_m)}`` (its insertion order)."""
        pos = np.array([p for p, _ in known.values()], dtype=float).reshape(-1, 2)
        return cls(pos, np.array([r for _, r in known.values()], dtype=float), tuple(known))

    @staticmethod
    def known_of(mission: Mission) -> dict[str, tuple[tuple[float, float], float]]:
        """The mission's known threats as ``{id: ((east_m, north_m), lethal_radius_m)}``
        (its pop-ups are not known until reported)."""
        return {
            tid: ((float(t.position_m[0]), float(t.position_m[1])), t.lethal_radius_m)
            for tid, t in zip(mission.threat_ids(), mission.threats, strict=True)
        }

    def name(self, index: int) -> str:
        """The id of threat ``index`` (``threat<index>`` without ids)."""
        return self.ids[index] if self.ids is not None else f"threat{index}"


@dataclass(frozen=True)
class MemberCandidates:
    """What stage 3 keeps for stage 5: the start it planned from, the k_max paths to the
    target (``wide``, full length) and their flyable boundary cuts (``boundary``)."""

    target: str
    start: VehicleStart
    wide: tuple[CandidatePath, ...]
    boundary: BoundaryCandidates


@dataclass(frozen=True)
class Assignment:
    """Stage 2's result: every table's vehicle -> its target (None: unassigned)."""

    assigned: dict[str, str | None]
    value: float
    open_targets: list[str]
    satisficing: Satisficing | None = None
    result: AssignmentResult | None = None


def epoch_start(tables: dict[str, CostTable]) -> float:
    """The epoch's start: the latest start any member proposed (the same for every member)."""
    return max(t.t_propose_s for t in tables.values())


def compute_assignment(
    mission: Mission,
    tables: dict[str, CostTable],
    excluded: Mapping[str, Collection[str]] | None = None,
) -> Assignment:
    """G* from the members' tables (deterministic: rows in mission order, columns too).

    Committed vehicles keep their target (it leaves the auction); the others bid for the
    targets no table knows as visited. ``excluded`` maps a target to the vehicles that may
    not bid for it (their entry counts as unreachable): the re-assignment after a team
    failed (:func:`exclusions`), the same on every member for the same tables.
    """
    order = [u.id for u in mission.uavs if u.id in tables]
    visited = set().union(*(set(t.visited) for t in tables.values())) if tables else set()
    committed = {t.committed_to for t in tables.values() if t.committed_to}
    open_targets = [
        t.id
        for t in mission.targets
        if t.id not in visited
        and t.id not in committed
        and any(t.id in tab.targets for tab in tables.values())
    ]
    bidders = [u for u in order if tables[u].committed_to is None]
    assigned: dict[str, str | None] = {
        u: tables[u].committed_to for u in order if tables[u].committed_to
    }
    if not (bidders and open_targets):
        assigned.update(dict.fromkeys(bidders))
        return Assignment({u: assigned[u] for u in order}, 0.0, open_targets)
    ml = np.full((len(bidders), len(open_targets)), np.inf)
    mt = np.full((len(bidders), len(open_targets)), np.inf)
    for i, u in enumerate(bidders):
        col = {t: j for j, t in enumerate(tables[u].targets)}
        for j, t in enumerate(open_targets):
            if t in col and u not in (excluded or {}).get(t, ()):
                ml[i, j] = tables[u].median_length_m[col[t]]
                mt[i, j] = tables[u].median_threat[col[t]]
    sat, result = assign_targets(mission, open_targets, ml, mt)
    for u, choice in zip(bidders, result.assignment, strict=True):
        assigned[u] = open_targets[choice] if choice is not None else None
    return Assignment(
        {u: assigned[u] for u in order}, float(result.value), open_targets, sat, result
    )


def exclusions(
    failed: Mapping[str, TeamResult], excluded: Mapping[str, Collection[str]] | None = None
) -> dict[str, tuple[str, ...]]:
    """``excluded`` plus, for every failed team, its target -> the members to leave out
    (``TeamResult.blocking``: those whose feasible sets miss the most others', or that had
    no flyable candidate; all members when none is named), sorted."""
    out = {t: set(ms) for t, ms in (excluded or {}).items()}
    for target, team in failed.items():
        if team.tot is None:
            out.setdefault(target, set()).update(team.blocking or team.members)
    return {t: tuple(sorted(ms)) for t, ms in sorted(out.items())}


def unreachable_targets(
    tables: Mapping[str, CostTable], mission: Mission | None = None
) -> dict[str, list[dict[str, str | None]]]:
    """The targets no table reaches: ``{target: [{"uav", "reason", "threat"}, ...]}``, one
    entry per vehicle that considered it (in mission order of the targets when given)."""
    order = [t.id for t in mission.targets] if mission is not None else None
    seen: dict[str, list[dict[str, str | None]]] = {}
    reached: set[str] = set()
    for uav, tab in sorted(tables.items()):
        for t, length in zip(tab.targets, tab.median_length_m, strict=True):
            if np.isfinite(length):
                reached.add(t)
                continue
            why = tab.unreachable.get(t)
            seen.setdefault(t, []).append(
                {
                    "uav": uav,
                    "reason": why.reason if why else "no candidate",
                    "threat": why.threat if why else None,
                }
            )
    out = {t: v for t, v in seen.items() if t not in reached}
    if order is not None:
        out = {t: out[t] for t in order if t in out}
    return out


def compute_team(mission: Mission, target: str, messages: dict[str, TeamMessage]) -> TeamResult:
    """TOT* of a team from its members' messages (identical on every member; with
    ``needs`` instead when members that sent their first candidates only must send all)."""
    limits: dict[str, dict[str, float]] = {}
    boundary = {}
    for u, msg in sorted(messages.items()):
        cf = msg.cf
        limits[u] = {
            "speed_min_mps": cf.speed_min_mps,
            "speed_max_mps": cf.speed_max_mps,
            "speed_nom_mps": cf.speed_nom_mps,
            "orbit_threat_per_m": cf.orbit_threat_per_m,
        }
        if cf.orbit_time_s is not None:
            limits[u]["orbit_time_s"] = cf.orbit_time_s
        boundary[u] = BoundaryCandidates(
            (), np.asarray(msg.boundary_lengths_m), np.asarray(msg.boundary_threats)
        )
    truncated = [u for u, msg in messages.items() if msg.more]
    return team_plan(mission, target, limits, boundary, truncated)


# -- the planner ------------------------------------------------------------------------------


@dataclass
class EpochPlanner:
    """The five stages for the vehicles of one mission (see the module docstring)."""

    mission: Mission
    graphs_kept: int = 2
    _graphs: OrderedDict[bytes, ThreatGraph] = field(default_factory=OrderedDict, repr=False)
    # (uav, target) -> the start of stage 3's builds and their cache (one start per uav)
    _builds: dict[tuple[str, str], tuple[VehicleStart, BuildCache]] = field(
        default_factory=dict, repr=False
    )

    def graph(self, threats: Threats) -> ThreatGraph:
        """The Voronoi threat graph of these threats (built once per threat set)."""
        key = np.ascontiguousarray(threats.positions_m, dtype=float).tobytes()
        graph = self._graphs.get(key)
        if graph is None:
            graph = threat_graph(self.mission, threats.positions_m)
            self._graphs[key] = graph
            while len(self._graphs) > self.graphs_kept:
                self._graphs.popitem(last=False)
        self._graphs.move_to_end(key)
        return graph

    def candidates(
        self, uav_id: str, start: VehicleStart, targets: list[str], threats: Threats
    ) -> dict[str, list[CandidatePath]]:
        """Stage 1's paths: the k-best paths to every target in ``targets``."""
        return self.candidates_why(uav_id, start, targets, threats)[0]

    def candidates_why(
        self, uav_id: str, start: VehicleStart, targets: list[str], threats: Threats
    ) -> tuple[dict[str, list[CandidatePath]], dict[str, Unreachable]]:
        """:meth:`candidates` and why each target left without one has none (the threat
        named by its id)."""
        why: dict[str, Unreachable] = {}
        paths = vehicle_candidates(
            self.graph(threats),
            self.mission,
            start,
            targets,
            uav_id=uav_id,
            lethal_radius_m=threats.lethal_radius_m,
            reasons=why,
        )
        named = {}
        for t, w in why.items():
            j = w.threat_index
            named[t] = w if j is None else msgspec.structs.replace(
                w,
                reason=w.reason.replace(f"threat {j} ", f"threat {threats.name(j)} "),
                threat=threats.name(j),
            )
        return paths, named

    def table(
        self,
        uav_id: str,
        start: VehicleStart,
        targets: list[str],
        threats: Threats,
        *,
        t_propose_s: float,
        visited: list[str],
        committed_to: str | None = None,
    ) -> CostTable:
        """Stage 1: the vehicle's table (a committed vehicle bids for nothing)."""
        cands, why = (
            ({}, {}) if committed_to else self.candidates_why(uav_id, start, targets, threats)
        )
        return _table(uav_id, targets, cands, t_propose_s, visited, committed_to, why)

    def assignment(
        self,
        tables: dict[str, CostTable],
        excluded: Mapping[str, Collection[str]] | None = None,
    ) -> Assignment:
        """Stage 2: G* (:func:`compute_assignment`; ``excluded``: see there)."""
        return compute_assignment(self.mission, tables, excluded)

    def reassignment(
        self,
        tables: dict[str, CostTable],
        failed: Mapping[str, TeamResult],
        excluded: Mapping[str, Collection[str]] | None = None,
    ) -> tuple[Assignment, dict[str, tuple[str, ...]]]:
        """Stage 2 again after stage 4 failed for the teams ``failed`` (target -> result):
        G* without their blocking members on their targets, and the exclusions used (pass
        them back as ``excluded`` if a team of the new assignment fails too). Every member
        computes the same from the same tables and failures."""
        ex = exclusions(failed, excluded)
        return compute_assignment(self.mission, tables, ex), ex

    def unreachable(self, tables: Mapping[str, CostTable]) -> dict[str, list[dict[str, Any]]]:
        """The targets no member can reach, each with every member's reason
        (:func:`unreachable_targets`)."""
        return unreachable_targets(tables, self.mission)

    def member_candidates(
        self,
        uav_id: str,
        start: VehicleStart,
        target: str,
        threats: Threats,
        first: int | None = None,
    ) -> MemberCandidates | None:
        """Stage 3's candidates: k_max paths to ``target`` cut at its radar boundary and
        checked as flown (2k of them, :func:`~companion.epoch.plan.flyable_candidates`; the
        first ``first`` of them only, when given); None when none flies clear of every
        lethal radius."""
        cache = self._build_cache(uav_id, start, target)
        wide, bc = member_boundary(
            self.graph(threats),
            self.mission,
            uav_id,
            start,
            target,
            lethal_radius_m=threats.lethal_radius_m,
            cache=cache,
            first=first,
        )
        if len(bc.lengths_m) == 0:
            return None
        return MemberCandidates(target, start, tuple(wide), bc)

    def message(
        self, uav_id: str, cands: MemberCandidates, threats: Threats, *, more: bool = False,
        prefix: int = 0,
    ) -> TeamMessage:
        """Stage 3's message: the coordination function over the first k candidates."""
        m = self.mission
        k = m.planner.k
        bc = cands.boundary
        lim = member_limits(
            m,
            uav_id,
            cands.start,
            threats.positions_m,
            bc.lengths_m[:k],
            lethal_radius_m=threats.lethal_radius_m,
            target_m=next(((t.position_m[0], t.position_m[1]) for t in m.targets
                           if t.id == cands.target),
                          None),
        )
        cf = coordination_function(
            bc.lengths_m[:k],
            bc.threat_costs[:k],
            kappa=m.planner.kappa,
            speed_min_mps=lim["speed_min_mps"],
            speed_max_mps=lim["speed_max_mps"],
            speed_nom_mps=lim["speed_nom_mps"],
            orbit_time_s=lim.get("orbit_time_s"),
            orbit_threat_per_m=lim["orbit_threat_per_m"],
        )
        return TeamMessage(
            uav=uav_id,
            target=cands.target,
            cf=cf,
            boundary_lengths_m=[float(x) for x in bc.lengths_m],
            boundary_threats=[float(x) for x in bc.threat_costs],
            more=more,
            prefix=prefix,
        )

    def team_message(
        self,
        uav_id: str,
        start: VehicleStart,
        target: str,
        threats: Threats,
        full: bool = False,
    ) -> tuple[TeamMessage, MemberCandidates] | None:
        """Stage 3: the member's message and the candidates it was built from (None: this
        vehicle has no flyable candidate to ``target`` from ``start``, it abstains).

        The first message of an epoch carries the first ``planner.k`` candidates (``more``
        when there may be others); ``full``: the message with every candidate, sent when the
        team needs them (:class:`TeamMessage`)."""
        k = self.mission.planner.k
        lazy = flyable_count(self.mission) > k
        cands = self.member_candidates(
            uav_id, start, target, threats, None if full or not lazy else k
        )
        if cands is None:
            return None
        if full:  # the first message's candidates are its first k (when there are more)
            prefix = k if lazy and len(cands.boundary.lengths_m) > k else 0
            return self.message(uav_id, cands, threats, prefix=prefix), cands
        more = lazy and len(cands.boundary.lengths_m) == k
        return self.message(uav_id, cands, threats, more=more), cands

    def team(self, target: str, messages: dict[str, TeamMessage]) -> TeamResult:
        """Stage 4: TOT* (:func:`compute_team`)."""
        return compute_team(self.mission, target, messages)

    def trajectory(self, uav_id: str, cands: MemberCandidates, team: TeamResult) -> Trajectory:
        """Stage 5: the member's trajectory from its planned start, timed to TOT*."""
        kept = self._builds.get((uav_id, cands.target))
        cache = kept[1] if kept is not None and kept[0] == cands.start else None
        return vehicle_trajectory(self.mission, uav_id, cands.start, cands.boundary, team, cache)

    def _build_cache(self, uav_id: str, start: VehicleStart, target: str) -> BuildCache:
        """A new cache for stage 3's builds of ``uav_id`` to ``target`` from ``start``, kept
        for stage 5 (the caches of the vehicle's other starts are dropped)."""
        for key in [k for k, (s, _) in self._builds.items() if k[0] == uav_id and s != start]:
            del self._builds[key]
        cache = BuildCache()
        self._builds[uav_id, target] = (start, cache)
        return cache

    def late_trajectory(
        self,
        uav_id: str,
        cands: MemberCandidates,
        team: TeamResult,
        start: VehicleStart,
        delay_s: float,
        threats: Threats,
    ) -> Trajectory | None:
        """Stage 5 for a plan agreed ``delay_s`` after its start: from ``start`` (where the
        reference is at the switch) to the same TOT*, or None (hold and plan again)."""
        if uav_id not in (team.tot.choices if team.tot is not None else {}):
            return None  # not a member of the team agreed (a late plan of another team)
        return late_trajectory(
            self.mission,
            uav_id,
            start,
            cands.boundary,
            team,
            delay_s,
            threats_m=threats.positions_m,
            lethal_radius_m=threats.lethal_radius_m,
        )


def _table(
    uav_id: str,
    targets: list[str],
    cands: dict[str, list[CandidatePath]],
    t_propose_s: float,
    visited: list[str],
    committed_to: str | None,
    why: dict[str, Unreachable] | None = None,
) -> CostTable:
    ml, mt = cost_row(cands, targets) if cands else (np.zeros(0), np.zeros(0))
    return CostTable(
        uav=uav_id,
        t_propose_s=t_propose_s,
        targets=list(targets) if cands else [],
        median_length_m=[float(x) for x in ml],
        median_threat=[float(x) for x in mt],
        visited=sorted(visited),
        committed_to=committed_to,
        unreachable=dict(why or {}) if cands else {},
    )


def plan_epoch(
    epoch: EpochInput, planner: EpochPlanner | None = None, *, radio: Radio | None = None
) -> MissionPlan:
    """Plan every vehicle at once: the five stages as each vehicle runs them for its part,
    with every table and message in hand (what ``companion plan`` reports).

    With ``radio`` (``companion.epoch.wire.RadioForms``), stages 2 and 4 compute on the
    tables and team messages as they come off the team's radio, as the vehicles do (so a
    team's negotiated plan equals this one exactly); without it, on the full-precision
    ones."""
    mission = epoch.mission
    planner = planner or EpochPlanner(mission)
    lethal = epoch.lethal_radius_m
    threats = Threats(
        np.asarray(epoch.threats_m, dtype=float).reshape(-1, 2),
        None if lethal is None else np.asarray(lethal, dtype=float),
        epoch.threat_ids,
    )
    timings: dict[str, float] = {}
    t = time.perf_counter()
    graph = planner.graph(threats)
    timings["graph_s"] = time.perf_counter() - t
    uav_ids = [u.id for u in mission.uavs if u.id in epoch.starts]
    targets = list(epoch.target_ids)

    t = time.perf_counter()
    found = {u: planner.candidates_why(u, epoch.starts[u], targets, threats) for u in uav_ids}
    candidates = {u: found[u][0] for u in uav_ids}
    tables = {
        u: _table(u, targets, candidates[u], epoch.t0_s, [], None, found[u][1]) for u in uav_ids
    }
    if radio is not None:
        tables = {u: radio.table(t) for u, t in tables.items()}
    timings["k_best_s"] = time.perf_counter() - t

    t = time.perf_counter()
    agreed = planner.assignment(tables)
    timings["assign_s"] = time.perf_counter() - t

    t = time.perf_counter()
    # Stage 3-4, and while a team fails, stage 2 again without its blocking members (what
    # each member does with the same tables and failures: EpochPlanner.reassignment).
    cache: dict[tuple[str, str], tuple[TeamMessage, MemberCandidates] | None] = {}
    failed: dict[str, TeamResult] = {}
    excluded: dict[str, tuple[str, ...]] = {}
    for _ in range(len(uav_ids) * max(len(targets), 1) + 1):
        teams, kept = _teams(planner, epoch, threats, uav_ids, targets, agreed, cache, radio)
        broken = {tid: team for tid, team in teams.items() if team.tot is None}
        if not broken:
            break
        more = exclusions(broken, excluded)
        if more == excluded:
            break
        failed.update(broken)
        agreed, excluded = compute_assignment(mission, tables, more), more
    timings["intercept_s"] = time.perf_counter() - t

    t = time.perf_counter()
    trajectories = {
        u: planner.trajectory(u, kept[u], team)
        for team in teams.values()
        if team.tot is not None
        for u in team.members
    }
    timings["trajectory_s"] = time.perf_counter() - t
    sat, result = _assignment_detail(mission, agreed, tables)
    assigned = {u: agreed.assigned.get(u) for u in uav_ids}
    boundary = {u: c.boundary for u, c in kept.items()}
    return MissionPlan(
        graph,
        candidates,
        sat,
        result,
        assigned,
        teams,
        trajectories,
        boundary,
        timings,
        unreachable=unreachable_targets(tables, mission),
        failed_teams=failed,
    )


def _teams(
    planner: EpochPlanner,
    epoch: EpochInput,
    threats: Threats,
    uav_ids: list[str],
    targets: list[str],
    agreed: Assignment,
    cache: dict[tuple[str, str], tuple[TeamMessage, MemberCandidates] | None],
    radio: Radio | None = None,
) -> tuple[dict[str, TeamResult], dict[str, MemberCandidates]]:
    """Stages 3 and 4 of every team of ``agreed`` (messages cached per vehicle and target)."""
    teams: dict[str, TeamResult] = {}
    kept: dict[str, MemberCandidates] = {}

    def send(u: str, tid: str, full: bool = False) -> None:
        """Member ``u``'s message to ``tid`` as its team hears it (cached; ``full``: again,
        with every candidate)."""
        if full or (u, tid) not in cache:
            out = planner.team_message(u, epoch.starts[u], tid, threats, full)
            if out is not None and radio is not None:
                out = (radio.message(out[0]), out[1])
            cache[u, tid] = out
        out = cache[u, tid]
        if out is not None:
            messages[u], kept[u] = out

    for tid in targets:
        members = [u for u in uav_ids if agreed.assigned.get(u) == tid]
        messages: dict[str, TeamMessage] = {}
        for u in members:
            send(u, tid)
        if not members:
            continue
        team = planner.team(tid, messages) if messages else _no_team(tid, members)
        if team.needs:  # what each member of the team does: every candidate of those named
            for u in team.needs:
                send(u, tid, full=True)
            team = planner.team(tid, messages)
        teams[tid] = team
    return teams, kept


def _no_team(target: str, members: list[str]) -> TeamResult:
    why = f"no candidate of {members} flies clear of every lethal radius"
    ids = tuple(sorted(members))
    return TeamResult(target, ids, None, 0, {}, why, ids)


def _assignment_detail(
    mission: Mission, agreed: Assignment, tables: dict[str, CostTable]
) -> tuple[Any, Any]:
    if agreed.satisficing is not None and agreed.result is not None:
        return agreed.satisficing, agreed.result
    # no bidder or no open target: the search on an empty problem gives the empty answer
    order = [u for u in tables]
    empty = np.zeros((len(order), 0))
    return assign_targets(mission, [], empty, empty)
