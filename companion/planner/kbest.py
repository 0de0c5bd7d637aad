"""k shortest loopless paths in non-decreasing cost (the search of Beard et al. 2002, Sec. III-A).

Contract
--------
:func:`k_shortest_simple_paths` takes an undirected graph with non-negative edge weights as
arrays (``edges`` (E, 2) node pairs, ``weights`` (E,)), a source, a target and ``k``, and returns
up to ``k`` loopless source-target paths as ``(cost, [nodes])``, best first, cost
non-decreasing. It returns the same cost sequence as :func:`networkx.shortest_simple_paths`
(Yen) on the same graph, up to float rounding; paths of equal cost may come in another order.
:func:`companion.planner.k_best_paths` uses the same engine on the threat graph.

Algorithm
---------
The paper used "a variation of Eppstein's k-best paths algorithm"; Eppstein enumerates walks,
which on an undirected graph are mostly loops (go and come back along one edge), so this is
Yen's deviation scheme with Lawler's partition instead, made cheap by one shortest-path tree:

1. One Dijkstra (``scipy.sparse.csgraph``) from the target gives ``h(u)``, the exact cost from
   ``u`` to the target in the whole graph, and the tree's next hop ``nxt(u)``.
2. Each popped path ``P`` that left its parent at index ``d`` spawns, for ``j >= d``, the
   subproblem "paths that share ``P[:j+1]`` and do not take the banned next hops at ``P[j]``"
   (Lawler/Murty: these sets partition the remaining paths, so there are no duplicates and no
   spur from before ``d`` is repeated). A subproblem is queued *lazily* with the lower bound
   ``cost(P[:j+1]) + min over allowed neighbours w of (c(P[j], w) + h(w))`` and solved only
   when it reaches the top of the queue; for k = 10 most are never solved.
3. A subproblem is solved by A* from ``P[j]`` on the graph without the prefix nodes, with
   ``h`` as heuristic (admissible: the reduced graph is a subgraph). When A* pops a node whose
   tree path to the target avoids the prefix (and the A* chain), that tree path completes an
   optimal spur at once (``f(u) = g(u) + h(u)`` is then both minimal and realised); this is
   the shortest-path-tree reuse of Feng's node classification, and usually ends the search
   after the first or second pop.

Complexity: one Dijkstra, then per output path O(path length * degree) queue work and one
(typically tiny) A*; networkx's Yen runs a bidirectional Dijkstra for every node of every
output path.

References
----------
J. Y. Yen, "Finding the K shortest loopless paths in a network", Management Science 17 (1971).
E. L. Lawler, "A procedure for computing the K best solutions to discrete optimization
problems", Management Science 18 (1972).
G. Feng, "Finding k shortest simple paths in directed graphs: a node classification
algorithm", Networks 64 (2014).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

__all__ = ["k_shortest_simple_paths"]

Adjacency = Sequence[Sequence[int]]
AdjCosts = Sequence[Sequence[float]]


def k_shortest_simple_paths(
    n_nodes: int,
    edges: ArrayLike,
    weights: ArrayLike,
    source: int,
    target: int,
    k: int,
) -> list[tuple[float, list[int]]]:
    """Up to ``k`` loopless paths from ``source`` to ``target``, cheapest first.

    Parameters
    ----------
    n_nodes : int
        Nodes are ``0 .. n_nodes - 1``.
    edges : array_like of int, shape (E, 2)
        Undirected edges; of parallel edges the cheapest is used; self-loops are ignored.
    weights : array_like, shape (E,)
        Non-negative finite edge weights.
    source, target : int
    k : int
        Number of paths wanted (fewer are returned if the graph has fewer).

    Returns
    -------
    list of (float, list of int)
        ``(cost, nodes)`` per path, cost non-decreasing.

    Raises
    ------
    ValueError
        Bad node index, negative or non-finite weight.

    Examples
    --------
    >>> k_shortest_simple_paths(3, [[0, 1], [1, 2], [0, 2]], [1.0, 1.0, 3.0], 0, 2, 5)
    [(2.0, [0, 1, 2]), (3.0, [0, 2])]
    """
    e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    w = np.asarray(weights, dtype=float).reshape(-1)
    if w.shape[0] != e.shape[0]:
        raise ValueError(f"{e.shape[0]} edges but {w.shape[0]} weights")
    if e.size and (e.min() < 0 or e.max() >= n_nodes):
        raise ValueError("edge node index out of range")
    if not (0 <= source < n_nodes and 0 <= target < n_nodes):
        raise ValueError("source or target out of range")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite and >= 0")
    keep = e[:, 0] != e[:, 1]
    e, w = e[keep], w[keep]
    nbrs, costs, indptr, indices, data = symmetric_adjacency(n_nodes, e, w)
    h, nxt = reverse_tree(indptr, indices, data, target)
    return search(nbrs, costs, h, nxt, source, target, k)


def symmetric_adjacency(
    n_nodes: int, edges: NDArray[np.intp], weights: NDArray[np.float64]
) -> tuple[
    list[tuple[int, ...]],
    list[tuple[float, ...]],
    NDArray[np.intp],
    NDArray[np.intp],
    NDArray[np.float64],
]:
    """Adjacency lists and CSR arrays of an undirected graph (parallel edges: cheapest kept)."""
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    wt = np.concatenate([weights, weights])
    order = np.lexsort((wt, dst, src))
    src, dst, wt = src[order], dst[order], wt[order]
    first = np.ones(src.shape[0], dtype=bool)
    first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
    src, dst, wt = src[first], dst[first], wt[first]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=n_nodes))]).astype(np.intp)
    dst_l, wt_l, ptr = dst.tolist(), wt.tolist(), indptr.tolist()
    nbrs = [tuple(dst_l[a:b]) for a, b in itertools.pairwise(ptr)]
    costs = [tuple(wt_l[a:b]) for a, b in itertools.pairwise(ptr)]
    return nbrs, costs, indptr, dst.astype(np.intp), wt


def reverse_tree(
    indptr: NDArray[np.intp], indices: NDArray[np.intp], data: NDArray[np.float64], root: int
) -> tuple[list[float], list[int]]:
    """Dijkstra from ``root`` over the CSR graph whose row ``u`` lists the arcs ``u -> w``.

    For a graph given as reversed arcs, ``h[u]`` is the cost from ``u`` to ``root`` and
    ``nxt[u]`` the next hop towards it (``-9999`` where there is none).
    """
    n = indptr.shape[0] - 1
    m = csr_matrix((data, indices, indptr), shape=(n, n))
    dist, pred = dijkstra(m, directed=True, indices=root, return_predecessors=True)
    return dist.tolist(), pred.tolist()


def search(
    nbrs: Adjacency,
    costs: AdjCosts,
    h: list[float],
    nxt: list[int],
    source: int,
    target: int,
    k: int,
) -> list[tuple[float, list[int]]]:
    """The k-best engine on adjacency lists with the target's tree ``h``/``nxt`` (see module)."""
    if k <= 0:
        return []
    if source == target:
        return [(0.0, [source])]
    if not h[source] < math.inf:
        return []
    n = len(nbrs)
    seq = itertools.count()
    empty: frozenset[int] = frozenset()
    root = _spur(nbrs, costs, h, nxt, [source], empty, target)
    if root is None:
        return []
    # Queue entries: (key, 0 = solved path | 1 = lower bound, seq, path, dev, banned, prefix_cost)
    queue: list[tuple[float, int, int, list[int], int, frozenset[int], float]] = [
        (root[0], 0, next(seq), root[1], 0, empty, 0.0)
    ]
    out: list[tuple[float, list[int]]] = []
    seen: set[tuple[int, ...]] = set()
    while queue and len(out) < k:
        key, lazy, _, path, dev, banned, pre = heapq.heappop(queue)
        if lazy:
            sol = _spur(nbrs, costs, h, nxt, path[: dev + 1], banned, target)
            if sol is not None:
                heapq.heappush(
                    queue, (pre + sol[0], 0, next(seq), path[:dev] + sol[1], dev, banned, pre)
                )
            continue
        frozen = tuple(path)
        if frozen in seen:  # cannot happen with the Lawler partition; kept as a guard
            continue
        seen.add(frozen)
        out.append((key, path))
        if len(out) < k:
            _spawn(queue, seq, nbrs, costs, h, path, dev, banned, pre, n)
    return out


