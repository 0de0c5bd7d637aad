"""Candidate paths between two points over the threat graph (Beard et al. 2002, Sec. III-A).

Contract
--------
:func:`k_best_paths` takes a :class:`~companion.planner.voronoi.ThreatGraph`, a start and a goal
(ENU metres, shape (2,)) and ``k``, and returns up to ``k`` :class:`CandidatePath` (waypoints
from start to goal, length in m, eq. (1) threat cost in m, eq. (3) cost), loopless, best first,
``cost`` non-decreasing. The graph is not modified, so one graph serves every query.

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

from companion.planner.costs import edge_costs, edge_threat_costs
from companion.planner.kbest import k_shortest_simple_paths, reverse_tree, search
from companion.planner.voronoi import ThreatGraph

__all__ = ["CandidatePath", "QueryGraph", "k_best_paths", "query_graph"]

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
    return _query_arrays(graph, start, goal, _joins(graph, start, goal))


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
    joins = _joins(graph, start, goal)
    coords = np.vstack([graph.nodes_m, start, goal])
    s, t = graph.n_nodes, graph.n_nodes + 1
    if joins.start_node < 0 and joins.goal_node < 0:
        nbrs, costs, eids = _overlay(graph, joins)
        h, nxt = _goal_tree(graph, joins, nbrs, costs)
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
    pairs: NDArray[np.intp]  # (J, 2): (start, w), (w, goal), maybe (start, goal)
    length: FloatArray
    threat: FloatArray
    cost: FloatArray
    start_node: int  # the node exactly at the start, or -1
    goal_node: int  # the node exactly at the goal, or -1


def _point(p: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(p, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be two finite numbers (east_m, north_m), got {p!r}")
    return arr


def _joins(graph: ThreatGraph, start: FloatArray, goal: FloatArray) -> _Joins:
    s, t = graph.n_nodes, graph.n_nodes + 1
    cs, cg = graph.cell_of(start), graph.cell_of(goal)
    vs, vg = graph.cell_vertices(cs), graph.cell_vertices(cg)
    direct = [[s, t]] if cs == cg else []
    pairs = np.vstack(
        [
            np.stack([np.full(vs.shape[0], s), vs], axis=1),
            np.stack([vg, np.full(vg.shape[0], t)], axis=1),
            np.asarray(direct, dtype=np.intp).reshape(-1, 2),
        ]
    ).astype(np.intp)
    coords = np.vstack([graph.nodes_m, start, goal])
    p0, p1 = coords[pairs[:, 0]], coords[pairs[:, 1]]
    length = np.hypot(*(p1 - p0).T)
    threat = edge_threat_costs(p0, p1, graph.threats_m, graph.alpha)
    cost = edge_costs(length, threat, graph.kappa)
    ok = np.isfinite(cost)
    pairs, length, threat, cost = pairs[ok], length[ok], threat[ok], cost[ok]
    zero = (length == 0.0) & ~((pairs[:, 0] == s) & (pairs[:, 1] == t))
    at_start = np.flatnonzero(zero & (pairs[:, 0] == s))
    at_goal = np.flatnonzero(zero & (pairs[:, 1] == t))
    return _Joins(
        pairs,
        length,
        threat,
        cost,
        start_node=int(pairs[at_start[0], 1]) if at_start.size else -1,
        goal_node=int(pairs[at_goal[0], 0]) if at_goal.size else -1,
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


def _overlay(
    graph: ThreatGraph, joins: _Joins
) -> tuple[list[tuple[int, ...]], list[tuple[float, ...]], list[tuple[int, ...]]]:
    """Forward adjacency of the query: base lists, start's out-arcs, arcs into the goal."""
    s = graph.n_nodes
    nbrs = [*graph.neighbours, (), ()]
    costs = [*graph.neighbour_costs, (), ()]
    eids = [*graph.neighbour_edges, (), ()]
    start_arcs: tuple[list[int], list[float], list[int]] = ([], [], [])
    e0 = graph.n_edges
    for j, ((u, w), c) in enumerate(zip(joins.pairs.tolist(), joins.cost.tolist(), strict=True)):
        if u == s:
            start_arcs[0].append(w)
            start_arcs[1].append(c)
            start_arcs[2].append(e0 + j)
        else:
            nbrs[u] = (*nbrs[u], w)
            costs[u] = (*costs[u], c)
            eids[u] = (*eids[u], e0 + j)
    nbrs[s], costs[s], eids[s] = tuple(start_arcs[0]), tuple(start_arcs[1]), tuple(start_arcs[2])
    return nbrs, costs, eids


def _goal_tree(
    graph: ThreatGraph,
    joins: _Joins,
    nbrs: list[tuple[int, ...]],
    costs: list[tuple[float, ...]],
) -> tuple[list[float], list[int]]:
    """Cost-to-goal ``h`` and next hop ``nxt`` for every query node (Dijkstra from the goal)."""
    s, t = graph.n_nodes, graph.n_nodes + 1
    indptr, indices, data = graph.csr
    into_goal = joins.pairs[:, 1] == t
    from_nodes = joins.pairs[into_goal, 0]
    from_nodes, goal_costs = from_nodes[from_nodes != s], joins.cost[into_goal][from_nodes != s]
    # Reverse graph: base (symmetric), an empty start row, the goal row = arcs into the goal.
    r_indptr = np.concatenate([indptr, [indptr[-1], indptr[-1] + from_nodes.shape[0]]])
    r_indices = np.concatenate([indices, from_nodes]).astype(np.intp)
    r_data = np.concatenate([data, goal_costs])
    h, nxt = reverse_tree(r_indptr, r_indices, r_data, t)
    best, hop = math.inf, -9999
    for w, c in zip(nbrs[s], costs[s], strict=True):
        if c + h[w] < best:
            best, hop = c + h[w], w
    h[s], nxt[s] = best, hop
    return h, nxt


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
