"""One planning epoch's glue between the paper's blocks (pure: no I/O).

:mod:`companion.epoch.pipeline` composes these into the epoch's stages. The same functions
serve ``companion plan`` (every vehicle at once, in one process) and the distributed agent
(each vehicle its own part, agreed over Zenoh), so both give bit-identical plans for
identical inputs:

1. :func:`vehicle_candidates` (path planner, Sec. III-A): k-best Voronoi paths from one vehicle
   to every open target, on a threat graph built once per threat set, clear of the threats'
   keep-outs up to the radar boundary (from inside a keep-out, after its
   :func:`escape_from` legs), and why a target has none (:class:`Unreachable`).
2. :func:`cost_row` (input of the target manager): median length and median threat of those
   paths (the table a vehicle publishes).
3. :func:`assign_targets` (target manager, Sec. III-B) from every vehicle's table.
4. :func:`boundary_candidates` and :func:`team_plan` (intercept manager, Sec. III-C): the
   candidates cut at the target's radar boundary, their coordination functions, TOT*;
   :func:`member_boundary` is what a member offers (the first 2k whose trajectories fly
   clear, :func:`flyable_candidates`, computed lazily).
5. :func:`vehicle_trajectory` (trajectory generator, Sec. III-D) at the agreed speed.

Times are durations in seconds from the epoch's start (``t0_s`` of :class:`EpochInput`); the
caller adds the epoch start to get mission time.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace

import msgspec
import numpy as np

from companion.assign import (
    AssignmentResult,
    Satisficing,
    median_costs,
    satisficing,
    solve_assignment,
)
from companion.geometry import (
    compass_deg_to_heading_rad,
    truncate_all_at_circle,
    truncate_all_at_circles,
)
from companion.intercept import CoordinationFunction, NoCommonTOT, TeamTOT, plan_team
from companion.mission import Mission, Target, Uav
from companion.planner import (
    CandidatePath,
    ThreatGraph,
    build_threat_graph,
    edge_threat_costs,
    k_best_paths,
    polyline_threat_cost,
    prepare_goals,
)
from companion.trajectory import (
    BuildCache,
    SpeedRamp,
    Trajectory,
    build_trajectories,
    build_trajectory,
)

__all__ = [
    "BoundaryCandidates",
    "EpochInput",
    "Escape",
    "MissionPlan",
    "TeamResult",
    "BLOCKED",
    "NO_PATH",
    "TOO_CLOSE",
    "UNREACHABLE_REASONS",
    "Unreachable",
    "egress_trajectory",
    "enters_target_early",
    "escape_from",
    "flies_clear",
    "start_clearance_m",
    "too_close",
    "late_trajectory",
    "member_boundary",
    "member_limits",
    "VehicleStart",
    "tg_accel_mps2",
    "tg_orbit_time_s",
    "tg_turn_radius_m",
    "assign_targets",
    "boundary_candidates",
    "flyable_candidates",
    "flyable_count",
    "cost_row",
    "initial_starts",
    "team_plan",
    "threat_graph",
    "vehicle_candidates",
    "vehicle_trajectory",
]


@dataclass(frozen=True)
class VehicleStart:
    """Where a vehicle plans from: ENU position (m), ENU heading (rad) and, when known, the
    speed it flies there (m/s; its trajectory then starts at that speed and ramps to the
    agreed one at the acceleration of :func:`tg_accel_mps2`), and the speed (m/s) kept in
    reserve at each end of its range for the wind it measured (:func:`wind_reserve_mps`),
    with its true over held airspeed ``tas_per_eas`` (the range is one of held airspeeds; in
    a wind the planned ground speeds are kept within the true airspeeds it gives) and the
    wind itself (ENU m/s: which end of the range a leg towards a target needs)."""

    position_m: tuple[float, float]
    heading_rad: float
    speed_mps: float | None = None
    wind_reserve_mps: float = 0.0
    tas_per_eas: float = 1.0
    wind_en: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class EpochInput:
    """Everything one epoch's plan depends on (identical on every vehicle)."""

    mission: Mission
    threats_m: np.ndarray
    starts: Mapping[str, VehicleStart]
    target_ids: tuple[str, ...]
    lethal_radius_m: np.ndarray | None = None  # one per threat: hard keep-out of the paths
    t0_s: float = 0.0
    threat_ids: tuple[str, ...] | None = None  # one per threat: how reasons name them


@dataclass(frozen=True)
class BoundaryCandidates:
    """A vehicle's candidates to its target, cut at the target's radar boundary.

    ``lengths_m`` and ``threat_costs`` are those of the cut paths (what TOT is measured on);
    ``waypoints`` keeps each cut polyline, best (lowest full-path cost) first.
    """

    waypoints: tuple[np.ndarray, ...]
    lengths_m: np.ndarray
    threat_costs: np.ndarray


@dataclass(frozen=True)
class TeamResult:
    target_id: str
    members: tuple[str, ...]
    tot: TeamTOT | None
    k_used: int
    functions: Mapping[str, CoordinationFunction]
    failure: str | None = None
    #: with a failure, the members to leave out of the team for it to have a common TOT
    #: (those whose feasible sets miss the most others'; see ``pipeline.compute_assignment``)
    blocking: tuple[str, ...] = ()
    #: no result yet: the members that sent their first ``planner.k`` candidates only
    #: (``TeamMessage.more``), when the adaptive k needs more of one of them; with their whole
    #: candidates the team's answer is the one it would have had with every candidate at once
    needs: tuple[str, ...] = ()


@dataclass
class MissionPlan:
    graph: ThreatGraph
    candidates: dict[str, dict[str, list[CandidatePath]]]
    satisficing: Satisficing
    assignment: AssignmentResult
    assigned: dict[str, str | None]
    teams: dict[str, TeamResult]
    trajectories: dict[str, Trajectory]
    boundary: dict[str, BoundaryCandidates]
    timings_s: dict[str, float] = field(default_factory=dict)
    #: targets no vehicle reaches: {target: [{"uav", "reason", "threat"}, ...]}
    unreachable: dict[str, list[dict[str, str | None]]] = field(default_factory=dict)
    #: teams that found no common TOT (or had no flyable candidate) and were re-assigned
    #: without their blocking members, by target
    failed_teams: dict[str, TeamResult] = field(default_factory=dict)


def initial_starts(mission: Mission) -> dict[str, VehicleStart]:
    """Each vehicle's start from the mission file."""
    return {
        u.id: VehicleStart(
            (float(u.start_m[0]), float(u.start_m[1])), compass_deg_to_heading_rad(u.heading_deg)
        )
        for u in mission.uavs
    }


def threat_graph(mission: Mission, threats_m: np.ndarray) -> ThreatGraph:
    """The Voronoi threat graph of the mission region (built once per threat set)."""
    return build_threat_graph(
        np.asarray(threats_m, dtype=float).reshape(-1, 2),
        mission.mission.region_m.as_tuple(),
        alpha=mission.planner.alpha,
        kappa=mission.planner.kappa,
    )


def _target(mission: Mission, target_id: str) -> Target:
    for t in mission.targets:
        if t.id == target_id:
            return t
    raise KeyError(target_id)


