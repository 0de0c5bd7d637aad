"""Candidate paths between two points over the threat graph (Beard et al. 2002, Sec. III-A).

Contract
--------
:func:`k_best_paths` takes a :class:`~companion.planner.voronoi.ThreatGraph`, a start and a goal
(ENU metres, shape (2,)) and ``k``, and returns up to ``k`` :class:`CandidatePath` (waypoints
from start to goal, length in m, eq. (1) threat cost in m, eq. (3) cost), loopless, best first,
``cost`` non-decreasing. One graph serves every query: its arrays are not modified; it only
memoises, per goal, the goal's joins and the shortest-path tree towards it (up to 64 goals),
so the queries of several vehicles to one target share that work, and per start the start's
joins (up to 4 starts: a vehicle's table asks from one start for every target).

The start and the goal are joined to the vertices of the cell that contains each (the cell of
the nearest threat, clipped to the region), and to each other by a straight edge when they lie
in the same cell (the segment then stays in that convex cell). Joins whose eq. (1) cost is
infinite (a sample point exactly on a threat) are left out. The search is
:mod:`companion.planner.kbest`; start edges are used only leaving the start and goal edges
only entering the goal, which gives the same loopless paths as the undirected graph.
A start (goal) exactly on a graph node is merged with that node: the node's edges become the
start's (goal's), so no path passes through the start's point twice; a start equal to the goal
gives the one path ``[start, goal]`` of length 0.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from companion.planner.costs import edge_costs, edge_threat_costs
from companion.planner.kbest import k_shortest_simple_paths, reverse_tree, search
from companion.planner.voronoi import ThreatGraph

__all__ = ["CandidatePath", "QueryGraph", "k_best_paths", "prepare_goals", "query_graph"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class CandidatePath:
    """One candidate path (``eq=False``: compared by identity, the arrays are read-only).

    Attributes
    ----------
    waypoints_m : ndarray, shape (n, 2)
        ENU metres, ``waypoints_m[0]`` is the start and ``waypoints_m[-1]`` the goal.
    length_m : float
        Eq. (2) summed over the path.
    threat_cost : float
        Eq. (1) summed over the path (m, with alpha in m^4).
    cost : float
        ``kappa * length_m + (1 - kappa) * threat_cost`` (eq. 3).
    """

    waypoints_m: FloatArray
    length_m: float
    threat_cost: float
    cost: float


@dataclass(frozen=True, eq=False)
class QueryGraph:
    """The threat graph plus one start and one goal: nodes ``V`` (start) and ``V + 1`` (goal).

    ``edges`` are the graph's edges followed by the start and goal joins (undirected pairs);
    a node exactly at the start or goal is merged into it (its edges renamed, see
    :func:`k_best_paths`).
    """

    nodes_m: FloatArray
    edges: NDArray[np.intp]
    edge_length_m: FloatArray
    edge_threat_cost: FloatArray
    edge_cost: FloatArray
    start: int
    goal: int


def query_graph(graph: ThreatGraph, start_m: ArrayLike, goal_m: ArrayLike) -> QueryGraph:
    """The graph that :func:`k_best_paths` searches, as arrays (for plotting and baselines)."""
    start, goal = _point(start_m, "start_m"), _point(goal_m, "goal_m")
    return _query_arrays(graph, start, goal, _joins(graph, start, goal, _goal_side(graph, goal)))


def k_best_paths(
    graph: ThreatGraph, start_m: ArrayLike, goal_m: ArrayLike, k: int
) -> list[CandidatePath]:
    """Up to ``k`` loopless threat-graph paths from ``start_m`` to ``goal_m``, best first.

    Parameters
    ----------
    graph : ThreatGraph
        From :func:`companion.planner.build_threat_graph`.
    start_m, goal_m : array_like, shape (2,)
        ENU metres.
    k : int
        Number of paths wanted (>= 0); fewer are returned when fewer exist.

    Returns
    -------
    list of CandidatePath
        Non-decreasing ``cost``; empty when the goal cannot be reached.

    Raises
    ------
    ValueError
        A point that is not two finite numbers, or a negative ``k``.
    """
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    start, goal = _point(start_m, "start_m"), _point(goal_m, "goal_m")
    if np.array_equal(start, goal):
        return [_point_path(start)] if k > 0 else []
    side = _goal_side(graph, goal)
    joins = _joins(graph, start, goal, side)
    coords = np.vstack([graph.nodes_m, start, goal])
    s, t = graph.n_nodes, graph.n_nodes + 1
    if joins.start_node < 0 and joins.goal_node < 0:
        nbrs, costs, eids, h, nxt = _start_side(graph, side, joins)
        found = [p for _, p in search(nbrs, costs, h, nxt, s, t, k)]
        edge_ids = [[eids[u][nbrs[u].index(w)] for u, w in itertools.pairwise(p)] for p in found]
        lengths = np.concatenate([graph.edge_length_m, joins.length])
        threats = np.concatenate([graph.edge_threat_cost, joins.threat])
    else:  # start or goal exactly on a node: search the contracted graph (rare, slower)
        q = _query_arrays(graph, start, goal, joins)
        found = [p for _, p in k_shortest_simple_paths(len(coords), q.edges, q.edge_cost, s, t, k)]
        index = {(min(u, w), max(u, w)): i for i, (u, w) in enumerate(q.edges.tolist())}
        edge_ids = [[index[min(u, w), max(u, w)] for u, w in itertools.pairwise(p)] for p in found]
        lengths, threats = q.edge_length_m, q.edge_threat_cost
    out = _candidates(found, edge_ids, coords, lengths, threats, graph.kappa)
    out.sort(key=lambda c: c.cost)  # keys and re-summed costs may differ in the last ulp
    return out


# --- helpers ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Joins:
    pairs: NDArray[np.intp]  # (J, 2): the goal side's (w, goal), then (start, w), (start, goal)
    length: FloatArray
    threat: FloatArray
    cost: FloatArray
    start_node: int  # the node exactly at the start, or -1
    goal_node: int  # the node exactly at the goal, or -1


@dataclass(frozen=True)
class _GoalSide:
    """Everything of a query that depends on the goal only (memoised on the graph)."""

    cell: int
    pairs: NDArray[np.intp]  # (J, 2) = (w, goal)
    length: FloatArray
    threat: FloatArray
    cost: FloatArray
    goal_node: int
    nbrs: list[tuple[int, ...]]  # forward adjacency with the arcs into the goal; start slot ()
    costs: list[tuple[float, ...]]
    eids: list[tuple[int, ...]]
    h: list[float]  # cost to the goal; the start's entry is filled per query
    nxt: list[int]


@dataclass(frozen=True)
class _StartJoins:
    """The start's joins to the vertices of its cell (memoised on the graph per start)."""

    cell: int
    vertices: NDArray[np.intp]
    length: FloatArray
    threat: FloatArray
    cost: FloatArray