def _spawn(
    queue: list[tuple[float, int, int, list[int], int, frozenset[int], float]],
    seq: itertools.count[int],
    nbrs: Adjacency,
    costs: AdjCosts,
    h: list[float],
    path: list[int],
    dev: int,
    banned: frozenset[int],
    pre: float,
    n: int,
) -> None:
    """Queue the lazy subproblems of ``path`` for spur indices ``dev .. len(path) - 2``."""
    pos = {node: i for i, node in enumerate(path)}
    acc = pre
    inf = math.inf
    for j in range(dev, len(path) - 1):
        v, ahead = path[j], path[j + 1]
        ban = banned | {ahead} if j == dev else frozenset((ahead,))
        best, step = inf, inf
        for w, c in zip(nbrs[v], costs[v], strict=True):
            if w == ahead:
                step = c
            if w in ban or pos.get(w, n) <= j:
                continue
            f = c + h[w]
            if f < best:
                best = f
        if best < inf:
            heapq.heappush(queue, (acc + best, 1, next(seq), path, j, ban, acc))
        acc += step


def _spur(
    nbrs: Adjacency,
    costs: AdjCosts,
    h: list[float],
    nxt: list[int],
    prefix: list[int],
    banned: frozenset[int],
    target: int,
) -> tuple[float, list[int]] | None:
    """Cheapest path from ``prefix[-1]`` to the target avoiding ``prefix`` and banned first hops.

    A* with the exact whole-graph cost-to-go ``h``; stops early at the first popped node whose
    tree path is valid (see the module docstring). Returns ``(cost, nodes from prefix[-1])``.
    """
    v = prefix[-1]
    blocked = set(prefix)
    inf = math.inf
    g = {v: 0.0}
    parent = {v: -1}
    heap = [(h[v], 0.0, v)]
    while heap:
        _, gu, u = heapq.heappop(heap)
        if gu > g[u]:
            continue
        if u == target:
            return gu, _chain(parent, u)
        if _tree_path_valid(u, v, nxt, parent, blocked, banned, target):
            return gu + h[u], _chain(parent, u) + _tree_tail(nxt, u, target)
        first = u == v
        for w, c in zip(nbrs[u], costs[u], strict=True):
            if w in blocked or (first and w in banned):
                continue
            hw = h[w]
            if hw == inf:
                continue
            ng = gu + c
            if ng < g.get(w, inf):
                g[w] = ng
                parent[w] = u
                heapq.heappush(heap, (ng + hw, ng, w))
    return None


def _tree_path_valid(
    u: int,
    v: int,
    nxt: list[int],
    parent: dict[int, int],
    blocked: set[int],
    banned: frozenset[int],
    target: int,
) -> bool:
    """Whether the tree path from ``u`` avoids the prefix, the A* chain and banned first hops."""
    y = nxt[u]
    if u == v:
        if y in banned:
            return False
        chain: set[int] = set()
    else:
        chain = set()
        z = parent[u]
        while z != -1:
            chain.add(z)
            z = parent[z]
    while y != target:
        if y < 0 or y in blocked or y in chain:
            return False
        y = nxt[y]
    return True


def _chain(parent: dict[int, int], u: int) -> list[int]:
    out = []
    while u != -1:
        out.append(u)
        u = parent[u]
    out.reverse()
    return out


def _tree_tail(nxt: list[int], u: int, target: int) -> list[int]:
    out = []
    y = nxt[u]
    while y != target:
        out.append(y)
        y = nxt[y]
    out.append(target)
    return out