#: The sentences an :class:`Unreachable` gives (``str.format`` fields; numbers as the
#: producer wrote them). ``companion.epoch.wire`` sends only the fields of a sentence made
#: from one of these.
UNREACHABLE_REASONS = (
    "starts {gap_m} m from {target}, within its radar radius ({radius_m} m) plus two turn "
    "diameters ({clearance_m} m)",
    "every path searched ({paths}) crosses the keep-out of threat {threat} (lethal radius "
    "{lethal_m} m + margin {margin_m} m) before {target}'s radar boundary",
    "no path to {target} in the threat graph",
)
#: :attr:`Unreachable.code` of each sentence of :data:`UNREACHABLE_REASONS`
TOO_CLOSE, BLOCKED, NO_PATH = range(len(UNREACHABLE_REASONS))


class Unreachable(msgspec.Struct, frozen=True, kw_only=True):
    """Why a vehicle has no candidate to a target this epoch (plain data: it travels in the
    vehicle's table).

    Attributes
    ----------
    reason : str
        A sentence for operators and reports.
    threat_index : int or None
        Index (into the graph's threats) of the threat whose keep-out blocks the most paths,
        when a keep-out is the reason.
    threat : str or None
        That threat's id, where the caller knows the ids (``EpochPlanner`` fills it in).
    code : int or None
        Which sentence of :data:`UNREACHABLE_REASONS` ``reason`` is (``TOO_CLOSE``,
        ``BLOCKED``, ``NO_PATH``); None for a sentence of its own. Programs test this, never
        the sentence (the radio sends the sentence as this code and its fields).
    """

    reason: str
    threat_index: int | None = None
    threat: str | None = None
    code: int | None = None


@dataclass(frozen=True)
class Escape:
    """The way out of the keep-outs a start lies in (Sec. III-A plans from outside them).

    ``waypoints_m`` ``(e + 1, 2)`` runs from the start through ``e`` radial exits; leg ``i``
    starts inside the circles ``circles[i]`` (indices into the threats) and is exempt from
    their keep-out only (a straight leg leaves a circle it starts in once and for good).
    """

    waypoints_m: np.ndarray
    circles: tuple[tuple[int, ...], ...]
    length_m: float
    threat_cost: float


def escape_from(
    mission: Mission,
    start: VehicleStart,
    threats_m: np.ndarray,
    lethal_radius_m: np.ndarray | None,
    clear_m: float,
) -> Escape | None:
    """Radial exits from every keep-out (lethal radius + margin) the start lies in, each
    ending ``clear_m`` beyond its circle; None when the start is outside every keep-out.

    The exit from a point inside several circles is radial from the one with the shortest
    exit (lowest index on ties); a start exactly on a threat leaves along its heading. An
    exit that lands inside another circle goes on from there (at most 8 legs).
    """
    threats = np.asarray(threats_m, dtype=float).reshape(-1, 2)
    keep_out = _keep_out_of(mission, threats, lethal_radius_m)
    if keep_out is None:
        return None
    p = np.asarray(start.position_m, dtype=float)
    points, circles = [p], []
    for _ in range(8):
        dist = np.hypot(*(threats - p).T)
        inside = np.flatnonzero(dist <= keep_out)
        if not inside.size:
            break
        j = int(inside[np.argmin(keep_out[inside] - dist[inside])])
        away = p - threats[j]
        norm = float(np.hypot(*away))
        unit = (
            away / norm
            if norm > 0.0
            else np.array([math.cos(start.heading_rad), math.sin(start.heading_rad)])
        )
        p = threats[j] + unit * (keep_out[j] + clear_m)
        points.append(p)
        circles.append(tuple(int(i) for i in inside))
    if not circles:
        return None
    w = np.array(points)
    w.setflags(write=False)
    return Escape(
        w,
        tuple(circles),
        float(np.hypot(*np.diff(w, axis=0).T).sum()),
        polyline_threat_cost(w, threats, mission.planner.alpha),
    )


def start_clearance_m(mission: Mission, uav_id: str, start: VehicleStart) -> float:
    """How far outside a target's radar circle a start must lie to be planned from: two of
    the vehicle's turn diameters (its initial turn must not cut into the circle)."""
    return 4.0 * tg_turn_radius_m(mission, mission.uav(uav_id), start)


def _within_clearance(target: Target, start_m: np.ndarray, clearance_m: float) -> float | None:
    """The start's distance to ``target`` when it lies within the target's radar radius
    plus ``clearance_m`` (no plan for it from there), else None."""
    gap = float(np.hypot(*(np.asarray(target.position_m, dtype=float) - start_m)))
    return gap if gap <= target.radar_radius_m + clearance_m else None


def too_close(why: Unreachable) -> bool:
    """The target is unreachable only because the start is too close to its circle (this
    epoch: a start further out can plan for it)."""
    return why.code == TOO_CLOSE


#: Angles (degrees) off the line directly away from the target that an egress tries, in
#: turn: where a leg would cross a keep-out, the next one.
_EGRESS_ANGLES_DEG = (0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0)


def egress_trajectory(
    mission: Mission,
    uav_id: str,
    start: VehicleStart,
    target_ids: Sequence[str],
    threats_m: np.ndarray,
    lethal_radius_m: np.ndarray | None,
) -> tuple[str, Trajectory] | None:
    """A straight leg out of the targets the start is too close to plan for, as flown.

    A vehicle that has just struck a target can be within :func:`start_clearance_m` of the
    radar circle of another, open one (two targets 820 m apart, random 20 x 30, seed 2000:
    the whole team struck the first and none could plan for the second, and the mission
    ended with it open). The leg runs from the start directly away from the nearest such
    target (or turned by up to 90 degrees either way, where that leg would cross a threat's
    keep-out) to a turn diameter beyond the clearance of every open target it was too close
    to, flown at the top speed from the start's heading (the TG's initial turn first).
    Returns (the nearest such target, the trajectory), or None when the start is not too
    close to any of ``target_ids`` (or no leg is clear).
    """
    s = np.asarray(start.position_m, dtype=float)
    need = start_clearance_m(mission, uav_id, start)
    close = []
    for tid in target_ids:
        t = _target(mission, tid)
        gap = _within_clearance(t, s, need)
        if gap is not None:
            c = np.asarray(t.position_m, dtype=float)
            close.append((gap, tid, c, t.radar_radius_m + need * 1.5))
    if not close:
        return None
    close.sort(key=lambda x: (x[0], x[1]))
    _, nearest, centre, _ = close[0]
    away = s - centre
    base = math.atan2(away[1], away[0]) if np.hypot(*away) > 0.0 else start.heading_rad
    keep_out = _keep_out_of(mission, np.asarray(threats_m, dtype=float).reshape(-1, 2),
                            lethal_radius_m)
    for deg in _EGRESS_ANGLES_DEG:
        a = base + math.radians(deg)
        u = np.array([math.cos(a), math.sin(a)])
        length = 0.0
        for _, _, c, radius in close:  # |s + L u - c| = radius, the far root
            d = s - c
            du = float(d @ u)
            length = max(length, -du + math.sqrt(max(du * du - float(d @ d) + radius**2, 0.0)))
        leg = np.vstack([s, s + length * u])
        if keep_out is None or bool(np.all(_leg_clearance(leg, threats_m)[0] > keep_out)):
            uav = mission.uav(uav_id)
            return nearest, build_trajectory(
                leg,
                speed_mps=uav.speed_max_mps,
                turn_rate_rad_s=_tg_turn_rate_rad_s(mission, uav),
                initial_heading_rad=start.heading_rad,
                turn_radius_m=tg_turn_radius_m(mission, uav, start),
                initial_speed_mps=start.speed_mps,
                accel_mps2=tg_accel_mps2(mission, uav) if start.speed_mps is not None else None,
            )
    return None