_MEMO_GOALS = 64
_MEMO_STARTS = 4


def _point(p: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(p, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be two finite numbers (east_m, north_m), got {p!r}")
    return arr


def _segment_costs(
    graph: ThreatGraph, p0: FloatArray, p1: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    length = np.hypot(*(p1 - p0).T)
    threat = edge_threat_costs(p0, p1, graph.threats_m, graph.alpha)
    return length, threat, edge_costs(length, threat, graph.kappa)


def _goal_side(graph: ThreatGraph, goal: FloatArray) -> _GoalSide:
    """Goal joins, forward adjacency and the tree towards the goal, memoised per goal."""
    key = goal.tobytes()
    memo = graph.query_memo
    hit = memo.get(key)
    if hit is not None:
        return hit
    t = graph.n_nodes + 1
    cell = graph.cell_of(goal)
    vg = graph.cell_vertices(cell)
    joins = _finite(vg, *_segment_costs(graph, graph.nodes_m[vg], np.tile(goal, (vg.size, 1))))
    vg, cost = joins[0], joins[3]
    # Reverse graph: base (symmetric), an empty start row, the goal row = arcs into the goal.
    indptr, indices, data = graph.csr
    r_indptr = np.concatenate([indptr, [indptr[-1], indptr[-1] + vg.size]])
    h, nxt = reverse_tree(r_indptr, np.concatenate([indices, vg]), np.concatenate([data, cost]), t)
    return _remember(memo, key, _side_of(graph, cell, joins, h, nxt))


def prepare_goals(graph: ThreatGraph, goals_m: ArrayLike) -> None:
    """Memoise on ``graph`` the goal-side work of :func:`k_best_paths` for many goals at once:
    their joins costed in one eq. (1) call, their trees in one Dijkstra call over the graph
    with every goal added (a goal has arcs in only, so no tree passes through another goal).

    The same memo entries, bit for bit, as the goals' first queries would make one at a time
    (a vehicle's table asks for every open target); goals already memoised, non-finite, or
    beyond half the memo's room are left to their queries.
    """
    memo = graph.query_memo
    todo: dict[bytes, FloatArray] = {}
    for goal in np.asarray(goals_m, dtype=float).reshape(-1, 2):
        if np.all(np.isfinite(goal)) and goal.tobytes() not in memo:
            todo.setdefault(goal.tobytes(), goal)
    goals = list(todo.values())[: _MEMO_GOALS // 2]
    if len(goals) < 2:
        return
    v = graph.n_nodes
    cells = [graph.cell_of(goal) for goal in goals]
    vgs = [graph.cell_vertices(cell) for cell in cells]
    sizes = [vg.size for vg in vgs]
    costed = _segment_costs(
        graph, graph.nodes_m[np.concatenate(vgs)], np.repeat(np.array(goals), sizes, axis=0)
    )
    cuts = np.cumsum(sizes)[:-1]
    joins = [
        _finite(vg, *parts)
        for vg, *parts in zip(vgs, *(np.split(x, cuts) for x in costed), strict=True)
    ]
    # One reverse graph: base, an empty start row, then goal i's row (its arcs in) as v + 1 + i
    indptr, indices, data = graph.csr
    r_indptr = np.concatenate([indptr, indptr[-1] + np.cumsum([0, *(j[0].size for j in joins)])])
    r_indices = np.concatenate([indices, *(j[0] for j in joins)])
    r_data = np.concatenate([data, *(j[3] for j in joins)])
    n = v + 1 + len(goals)
    dist, pred = dijkstra(
        csr_matrix((r_data, r_indices, r_indptr), shape=(n, n)),
        directed=True,
        indices=v + 1 + np.arange(len(goals)),
        return_predecessors=True,
    )
    for i, (goal, cell, j) in enumerate(zip(goals, cells, joins, strict=True)):
        h = dist[i, : v + 2].tolist()
        h[v + 1] = 0.0  # this goal's slot
        nxt = np.where(pred[i, : v + 2] > v, v + 1, pred[i, : v + 2]).tolist()
        nxt[v + 1] = -9999  # (the goal has no next hop)
        _remember(memo, goal.tobytes(), _side_of(graph, cell, j, h, nxt))


def _finite(
    vg: NDArray[np.intp], length: FloatArray, threat: FloatArray, cost: FloatArray
) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
    """A goal's joins without those of infinite cost (a sample point exactly on a threat)."""
    ok = np.isfinite(cost)
    return vg[ok], length[ok], threat[ok], cost[ok]


def _side_of(
    graph: ThreatGraph,
    cell: int,
    joins: tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray],
    h: list[float],
    nxt: list[int],
) -> _GoalSide:
    """The goal side of a goal in ``cell`` with these joins and tree (see :class:`_GoalSide`)."""
    vg, length, threat, cost = joins
    t = graph.n_nodes + 1
    on_node = np.flatnonzero(length == 0.0)
    nbrs = [*graph.neighbours, (), ()]
    costs = [*graph.neighbour_costs, (), ()]
    eids = [*graph.neighbour_edges, (), ()]
    e0 = graph.n_edges
    for j, (w, c) in enumerate(zip(vg.tolist(), cost.tolist(), strict=True)):
        nbrs[w] = (*nbrs[w], t)
        costs[w] = (*costs[w], c)
        eids[w] = (*eids[w], e0 + j)
    return _GoalSide(
        cell=cell,
        pairs=np.stack([vg, np.full(vg.size, t)], axis=1).astype(np.intp),
        length=length,
        threat=threat,
        cost=cost,
        goal_node=int(vg[on_node[0]]) if on_node.size else -1,
        nbrs=nbrs,
        costs=costs,
        eids=eids,
        h=h,
        nxt=nxt,
    )


def _remember(memo: dict[bytes, object], key: bytes, side: _GoalSide) -> _GoalSide:
    if len(memo) >= _MEMO_GOALS:
        memo.pop(next(iter(memo)))
    memo[key] = side
    return side


def _start_joins(graph: ThreatGraph, start: FloatArray) -> _StartJoins:
    """The start's cell and its joins to that cell's vertices, memoised per start (a
    vehicle's table asks from one start for every target)."""
    key = b"start" + start.tobytes()
    memo = graph.query_memo
    hit = memo.get(key)
    if hit is not None:
        return hit
    cell = graph.cell_of(start)
    vs = graph.cell_vertices(cell)
    ends = graph.nodes_m[vs]
    joins = _StartJoins(cell, vs, *_segment_costs(graph, np.tile(start, (ends.shape[0], 1)), ends))
    starts = [k for k in memo if k.startswith(b"start")]
    if len(starts) >= _MEMO_STARTS:
        del memo[starts[0]]
    if len(memo) >= _MEMO_GOALS:  # the memo's bound holds for both kinds of entry
        memo.pop(next(iter(memo)))
    memo[key] = joins
    return joins


def _joins(graph: ThreatGraph, start: FloatArray, goal: FloatArray, side: _GoalSide) -> _Joins:
    """The goal side's joins followed by the start's (and the direct edge in a shared cell)."""
    s, t = graph.n_nodes, graph.n_nodes + 1
    here = _start_joins(graph, start)
    cs, vs = here.cell, here.vertices
    if cs == side.cell:
        ends = np.vstack([graph.nodes_m[vs], goal[None, :]])
        length, threat, cost = _segment_costs(graph, np.tile(start, (ends.shape[0], 1)), ends)
    else:
        length, threat, cost = here.length, here.threat, here.cost
    targets = np.concatenate([vs, [t]]) if cs == side.cell else vs
    ok = np.isfinite(cost)
    targets, length, threat, cost = targets[ok], length[ok], threat[ok], cost[ok]
    on_node = np.flatnonzero((length == 0.0) & (targets != t))
    start_pairs = np.stack([np.full(targets.size, s), targets], axis=1).astype(np.intp)
    return _Joins(
        pairs=np.vstack([side.pairs, start_pairs]),
        length=np.concatenate([side.length, length]),
        threat=np.concatenate([side.threat, threat]),
        cost=np.concatenate([side.cost, cost]),
        start_node=int(targets[on_node[0]]) if on_node.size else -1,
        goal_node=side.goal_node,
    )


def _query_arrays(
    graph: ThreatGraph, start: FloatArray, goal: FloatArray, joins: _Joins
) -> QueryGraph:
    """Graph edges + joins; a node exactly at the start (goal) is merged into the start (goal).

    Merging keeps every path from coming back to the start's (goal's) point through that node;
    of two parallel edges after the merge the cheaper is kept.
    """
    s, t = graph.n_nodes, graph.n_nodes + 1
    edges = np.vstack([graph.edges, joins.pairs])
    length = np.concatenate([graph.edge_length_m, joins.length])
    threat = np.concatenate([graph.edge_threat_cost, joins.threat])
    cost = np.concatenate([graph.edge_cost, joins.cost])
    if joins.start_node >= 0 or joins.goal_node >= 0:
        edges = edges.copy()
        for node, end in ((joins.start_node, s), (joins.goal_node, t)):
            if node >= 0:
                edges[edges == node] = end
        lo, hi = edges.min(axis=1), edges.max(axis=1)
        order = np.lexsort((cost, hi, lo))
        first = np.ones(order.shape[0], dtype=bool)
        first[1:] = (lo[order][1:] != lo[order][:-1]) | (hi[order][1:] != hi[order][:-1])
        keep = order[first & (lo[order] != hi[order])]
        edges, length, threat, cost = edges[keep], length[keep], threat[keep], cost[keep]
    return QueryGraph(
        nodes_m=np.vstack([graph.nodes_m, start, goal]),
        edges=edges,
        edge_length_m=length,
        edge_threat_cost=threat,
        edge_cost=cost,
        start=s,
        goal=t,
    )


def _start_side(
    graph: ThreatGraph, side: _GoalSide, joins: _Joins
) -> tuple[
    list[tuple[int, ...]], list[tuple[float, ...]], list[tuple[int, ...]], list[float], list[int]
]:
    """The goal side's adjacency and tree (copied) plus the start's out-arcs and cost-to-go."""
    s = graph.n_nodes
    first = graph.n_edges + side.pairs.shape[0]
    arcs = joins.pairs[side.pairs.shape[0] :, 1].tolist()
    arc_costs = joins.cost[side.pairs.shape[0] :].tolist()
    nbrs, costs, eids = list(side.nbrs), list(side.costs), list(side.eids)
    nbrs[s], costs[s] = tuple(arcs), tuple(arc_costs)
    eids[s] = tuple(range(first, first + len(arcs)))
    h, nxt = list(side.h), list(side.nxt)
    best, hop = math.inf, -9999
    for w, c in zip(arcs, arc_costs, strict=True):
        if c + h[w] < best:
            best, hop = c + h[w], w
    h[s], nxt[s] = best, hop
    return nbrs, costs, eids, h, nxt


def _candidates(
    paths: list[list[int]],
    edge_ids: list[list[int]],
    coords: FloatArray,
    lengths: FloatArray,
    threats: FloatArray,
    kappa: float,
) -> list[CandidatePath]:
    """Sum lengths and threat costs of all paths at once (one reduceat per quantity)."""
    if not paths:
        return []
    flat = [e for ids in edge_ids for e in ids]
    starts = np.cumsum([0] + [len(ids) for ids in edge_ids[:-1]])
    length = np.add.reduceat(lengths[flat], starts).tolist()
    threat = np.add.reduceat(threats[flat], starts).tolist()
    out = []
    for p, ln, th in zip(paths, length, threat, strict=True):
        waypoints = coords[p]
        waypoints.setflags(write=False)
        out.append(
            CandidatePath(
                waypoints_m=waypoints,
                length_m=ln,
                threat_cost=th,
                cost=kappa * ln + (1.0 - kappa) * th,
            )
        )
    return out


def _point_path(p: FloatArray) -> CandidatePath:
    waypoints = np.vstack([p, p])
    waypoints.setflags(write=False)
    return CandidatePath(waypoints_m=waypoints, length_m=0.0, threat_cost=0.0, cost=0.0)