def vehicle_candidates(
    graph: ThreatGraph,
    mission: Mission,
    start: VehicleStart,
    target_ids: Sequence[str],
    k: int | None = None,
    *,
    uav_id: str | None = None,
    lethal_radius_m: np.ndarray | None = None,
    reasons: dict[str, Unreachable] | None = None,
) -> dict[str, list[CandidatePath]]:
    """k-best paths from one vehicle to every listed target, best first.

    With ``uav_id``, a target whose radar circle comes closer to the start than two of the
    vehicle's turn diameters gets no candidates (it is unreachable this epoch): the initial
    turn of a trajectory from there would cut into the radar circle long before TOT (and from
    inside the circle there is no boundary left to arrive on).

    With ``lethal_radius_m`` (one per threat of the graph), paths that come closer to a threat
    than its lethal radius plus ``planner.lethal_margin_m`` before they enter the target's
    radar circle (what is flown: the vehicles stop on its boundary) are dropped (the threat
    cost of eq. (1) only discourages them); the search goes on to the next paths, up to ``k``
    kept. A start inside keep-outs plans from outside them: every path begins with the
    :func:`escape_from` legs (its length and threat cost include them), exempt from the
    keep-out of the circles they start in only.

    With ``reasons``, each target left without a candidate gets its :class:`Unreachable`
    there (the dict is filled in place, like numpy's ``out``).
    """
    k = mission.planner.k if k is None else k
    start_m = np.asarray(start.position_m, dtype=float)
    clearance = 0.0 if uav_id is None else start_clearance_m(mission, uav_id, start)
    keep_out = _keep_out_m(mission, lethal_radius_m)
    esc = None
    if keep_out is not None and uav_id is not None:
        radius = tg_turn_radius_m(mission, mission.uav(uav_id), start)
        esc = escape_from(mission, start, graph.threats_m, lethal_radius_m, radius)
    out: dict[str, list[CandidatePath]] = {}
    why: dict[str, Unreachable] = {} if reasons is None else reasons
    targets = [_target(mission, tid) for tid in target_ids]
    near = [_within_clearance(t, start_m, clearance) for t in targets]  # None: far enough
    far = {t.id: t for t, gap in zip(targets, near, strict=True) if gap is None}
    prepare_goals(graph, [t.position_m for t in far.values()])  # their trees in one call
    cleared = {} if keep_out is None else _clear_paths(
        graph, mission, start_m, far, k, keep_out, esc
    )
    for tid, t, gap in zip(target_ids, targets, near, strict=True):
        goal = np.asarray(t.position_m, dtype=float)
        if gap is not None:
            out[tid] = []
            why[tid] = Unreachable(
                reason=UNREACHABLE_REASONS[TOO_CLOSE].format(
                    gap_m=f"{gap:.0f}", target=tid, radius_m=f"{t.radar_radius_m:.0f}",
                    clearance_m=f"{clearance:.0f}",
                ),
                code=TOO_CLOSE,
            )  # fmt: skip
            continue
        if keep_out is None:
            out[tid] = k_best_paths(graph, start_m, goal, k)
        else:
            out[tid], blocked = cleared[tid]
            if not out[tid] and blocked is not None:
                (j, n), margin = blocked, mission.planner.lethal_margin_m
                why[tid] = Unreachable(
                    reason=UNREACHABLE_REASONS[BLOCKED].format(
                        paths=n, threat=j, lethal_m=f"{keep_out[j] - margin:.0f}",
                        margin_m=f"{margin:.0f}", target=tid,
                    ),
                    threat_index=j,
                    code=BLOCKED,
                )  # fmt: skip
        if not out[tid] and tid not in why:
            why[tid] = Unreachable(reason=UNREACHABLE_REASONS[NO_PATH].format(target=tid),
                                   code=NO_PATH)
    return out


def _clear_paths(
    graph: ThreatGraph,
    mission: Mission,
    start_m: np.ndarray,
    targets: Mapping[str, Target],
    k: int,
    keep_out: np.ndarray,
    esc: Escape | None,
) -> dict[str, tuple[list[CandidatePath], tuple[int, int] | None]]:
    """Per target, up to ``k`` of the ``k + max(5, k // 2)`` best paths clear of the
    keep-outs up to the radar boundary, and, when there are none, (the threat whose keep-out
    the most paths cross, the number of paths searched).

    The ``k + 1`` best are searched first: when the ``k`` cheapest of them are clear and
    cost less than the last by more than rounding (:func:`_decided`), they are the answer
    (every target of the 20 x 30 random missions); the other targets are searched again in
    full. The legs of every target's cut paths are checked at once (:func:`_clear_of`)."""
    n = k + max(5, k // 2)
    origin = start_m if esc is None else esc.waypoints_m[-1]
    few = {t: k_best_paths(graph, origin, _xy(x), min(n, k + 1)) for t, x in targets.items()}
    out = _clear_of(graph, targets, few, k, keep_out, esc)
    again = {t: x for t, x in targets.items() if not _decided(few[t], out[t][2], k)}
    if again:
        full = {t: k_best_paths(graph, origin, _xy(x), n) for t, x in again.items()}
        out.update(_clear_of(graph, again, full, k, keep_out, esc))
    return {t: out[t][:2] for t in targets}


def _decided(paths: list[CandidatePath], clear: list[int], k: int) -> bool:
    """Whether ``k + 1`` best paths give the same clear paths as more would: all the graph
    has, or their ``k`` cheapest are clear (``clear``: the indices kept) and the last costs
    more by over ``2e-9`` (the paths come in the order of the search's keys, re-sorted on
    their re-summed costs; each is within rounding of its key and later keys are no lower,
    so no later path costs less than the last one here, less rounding)."""
    if len(paths) <= k:
        return True
    return (
        k >= 1
        and clear == list(range(k))
        and paths[k].cost - paths[k - 1].cost > 2e-9 * abs(paths[k].cost)
    )


def _clear_of(
    graph: ThreatGraph,
    targets: Mapping[str, Target],
    found: Mapping[str, list[CandidatePath]],
    k: int,
    keep_out: np.ndarray,
    esc: Escape | None,
) -> dict[str, tuple[list[CandidatePath], tuple[int, int] | None, list[int]]]:
    """:func:`_clear_paths` of the paths ``found`` per target (from the escape's end), and the
    indices of those kept; every target's cut paths checked in one ``(legs, threats)``
    array."""
    escaped = {
        t: [_after_escape(esc, p, graph.kappa) for p in ps] if esc is not None else ps
        for t, ps in found.items()
    }
    circle = [x for t, x in targets.items() for _ in escaped[t]]  # each path's target
    cuts = truncate_all_at_circles(
        [p.waypoints_m for t in targets for p in escaped[t]],
        np.array([x.position_m for x in circle], dtype=float).reshape(-1, 2),
        np.array([x.radar_radius_m for x in circle], dtype=float),
    )
    if not cuts:
        return {t: ([], None, []) for t in targets}
    exempt = 0 if esc is None else len(esc.circles)
    # every cut path's legs at once: (legs of all paths, threats)
    a = np.vstack([w[:-1] if len(w) > 1 else w for w in cuts])
    b = np.vstack([w[1:] if len(w) > 1 else w for w in cuts])
    first = np.cumsum([0] + [max(len(w) - 1, 1) for w in cuts])
    bad = _segment_clearance(a, b, graph.threats_m) <= keep_out[None, :]
    for i in range(exempt):  # escape legs: exempt from the circles they start in
        assert esc is not None
        rows = first[:-1] + i
        rows = rows[rows < first[1:]]
        bad[np.ix_(rows, np.array(esc.circles[i], dtype=int))] = False
    per_path = np.logical_or.reduceat(bad, first[:-1], axis=0)  # (paths, threats)
    out: dict[str, tuple[list[CandidatePath], tuple[int, int] | None, list[int]]] = {}
    lo = 0
    for t in targets:
        paths = escaped[t]
        if not paths:
            out[t] = ([], None, [])
            continue
        mine = per_path[lo : lo + len(paths)]
        lo += len(paths)
        kept = np.flatnonzero(~mine.any(axis=1))[:k].tolist()
        safe = [paths[i] for i in kept]
        blocked = None if safe else (int(np.argmax(mine.sum(axis=0))), len(paths))
        out[t] = (safe, blocked, kept)
    return out


def _xy(target: Target) -> np.ndarray:
    return np.asarray(target.position_m, dtype=float)


def _segment_clearance(a: np.ndarray, b: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``P`` points to each segment ``a[i] b[i]``: ``(S, P)``.

    East and north are kept apart (two ``(S, P)`` arrays, no ``(S, P, 2)`` einsum): the same
    products and sums in the same order, a third of the time on a table's 3000 legs."""
    q = np.asarray(points_m, dtype=float).reshape(-1, 2)
    de, dn = (b[:, 0] - a[:, 0])[:, None], (b[:, 1] - a[:, 1])[:, None]
    dd = de * de + dn * dn
    re = q[None, :, 0] - a[:, 0, None]  # (S, P)
    rn = q[None, :, 1] - a[:, 1, None]
    s = np.clip((re * de + rn * dn) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    re -= s * de
    rn -= s * dn
    return np.sqrt(re * re + rn * rn)


def _leg_clearance(waypoints_m: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``P`` points to each leg of a polyline: ``(legs, P)``."""
    pts = np.asarray(waypoints_m, dtype=float).reshape(-1, 2)
    if len(pts) == 1:
        return _segment_clearance(pts, pts, points_m)
    return _segment_clearance(pts[:-1], pts[1:], points_m)


def _after_escape(esc: Escape, path: CandidatePath, kappa: float) -> CandidatePath:
    """``path`` (from the escape's last exit) with the escape legs in front."""
    w = np.vstack([esc.waypoints_m[:-1], path.waypoints_m])
    w.setflags(write=False)
    length = esc.length_m + path.length_m
    threat = esc.threat_cost + path.threat_cost
    return CandidatePath(w, length, threat, kappa * length + (1.0 - kappa) * threat)


def cost_row(
    candidates: Mapping[str, Sequence[CandidatePath]], target_ids: Sequence[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Median length (m) and median threat cost per target; ``inf`` where no path exists."""
    lengths = [[np.array([p.length_m for p in candidates[t]]) for t in target_ids]]
    threats = [[np.array([p.threat_cost for p in candidates[t]]) for t in target_ids]]
    ml, mt = median_costs(lengths, threats)
    return ml[0], mt[0]


def assign_targets(
    mission: Mission,
    target_ids: Sequence[str],
    median_length_m: np.ndarray,
    median_threat: np.ndarray,
) -> tuple[Satisficing, AssignmentResult]:
    """The target manager on the team's tables (rows in the order of the vehicles given)."""
    priority = np.array([_target(mission, t).priority for t in target_ids], dtype=float)
    sat = satisficing(
        np.asarray(median_length_m, dtype=float),
        np.asarray(median_threat, dtype=float),
        selectivity=mission.assignment.selectivity,
    )
    return sat, solve_assignment(sat, priority=priority, epsilon=mission.assignment.epsilon)


def boundary_candidates(
    mission: Mission, target_id: str, paths: Sequence[CandidatePath], threats_m: np.ndarray
) -> BoundaryCandidates:
    """Cut each path where it enters the target's radar circle and re-cost the cut path.

    Paths that enter at a grazing angle (under 20 degrees to the circle) are dropped while a
    steeper one remains."""
    target = _target(mission, target_id)
    centre = np.asarray(target.position_m, dtype=float)
    cut = tuple(
        truncate_all_at_circle([p.waypoints_m for p in paths], centre, target.radar_radius_m)
    )
    steep = [_entry_incidence(w, centre) >= _MIN_ENTRY_SIN for w in cut]
    if any(steep):  # a grazing entry leaves no margin for tracking: the vehicle may miss it
        cut = tuple(w for w, ok in zip(cut, steep, strict=True) if ok)
    lengths = np.array([float(np.hypot(*np.diff(w, axis=0).T).sum()) for w in cut])
    threat = _polyline_threat_costs(cut, threats_m, mission.planner.alpha)
    return BoundaryCandidates(cut, lengths.reshape(-1), threat.reshape(-1))


def _polyline_threat_costs(
    polylines: Sequence[np.ndarray], threats_m: np.ndarray, alpha: float
) -> np.ndarray:
    """:func:`~companion.planner.polyline_threat_cost` of each polyline, bit for bit: eq. (1)
    of all their legs in one call (a leg's cost does not depend on the others), then each
    polyline's legs summed as that function sums them."""
    legs = [len(w) - 1 if len(w) > 1 else 0 for w in polylines]
    if not sum(legs):
        return np.zeros(len(polylines))
    a = np.vstack([w[:-1] for w, n in zip(polylines, legs, strict=True) if n])
    b = np.vstack([w[1:] for w, n in zip(polylines, legs, strict=True) if n])
    cost = edge_threat_costs(a, b, threats_m, alpha)
    ends = np.cumsum([0, *legs]).tolist()
    return np.array([float(cost[lo:hi].sum()) if hi > lo else 0.0
                     for lo, hi in itertools.pairwise(ends)])


#: Boundary candidates must enter the radar circle at least this steeply (sine of the angle
#: between the last leg and the circle's tangent, 20 degrees): at a grazing entry the reference
#: dips a few metres into the circle and a vehicle a few metres off it never crosses.
_MIN_ENTRY_SIN = math.sin(math.radians(20.0))


def _entry_incidence(cut_m: np.ndarray, centre_m: np.ndarray) -> float:
    """Sine of the angle at which a cut path's last leg enters its circle (1: head on)."""
    if len(cut_m) < 2:
        return 1.0
    leg = cut_m[-1] - cut_m[-2]
    inward = centre_m - cut_m[-1]
    norm = float(np.hypot(*leg) * np.hypot(*inward))
    return float(np.dot(leg, inward) / norm) if norm > 0.0 else 1.0


def flyable_candidates(
    mission: Mission,
    uav_id: str,
    start: VehicleStart,
    bc: BoundaryCandidates,
    n: int,
    *,
    threats_m: np.ndarray | None = None,
    lethal_radius_m: np.ndarray | None = None,
    cache: BuildCache | None = None,
    target_id: str | None = None,
) -> BoundaryCandidates:
    """The first ``n`` flyable candidates, their lengths replaced by their TG trajectories'.

    The TG keeps a path's length wherever geometry allows (Anderson & Beard's length-matched
    corners), but not always: an initial turn from the vehicle's heading onto the first leg
    (a replan can start with a U-turn) or legs too short for their corners leave an excess.
    Planning TOT on the flyable length keeps arrival simultaneous there too. The trajectories
    are built with the turn radius :func:`tg_turn_radius_m`, the one
    :func:`vehicle_trajectory` flies at every agreed speed, so the length planned on is the
    length flown (with ``R = V / c`` it is not: what the TG can compensate changes with R,
    and a slower speed may need a longer trajectory). Without threats, candidates beyond the
    first ``n`` keep their path lengths (the speed reserve of ``member_limits`` absorbs small
    differences).

    With ``threats_m`` and ``lethal_radius_m``, a candidate whose trajectory (not just its
    waypoint path: corners and turns deviate from it) comes closer to a threat than its lethal
    radius plus ``planner.lethal_margin_m`` (the paths' keep-out, which also leaves room for
    tracking errors) is dropped, and the next one is built in its place; candidates beyond the
    ``n`` kept are dropped too, so every candidate offered (to the coordination functions and
    to the adaptive k of :func:`team_plan`) was checked as flown and is planned on its flown
    length. (An unchecked one, planned on its path length, was once chosen whose initial
    U-turn made it 1.9 km longer: 8.5 s late.) With ``target_id`` too, a candidate whose
    trajectory enters the target's radar circle before its end is dropped as well
    (:func:`enters_target_early`).
    """
    u = mission.uav(uav_id)
    threats = np.zeros((0, 2)) if threats_m is None else np.asarray(threats_m, dtype=float)
    keep_out = _keep_out_of(mission, threats, lethal_radius_m)
    if keep_out is None:  # nothing to check: the first n built, the rest on path lengths
        lengths = bc.lengths_m.copy()
        for j, traj in enumerate(_flyable_builds(mission, u, start, bc.waypoints[:n], cache)):
            lengths[j] = traj.length_m
        return BoundaryCandidates(bc.waypoints, lengths, bc.threat_costs)
    exempt = _escape_circles(mission, start, threats, lethal_radius_m, uav_id)
    keep: list[int] = []
    lengths_kept: list[float] = []
    for j, traj in enumerate(_flyable_builds(mission, u, start, bc.waypoints, cache)):
        if len(keep) == n:
            break
        if _offerable(traj, mission, target_id, threats, keep_out, u.speed_max_mps, exempt):
            keep.append(j)
            lengths_kept.append(traj.length_m)
    return BoundaryCandidates(
        tuple(bc.waypoints[j] for j in keep),
        np.array(lengths_kept, dtype=float),
        bc.threat_costs[keep],
    )


def member_boundary(
    graph: ThreatGraph,
    mission: Mission,
    uav_id: str,
    start: VehicleStart,
    target_id: str,
    *,
    lethal_radius_m: np.ndarray | None = None,
    cache: BuildCache | None = None,
    first: int | None = None,
) -> tuple[list[CandidatePath], BoundaryCandidates]:
    """A team member's paths to its target and their flyable boundary cuts, lazily.

    The same result as :func:`vehicle_candidates` with ``k = intercept.k_max``, then
    :func:`boundary_candidates`, then :func:`flyable_candidates` of :func:`flyable_count`
    (the reference, tested equal), at a fraction of the cost: k-best paths are asked for a
    few at a time (their best-first order makes every smaller set a prefix of a larger one)
    and trajectories built only until enough fly clear. The paths returned are the prefix
    fetched (at least ``planner.k`` when there are that many), not all ``k_max``.

    ``cache`` (a :class:`~companion.trajectory.BuildCache`, filled in place) keeps the builds'
    plans: give it to :func:`vehicle_trajectory` of the chosen candidate to reuse them.

    With ``first``, only the first ``first`` of those candidates (the same ones: a prefix of
    the whole answer), found with fewer paths fetched and fewer trajectories built.
    """
    m = mission
    cache = BuildCache() if cache is None else cache
    k_max = max(m.planner.k, m.intercept.k_max)
    n = flyable_count(m) if first is None else min(first, flyable_count(m))
    threats = graph.threats_m
    keep_out = _keep_out_of(m, threats, lethal_radius_m)
    if keep_out is None:  # every candidate is offered: nothing to be lazy about
        wide = vehicle_candidates(
            graph, m, start, [target_id], k=k_max, uav_id=uav_id, lethal_radius_m=lethal_radius_m
        )[target_id]
        bc = boundary_candidates(m, target_id, wide, threats)
        bc = flyable_candidates(
            m, uav_id, start, bc, flyable_count(m), threats_m=threats,
            lethal_radius_m=lethal_radius_m, cache=cache, target_id=target_id,
        )  # fmt: skip
        if first is None:
            return wide, bc
        return wide, BoundaryCandidates(bc.waypoints[:first], bc.lengths_m[:first],
                                        bc.threat_costs[:first])  # fmt: skip
    u = m.uav(uav_id)
    exempt = _escape_circles(m, start, threats, lethal_radius_m, uav_id)
    builds: dict[int, Trajectory] = {}
    clear: dict[int, bool] = {}
    fetch = min(k_max, 2 * n)  # grazing entries and trajectories that fail drop some
    while True:
        wide = vehicle_candidates(
            graph, m, start, [target_id], k=fetch, uav_id=uav_id, lethal_radius_m=lethal_radius_m
        )[target_id]
        complete = fetch >= k_max  # then all the reference sees
        bc = boundary_candidates(m, target_id, wide, threats)
        if not complete and not _any_steep(m, target_id, bc):
            fetch = k_max  # all grazing so far: the steep rule needs every path
            continue
        keep: list[int] = []
        todo = (j for j in range(len(bc.waypoints)) if j not in builds)
        fresh = _flyable_builds(m, u, start, [bc.waypoints[j] for j in todo], cache)
        for j in range(len(bc.waypoints)):
            if len(keep) == n:
                break
            if j not in builds:
                builds[j] = next(fresh)
                clear[j] = _offerable(
                    builds[j], m, target_id, threats, keep_out, u.speed_max_mps, exempt
                )
            if clear[j]:
                keep.append(j)
        if len(keep) == n or complete:
            break
        fetch = min(k_max, 2 * fetch)
    return wide, BoundaryCandidates(
        tuple(bc.waypoints[j] for j in keep),
        np.array([builds[j].length_m for j in keep], dtype=float),
        bc.threat_costs[keep],
    )


def _any_steep(mission: Mission, target_id: str, bc: BoundaryCandidates) -> bool:
    centre = np.asarray(_target(mission, target_id).position_m, dtype=float)
    return any(_entry_incidence(w, centre) >= _MIN_ENTRY_SIN for w in bc.waypoints)


def _flyable_builds(
    mission: Mission,
    uav: Uav,
    start: VehicleStart,
    waypoints: Sequence[np.ndarray],
    cache: BuildCache | None = None,
) -> Iterator[Trajectory]:
    """The candidates' trajectories at the top speed on the TG's radius, lazily."""
    return build_trajectories(
        waypoints,
        speed_mps=uav.speed_max_mps,
        turn_rate_rad_s=_tg_turn_rate_rad_s(mission, uav),
        initial_heading_rad=start.heading_rad,
        turn_radius_m=tg_turn_radius_m(mission, uav, start),
        measure=False,
        cache=cache,
    )


def _escape_circles(
    mission: Mission,
    start: VehicleStart,
    threats_m: np.ndarray,
    lethal_radius_m: np.ndarray | None,
    uav_id: str,
) -> tuple[int, ...]:
    """The keep-outs the start lies in (its trajectory is exempt from them until it is out)."""
    esc = escape_from(
        mission, start, threats_m, lethal_radius_m,
        tg_turn_radius_m(mission, mission.uav(uav_id), start),
    )
    return () if esc is None else esc.circles[0]


def _offerable(
    traj: Trajectory,
    mission: Mission,
    target_id: str | None,
    threats_m: np.ndarray,
    keep_out_m: np.ndarray,
    speed_max_mps: float,
    exempt: Sequence[int],
) -> bool:
    """A candidate's trajectory may be offered to its team: it flies clear of every keep-out
    (:func:`flies_clear`) and, given its target, does not enter that target's radar circle
    before its end (:func:`enters_target_early`). The one rule of :func:`flyable_candidates`
    and :func:`member_boundary`."""
    return flies_clear(traj, threats_m, keep_out_m, speed_max_mps, exempt=exempt) and not (
        target_id is not None and enters_target_early(traj, mission, target_id)
    )


def enters_target_early(traj: Trajectory, mission: Mission, target_id: str) -> bool:
    """The trajectory, cut at its target's radar boundary, enters that circle before its end.

    A candidate path ends where it first enters the circle, but the turn-rate-limited arc of
    a corner next to the circle can cut into it: the vehicle would then cross the boundary,
    which is the team's arrival, early. (Random 20 x 30, seed 2003: three members that a
    later TOT* sent round a 24.4 km path crossed T11's boundary 41 s into it, 125 s before
    their TOT*; the arc came within 1687 m of the centre of a 2000 m circle.) Exact distance
    of the track (:meth:`Trajectory.clearance_m`), 1 m of tolerance for the end on the circle.
    """
    target = _target(mission, target_id)
    centre = np.asarray(target.position_m, dtype=float).reshape(1, 2)
    return bool(traj.clearance_m(centre)[0] < target.radar_radius_m - 1.0)


def flies_clear(
    traj: Trajectory,
    threats_m: np.ndarray,
    keep_out_m: np.ndarray | None,
    speed_max_mps: float,
    *,
    exempt: Sequence[int] = (),
) -> bool:
    """The trajectory as flown (a sample every 25 m or less: ``speed_max_mps`` bounds its
    speed) stays outside every threat's keep-out.

    Decided on the exact distance of the track (:meth:`Trajectory.clearance_m`) wherever it
    is further from a keep-out's edge than the sampling can err (a chord of ``l`` metres on
    curvature ``k`` is within ``k l^2 / 8`` of the arc), so the answer is the sampled
    check's; only inside that band are the samples taken.

    ``exempt`` names threats whose keep-out the start lies in (:func:`escape_from`): their
    check begins where the track first leaves their circle. Each threat is decided on its own
    (the samples' answer is the "or" of the threats'), so only the exempt threats and those
    inside the band are sampled, and only against those.
    """
    if keep_out_m is None or not len(keep_out_m):
        return True
    threats = np.asarray(threats_m, dtype=float).reshape(-1, 2)
    keep = np.asarray(keep_out_m, dtype=float)
    v_fast = max(traj.speed_mps, traj.ramp.v0_mps if traj.ramp is not None else 0.0)
    step_m = 25.0 * v_fast / speed_max_mps
    band = traj.max_curvature_1pm * step_m * step_m / 8.0 + 1e-6
    lo, hi = traj.track_box_m  # threats further from it than their keep-out are clear
    outside = np.hypot(*np.maximum(np.maximum(lo - threats, threats - hi), 0.0).T)
    sampled = np.zeros(len(threats), dtype=bool)
    sampled[list(exempt)] = True  # a track that starts inside a circle is sampled for it
    near = np.flatnonzero((outside <= keep + band) & ~sampled)
    if near.size:
        exact = traj.clearance_m(threats[near])
        if np.any(exact + band <= keep[near]):
            return False
        sampled[near[exact - band <= keep[near]]] = True
    cols = np.flatnonzero(sampled)
    if not cols.size:
        return True
    where = {int(j): i for i, j in enumerate(cols)}
    return _flies_clear_sampled(
        traj, threats[cols], keep[cols], speed_max_mps, tuple(where[int(j)] for j in exempt)
    )


def _flies_clear_sampled(
    traj: Trajectory,
    threats: np.ndarray,
    keep_out: np.ndarray,
    speed_max_mps: float,
    exempt: Sequence[int],
) -> bool:
    s = traj.sample_array(25.0 / speed_max_mps)
    track = np.column_stack([s["east_m"], s["north_m"]])
    gaps = _leg_clearance(track, threats) if len(track) > 1 else np.hypot(*(track - threats).T)
    bad = np.asarray(gaps, dtype=float).reshape(-1, len(threats)) <= keep_out[None, :]
    for j in exempt:  # legs before the track first leaves circle j are exempt from it
        out = np.flatnonzero(np.hypot(*(track - threats[j]).T) > keep_out[j])
        bad[: (int(out[0]) if out.size else len(bad)), j] = False
    return not bool(bad.any())


def flyable_count(mission: Mission) -> int:
    """How many candidates :func:`flyable_candidates` builds and checks per member: twice
    ``planner.k`` (one doubling of the paper's adaptive k; loiter orbits go on from there),
    at most ``intercept.k_max``."""
    return max(mission.planner.k, min(2 * mission.planner.k, mission.intercept.k_max))


def _tg_turn_rate_rad_s(mission: Mission, uav: Uav) -> float:
    return mission.trajectory.turn_rate_margin * uav.turn_rate_max_rad_s


def _keep_out_m(mission: Mission, lethal_radius_m: np.ndarray | None) -> np.ndarray | None:
    """Each threat's hard keep-out for paths and trajectories: its lethal radius plus
    ``planner.lethal_margin_m`` (None without lethal radii)."""
    if lethal_radius_m is None or not len(lethal_radius_m):
        return None
    return np.asarray(lethal_radius_m, dtype=float) + mission.planner.lethal_margin_m


def _keep_out_of(
    mission: Mission, threats_m: np.ndarray, lethal_radius_m: np.ndarray | None
) -> np.ndarray | None:
    """:func:`_keep_out_m` when there is one per threat of ``threats_m`` (else nothing to
    check a trajectory against)."""
    keep_out = _keep_out_m(mission, lethal_radius_m)
    return keep_out if keep_out is not None and len(keep_out) == len(threats_m) else None


def tg_accel_mps2(mission: Mission, uav: Uav) -> float:
    """The acceleration of the TG's speed ramps: ``trajectory.accel_margin`` of the vehicle's
    limit (the autopilot's speed loop needs room to follow)."""
    return mission.trajectory.accel_margin * uav.accel_max_mps2


def tg_orbit_time_s(mission: Mission, uav: Uav) -> float:
    """Duration of one loiter circle at the TG's turn rate, ``2 pi / c`` (any speed)."""
    return 2.0 * math.pi / _tg_turn_rate_rad_s(mission, uav)


def tg_turn_radius_m(mission: Mission, uav: Uav, start: VehicleStart | None = None) -> float:
    """The turn radius of every planned trajectory of ``uav``: that of its top speed at the
    TG's turn rate. Slower speeds fly the same geometry below the turn-rate bound.

    From a ``start`` that keeps a wind reserve, the top speed is over the ground: the top
    true airspeed plus the wind it measured, since a turn is flown through a tailwind too (a
    U-turn planned for 28 m/s and flown at 33 m/s over the ground in a 5 m/s wind needs
    more turn rate than the limit, and overshoots).
    """
    top = uav.speed_max_mps
    if start is not None and start.wind_reserve_mps > 0.0:
        top = start.tas_per_eas * top + math.hypot(*start.wind_en)
    return top / _tg_turn_rate_rad_s(mission, uav)


def wind_reserve_mps(wind_speed_mps: float, *, floor_mps: float = 1.0,
                     step_mps: float = 0.5, gain: float = 1.2, extra_mps: float = 0.5) -> float:
    """The speed a vehicle keeps in reserve at each end of its range for a wind of
    ``wind_speed_mps``: the TG's speeds are ground speeds and the autopilot holds an
    airspeed, so a headwind leg needs ``|w|`` more airspeed than the ground speed planned
    and a tailwind leg ``|w|`` less; ``gain |w| + extra_mps`` of it, as the estimate may be
    short. Rounded up to ``step_mps`` (a plan does not change with the estimate's noise); 0
    below ``floor_mps`` (calm: what the speed margin absorbs).

    >>> wind_reserve_mps(3.1), wind_reserve_mps(0.6)
    (4.5, 0.0)
    """
    w = float(wind_speed_mps)
    if not (math.isfinite(w) and w >= floor_mps):
        return 0.0
    # the estimate after a straight take-off is short of the wind (along the take-off,
    # the wind and the true airspeed's ratio are not apart): 3-3.5 m/s for 5 blowing
    w = gain * w + extra_mps
    return math.ceil(w / step_mps - 1e-9) * step_mps


def _wind_split(start: VehicleStart, position_m: np.ndarray,
                target_m: tuple[float, float] | None) -> tuple[float, float]:
    """The wind reserve at the low and the high end of the range: a tailwind towards the
    target (cosine ``u`` of the wind and the start-to-target line) needs the low end
    (the vehicle cannot slow down enough: it arrives early), a headwind the high end; each
    end keeps at least half of it for the legs that turn away (an escape, a detour, the
    approach to the radar boundary)."""
    r = start.wind_reserve_mps
    w = math.hypot(*start.wind_en)
    if r <= 0.0 or target_m is None or not w > 0.0:
        return r, r
    d = np.asarray(target_m, dtype=float) - position_m
    dist = float(np.hypot(*d))
    if not dist > 0.0:
        return r, r
    u = float(np.dot(d, start.wind_en)) / (dist * w)
    return r * max(0.5, 0.5 * (1.0 + u)), r * max(0.5, 0.5 * (1.0 - u))


def member_limits(
    mission: Mission,
    uav_id: str,
    start: VehicleStart,
    threats_m: np.ndarray,
    lengths_m: np.ndarray | None = None,
    *,
    lethal_radius_m: np.ndarray | None = None,
    target_m: tuple[float, float] | None = None,
) -> dict[str, float]:
    """A member's envelope for its coordination function: its speed range less the reserve
    ``intercept.speed_margin`` at each end (kept for :func:`vehicle_trajectory`'s speed
    re-solve) and less the start's ``wind_reserve_mps`` (kept for the autopilot to hold the
    planned ground speeds into the wind), the orbit time ``2 pi / c`` of the TG's turn rate,
    and the threat cost per metre of a loiter orbit at its start.

    With the start's speed known and the candidates' ``lengths_m``, the speed range is the one
    the constant-speed model of the coordination functions (``TOT = L / V``) can promise: a
    trajectory that first ramps from the start speed to ``V`` arrives later (or earlier) than
    ``L / V``, so each end is replaced by the effective speed ``L / TOT(V)`` of the candidate
    it restricts most. Every TOT the functions then offer is flown exactly, by a cruise speed
    within the range (:func:`vehicle_trajectory`).

    A start inside a keep-out (``lethal_radius_m`` given, :func:`escape_from`) gets no
    ``orbit_time_s``: its loiter orbits would be flown there, so it never loiters."""
    u = mission.uav(uav_id)
    p = np.asarray(start.position_m, dtype=float)
    probe = np.array([[0.0, 0.0], [1.0, 0.0]]) + p  # 1 m: threat cost per metre there
    # in a wind, the true airspeeds of the held range (calm: the range as it is)
    k = min(max(start.tas_per_eas, 1.0), 1.2) if start.wind_reserve_mps > 0.0 else 1.0
    v_min, v_max = k * u.speed_min_mps, k * u.speed_max_mps
    reserve = mission.intercept.speed_margin * (v_max - v_min)
    lo_w, hi_w = _wind_split(start, p, target_m)
    # the wind's reserve, but never more than leaves a tenth of the range to plan in
    room = max(0.9 * (v_max - v_min) - 2.0 * reserve, 0.0)
    if lo_w + hi_w > room:
        lo_w, hi_w = (room * lo_w / (lo_w + hi_w), room * hi_w / (lo_w + hi_w))
    lo, hi = v_min + reserve + lo_w, v_max - reserve - hi_w
    if start.speed_mps is not None and lengths_m is not None and len(lengths_m):
        a, v0 = tg_accel_mps2(mission, u), float(start.speed_mps)

        def effective(v: float) -> list[float]:  # L / (time to fly L ramping to cruise v)
            ramp = SpeedRamp(v0, v, a)
            return [float(length) / ramp.t_at(float(length)) for length in lengths_m]

        hi_eff, lo_eff = min(effective(hi)), max(effective(lo))
        if 0.0 < lo_eff < hi_eff:
            lo, hi = lo_eff, hi_eff
    out = {
        "speed_min_mps": lo,
        "speed_max_mps": hi,
        "speed_nom_mps": u.speed_nom_mps,
        "orbit_time_s": tg_orbit_time_s(mission, u),
        "orbit_threat_per_m": polyline_threat_cost(probe, threats_m, mission.planner.alpha),
    }
    if _escape_circles(mission, start, np.asarray(threats_m), lethal_radius_m, uav_id):
        del out["orbit_time_s"]
    return out


def team_plan(
    mission: Mission,
    target_id: str,
    limits: Mapping[str, Mapping[str, float]],
    boundary_k_max: Mapping[str, BoundaryCandidates],
    truncated: Collection[str] = (),
) -> TeamResult:
    """TOT* of one team, with the paper's adaptive k and, beyond it, loiter orbits.

    ``boundary_k_max`` holds each member's boundary candidates computed with
    ``intercept.k_max`` paths; the adaptive search uses their best-``k`` prefixes, which are
    exactly the ``k``-best sets since k-best paths come out in order. So every member can run
    this on the same data and get the same answer.

    The members of ``truncated`` gave only a prefix of theirs (their first ``planner.k``;
    they have more). Where the search needs more of one of them, there is no answer yet:
    the result names them all in ``needs`` (the search with their full candidates gives the
    answer; where it needs none, the answer is already the one it would give).
    """
    members = tuple(sorted(limits))
    empty = [m for m in members if len(boundary_k_max[m].lengths_m) == 0]
    if empty:
        why = f"no candidate of {empty} flies clear of every lethal radius"
        return TeamResult(target_id, members, None, 0, {}, why, tuple(empty))

    def candidates(member: str, k: int) -> tuple[np.ndarray, np.ndarray]:
        bc = boundary_k_max[member]
        if member in truncated and k > len(bc.lengths_m):
            raise _Truncated
        return bc.lengths_m[:k], bc.threat_costs[:k]

    k0 = min(mission.planner.k, mission.intercept.k_max)
    try:
        tot, k_used, functions = plan_team(
            members,
            candidates,
            lambda m: limits[m],
            kappa=mission.planner.kappa,
            k=k0,
            k_max=max(k0, mission.intercept.k_max),
            max_orbits=mission.intercept.max_orbits,
            max_delay_s=mission.intercept.max_delay_s,
        )
    except NoCommonTOT as exc:
        blocking = tuple(sorted(exc.members)) or members
        return TeamResult(
            target_id, members, None, mission.intercept.k_max, {}, str(exc), blocking
        )
    except _Truncated:
        needs = tuple(sorted(set(truncated) & set(members)))
        why = f"the first {k0} candidates of {list(members)} have no common TOT"
        return TeamResult(target_id, members, None, k0, {}, why, needs=needs)
    return TeamResult(target_id, members, tot, k_used, functions)


class _Truncated(Exception):  # noqa: N818 - internal signal of team_plan, never escapes
    """The adaptive k asked a truncated member for more candidates than it gave."""


def vehicle_trajectory(
    mission: Mission,
    uav_id: str,
    start: VehicleStart,
    boundary: BoundaryCandidates,
    team: TeamResult,
    cache: BuildCache | None = None,
) -> Trajectory:
    """The TG trajectory of one member, timed to arrive on the boundary at TOT*.

    The geometry has the turn radius :func:`tg_turn_radius_m` whatever the speed, so its path
    part is exactly the flyable length the team planned on (:func:`flyable_candidates`), and
    the speed that flies it, after ``n`` loiter orbits of ``2 pi / c`` s each, in TOT* is
    ``L / (TOT* - n 2 pi / c)``: the coordination function's speed, recomputed from the
    trajectory itself so that no rounding of the negotiated numbers moves the arrival. A
    candidate planned on its path length (beyond the first ``planner.k``) is re-timed the same
    way, within the whole speed range (the coordination functions kept a reserve at each end).

    With the start's speed known, the trajectory starts at it and ramps to the cruise speed
    (``trajectory.SpeedRamp``): the cruise speed is the one whose ramp plus cruise lasts exactly
    TOT* (``SpeedRamp.cruise_speed``), so the reference never asks for a speed step and still
    arrives on time. (A loiter that would have to start by slowing down keeps the step: its
    radius ``V / c`` is too tight for the faster start speed.)

    ``cache``: the :class:`~companion.trajectory.BuildCache` of :func:`member_boundary`'s
    builds from the same start (the same result, without planning the path again).
    """
    assert team.tot is not None
    choice = team.tot.choices[uav_id]
    uav = mission.uav(uav_id)
    waypoints = boundary.waypoints[choice.candidate]
    c = _tg_turn_rate_rad_s(mission, uav)
    radius = tg_turn_radius_m(mission, uav, start)
    # every build below has the same geometry (that of the flyable builds too: one radius)
    cache = BuildCache() if cache is None else cache

    def build(speed: float, v0: float | None, measure: bool = True) -> Trajectory:
        return build_trajectory(
            waypoints,
            speed_mps=speed,
            turn_rate_rad_s=c,
            initial_heading_rad=start.heading_rad,
            loiter_turns=choice.orbits,
            turn_radius_m=radius,
            initial_speed_mps=v0,
            accel_mps2=tg_accel_mps2(mission, uav),
            cache=cache,
            measure=measure,
        )

    first_speed = min(choice.speed_mps, uav.speed_max_mps)
    traj = build(first_speed, None, measure=False)  # its lengths only, unless it is the one
    path_m = traj.length_m - traj.loiter_length_m
    flying_s = team.tot.tot_s - choice.orbits * 2.0 * math.pi / c
    v0 = start.speed_mps
    if v0 is not None:
        ramped = SpeedRamp.cruise_speed(path_m, flying_s, v0, tg_accel_mps2(mission, uav))
        if math.isfinite(ramped) and not (choice.orbits and v0 > ramped):
            return build(float(np.clip(ramped, uav.speed_min_mps, uav.speed_max_mps)), v0)
    speed = float(np.clip(path_m / flying_s, uav.speed_min_mps, uav.speed_max_mps))
    return build(first_speed if abs(speed - traj.speed_mps) <= 1e-12 * speed else speed, None)


def late_trajectory(
    mission: Mission,
    uav_id: str,
    start: VehicleStart,
    boundary: BoundaryCandidates,
    team: TeamResult,
    delay_s: float,
    *,
    threats_m: np.ndarray,
    lethal_radius_m: np.ndarray | None,
    tolerance_s: float = 0.05,
) -> Trajectory | None:
    """The member's part of the team's plan when it can start only ``delay_s`` after the
    epoch's start (the agreement came late: switching to :func:`vehicle_trajectory` then would
    move the reference back in time, kilometres away from the vehicle that flew on).

    The same chosen path, its first waypoint moved to ``start`` (where the reference is at
    the switch), timed to arrive on the boundary at the same TOT* (``delay_s`` less to fly).
    None when that is not possible: the new first leg passes a threat's keep-out, or no speed
    in the vehicle's range arrives within ``tolerance_s`` of TOT*.
    """
    assert team.tot is not None
    choice = team.tot.choices[uav_id]
    moved = np.array(boundary.waypoints[choice.candidate], dtype=float)
    moved[0] = start.position_m
    waypoints = list(boundary.waypoints)
    waypoints[choice.candidate] = moved
    left_s = team.tot.tot_s - delay_s
    if left_s <= 0.0:
        return None
    shifted = replace(team, tot=msgspec.structs.replace(team.tot, tot_s=left_s))
    traj = vehicle_trajectory(
        mission, uav_id, start, replace(boundary, waypoints=tuple(waypoints)), shifted
    )
    if abs(traj.duration_s - left_s) > tolerance_s:
        return None
    threats = np.asarray(threats_m, dtype=float).reshape(-1, 2)
    keep_out = _keep_out_of(mission, threats, lethal_radius_m)
    if not flies_clear(traj, threats, keep_out, mission.uav(uav_id).speed_max_mps):
        return None
    return traj
