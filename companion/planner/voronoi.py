"""Threat Voronoi graph clipped to the mission region (Beard et al. 2002, Sec. III-A, Fig. 3).

Contract
--------
:func:`build_threat_graph` takes the known threats ``threats_m`` (P, 2) in ENU metres, the
mission region ``region_m = (east_min, east_max, north_min, north_max)`` in metres, the threat
scale ``alpha`` (m^4) and the length weight ``kappa`` (eq. 3), and returns a :class:`ThreatGraph`:
an undirected planar graph whose edges are the Voronoi ridges of the threats (the lines
equidistant from the two closest threats), each costed with eq. (1)-(3). It is built once per
threat set and reused for every start/goal query (:func:`companion.planner.k_best_paths`).

Construction
------------
- The Voronoi generators ("sites") are the distinct threat positions (exact duplicates and
  points closer than ``1e-7`` of the region size are merged); the threat costs use every threat
  as given (two radars at one place count twice, as eq. (1) sums over all threats).
- Ridges come from :class:`scipy.spatial.Voronoi` (retried with qhull's joggle ``QJ`` if qhull
  rejects the input). Finite ridges are cut where they cross the region boundary; rays to
  infinity (``-1`` vertices) end on the region boundary; ridges wholly outside are dropped.
- Degenerate threat sets never reach qhull: 0 or 1 site => one cell, the region rectangle;
  2 or collinear sites => the ridges are the parallel perpendicular bisectors of consecutive
  sites, each cut to a chord of the region.
- Nodes closer than ``1e-7`` of the region size are merged (qhull repeats vertices for
  co-circular threats), so no edge has zero length.
- Cells: the cell of site ``i`` (clipped to the region) has as vertices the end points of its
  clipped ridges plus the region corners that are nearest to ``i``. A query point belongs to the
  cell of its nearest site and is joined to all of that cell's vertices.
- Edges whose eq. (1) cost is infinite (a sample point exactly on a threat) are left out.
- Region-boundary edges (the sides of the rectangle between consecutive boundary nodes and
  corners): ``boundary_edges=None`` (default) adds them only when the clipped Voronoi edges
  alone do not form one connected graph (0 or 1 threat, 3 or more collinear threats, threats
  whose diagram the region cuts apart; 2 threats give one chord, which is connected), so that
  any two points of the region stay connected; ``True`` always adds them, ``False`` never
  (paths may then not exist).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import QhullError, Voronoi, cKDTree

from companion.planner.costs import edge_costs, edge_threat_costs

__all__ = ["Region", "ThreatGraph", "build_threat_graph"]

Region = tuple[float, float, float, float]
"""``(east_min, east_max, north_min, north_max)`` in metres."""

_MERGE_TOL_REL = 1e-7
_COLLINEAR_TOL = 1e-9

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True, eq=False)
class ThreatGraph:
    """Costed threat Voronoi graph of one threat set (read-only arrays).

    Attributes
    ----------
    nodes_m : ndarray, shape (V, 2)
        Node positions, ENU metres, all inside the region (boundary included).
    edges : ndarray of int, shape (E, 2)
        Undirected edges as node index pairs ``(u, w)`` with ``u < w``.
    edge_length_m, edge_threat_cost, edge_cost : ndarray, shape (E,)
        Eq. (2), eq. (1) (m, with alpha in m^4) and eq. (3) per edge.
    threats_m : ndarray, shape (P, 2)
        The threats as given (used for costs).
    sites_m : ndarray, shape (S, 2)
        The distinct threat positions that generate the cells.
    cell_ptr, cell_nodes : ndarray of int
        Cell ``i``'s vertices are ``cell_nodes[cell_ptr[i]:cell_ptr[i + 1]]``; there are
        ``max(S, 1)`` cells (with no threat, one cell: the region).
    region_m : Region
    alpha, kappa : float
    layout : str
        ``"voronoi"``, ``"collinear"`` (2 or collinear sites) or ``"single-cell"`` (0 or 1).
    boundary_edges : bool
        Whether region-boundary edges were added.
    """

    nodes_m: FloatArray
    edges: IntArray
    edge_length_m: FloatArray
    edge_threat_cost: FloatArray
    edge_cost: FloatArray
    threats_m: FloatArray
    sites_m: FloatArray
    cell_ptr: IntArray
    cell_nodes: IntArray
    region_m: Region
    alpha: float
    kappa: float
    layout: str
    boundary_edges: bool
    neighbours: tuple[tuple[int, ...], ...] = field(repr=False)
    """Per node, the adjacent nodes (both directions of every edge)."""
    neighbour_costs: tuple[tuple[float, ...], ...] = field(repr=False)
    """Per node, the eq. (3) cost of the edge to each of ``neighbours[u]``."""
    neighbour_edges: tuple[tuple[int, ...], ...] = field(repr=False)
    """Per node, the index into ``edges`` of the edge to each of ``neighbours[u]``."""
    csr: tuple[IntArray, IntArray, FloatArray] = field(repr=False)
    """``(indptr, indices, data)`` of the symmetric cost matrix (rows = ``neighbours``)."""
    query_memo: dict[bytes, Any] = field(default_factory=dict, repr=False)
    """Per-goal (and per-start) work of :func:`companion.planner.k_best_paths` (its only
    mutable part; at most 64 entries)."""

    @property
    def n_nodes(self) -> int:
        """Number of nodes V."""
        return int(self.nodes_m.shape[0])

    @property
    def n_edges(self) -> int:
        """Number of undirected edges E."""
        return int(self.edges.shape[0])

    def cell_of(self, point_m: ArrayLike) -> int:
        """Index of the cell that contains ``point_m``: the cell of the nearest site."""
        p = np.asarray(point_m, dtype=float).reshape(2)
        if self.sites_m.shape[0] == 0:
            return 0
        d2 = ((self.sites_m - p) ** 2).sum(axis=1)
        return int(np.argmin(d2))

    def cell_vertices(self, cell: int) -> IntArray:
        """Node indices of the vertices of cell ``cell`` (clipped to the region)."""
        return self.cell_nodes[self.cell_ptr[cell] : self.cell_ptr[cell + 1]]


def build_threat_graph(
    threats_m: ArrayLike,
    region_m: Region,
    *,
    alpha: float,
    kappa: float,
    boundary_edges: bool | None = None,
) -> ThreatGraph:
    """Build the costed threat Voronoi graph clipped to the region.

    Parameters
    ----------
    threats_m : array_like, shape (P, 2)
        Known threat positions, ENU metres; P may be 0; duplicates are allowed.
    region_m : tuple of 4 floats
        ``(east_min, east_max, north_min, north_max)``, metres.
    alpha : float
        Threat scale of eq. (1), m^4 (>= 0).
    kappa : float
        Length weight of eq. (3), in [0, 1].
    boundary_edges : bool or None
        Region-boundary edges: None = only if the Voronoi edges are not connected (see the
        module docstring), True = always, False = never.

    Returns
    -------
    ThreatGraph

    Raises
    ------
    ValueError
        Malformed threats, region, alpha or kappa.
    """
    threats = _as_points(threats_m, "threats_m")
    region = _check_region(region_m)
    alpha, kappa = _check_weights(alpha, kappa)
    tol = _MERGE_TOL_REL * max(region[1] - region[0], region[3] - region[2])
    sites = _distinct_sites(threats, tol)
    layout, vertices, ridges = _ridges(sites)
    seg_ids, seg_points, seg_sites = _clip_ridges(vertices, ridges, region)
    corners = np.array(
        [
            [region[0], region[2]],
            [region[1], region[2]],
            [region[1], region[3]],
            [region[0], region[3]],
        ]
    )
    corner_cells = _nearest_site(sites, corners)
    points = np.vstack([seg_points.reshape(-1, 2), corners])
    n_seg = seg_ids.shape[0]
    endpoint_ids = np.arange(2 * n_seg).reshape(n_seg, 2)
    corner_ids = np.arange(2 * n_seg, 2 * n_seg + 4)
    node_of_point, nodes = _merge_points(points, seg_ids, tol, region)
    seg_nodes = node_of_point[endpoint_ids]
    vor_edges = _unique_edges(seg_nodes)
    use_boundary = (
        _needs_boundary(vor_edges, nodes.shape[0])
        if boundary_edges is None
        else bool(boundary_edges)
    )
    edges = vor_edges
    if use_boundary:
        edges = _unique_edges(np.vstack([vor_edges, _boundary_edges(nodes, region, tol)]))
    cell_ptr, cell_nodes = _cells(
        max(sites.shape[0], 1), seg_sites, seg_nodes, corner_cells, node_of_point[corner_ids]
    )
    p0, p1 = nodes[edges[:, 0]], nodes[edges[:, 1]]
    length = np.hypot(*(p1 - p0).T)
    threat = edge_threat_costs(p0, p1, threats, alpha)
    cost = edge_costs(length, threat, kappa)
    usable = np.isfinite(cost)  # a sample point exactly on a threat: the edge is unusable
    edges, length, threat, cost = edges[usable], length[usable], threat[usable], cost[usable]
    nbrs, ncost, neid, csr = _adjacency(nodes.shape[0], edges, cost)
    arrays = [nodes, edges, length, threat, cost, threats, sites, cell_ptr, cell_nodes, *csr]
    for a in arrays:
        a.setflags(write=False)
    return ThreatGraph(
        nodes_m=nodes,
        edges=edges,
        edge_length_m=length,
        edge_threat_cost=threat,
        edge_cost=cost,
        threats_m=threats,
        sites_m=sites,
        cell_ptr=cell_ptr,
        cell_nodes=cell_nodes,
        region_m=region,
        alpha=alpha,
        kappa=kappa,
        layout=layout,
        boundary_edges=use_boundary,
        neighbours=nbrs,
        neighbour_costs=ncost,
        neighbour_edges=neid,
        csr=csr,
    )


# --- validation -------------------------------------------------------------------------------


def _as_points(points: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(points, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (P, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return np.array(arr, dtype=float)


def _check_region(region_m: Region) -> Region:
    try:
        e0, e1, n0, n1 = (float(v) for v in region_m)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"region_m must be (east_min, east_max, north_min, north_max), got {region_m!r}"
        ) from exc
    if not all(np.isfinite([e0, e1, n0, n1])) or not (e0 < e1 and n0 < n1):
        raise ValueError(
            f"region_m needs finite east_min < east_max and north_min < north_max, got {region_m!r}"
        )
    return (e0, e1, n0, n1)


def _check_weights(alpha: float, kappa: float) -> tuple[float, float]:
    alpha, kappa = float(alpha), float(kappa)
    if not (np.isfinite(alpha) and alpha >= 0.0):
        raise ValueError(f"alpha must be a finite number >= 0 (m^4), got {alpha!r}")
    if not (0.0 <= kappa <= 1.0):
        raise ValueError(f"kappa must be in [0, 1], got {kappa!r}")
    return alpha, kappa


# --- ridges ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Ridges:
    """Ridge ``r`` is ``origin[r] + t * direction[r]`` for ``t`` in ``[t_lo[r], t_hi[r]]``."""

    origin: FloatArray  # (R, 2)
    direction: FloatArray  # (R, 2)
    t_lo: FloatArray  # (R,), 0 or -inf
    t_hi: FloatArray  # (R,), 1 or +inf
    vertex: IntArray  # (R, 2): Voronoi vertex at t_lo / t_hi, or -1
    sites: IntArray  # (R, 2): the two sites the ridge separates


def _distinct_sites(threats: FloatArray, tol: float) -> FloatArray:
    if threats.shape[0] == 0:
        return threats
    unique = np.unique(threats, axis=0)
    groups = _cluster(unique, tol)
    _, first = np.unique(groups, return_index=True)
    return unique[np.sort(first)]


def _ridges(sites: FloatArray) -> tuple[str, FloatArray, _Ridges]:
    n = sites.shape[0]
    if n <= 1:
        return "single-cell", np.zeros((0, 2)), _empty_ridges()
    axis, flatness = _principal_axis(sites)
    if n == 2 or flatness <= _COLLINEAR_TOL:
        return "collinear", np.zeros((0, 2)), _collinear_ridges(sites, axis)
    try:
        vor = Voronoi(sites)
    except QhullError:
        vor = Voronoi(sites, qhull_options="Qbb QJ")
    return "voronoi", np.asarray(vor.vertices, dtype=float), _voronoi_ridges(vor, sites)


def _principal_axis(sites: FloatArray) -> tuple[FloatArray, float]:
    """Unit main axis of the sites and the ratio of their extent across it to along it."""
    c = sites - sites.mean(axis=0)
    sxx, syy, sxy = float(c[:, 0] @ c[:, 0]), float(c[:, 1] @ c[:, 1]), float(c[:, 0] @ c[:, 1])
    half_tr, det = 0.5 * (sxx + syy), sxx * syy - sxy * sxy
    big = half_tr + np.sqrt(max(half_tr * half_tr - det, 0.0))
    # Two forms of the major eigenvector; the longer one is the well-conditioned one.
    cands = (np.array([big - syy, sxy]), np.array([sxy, big - sxx]))
    axis = max(cands, key=lambda a: float(np.hypot(*a)))
    norm = float(np.hypot(*axis))
    if not (np.isfinite(norm) and norm > 0.0):  # all sites coincide (or isotropic)
        return np.array([1.0, 0.0]), 0.0 if big == 0 else 1.0
    axis = axis / norm
    # Spread across / along the axis from the residuals (the small eigenvalue itself would
    # lose all its digits to cancellation for nearly collinear sites).
    across = float(np.abs(c @ np.array([-axis[1], axis[0]])).max())
    along = float(np.abs(c @ axis).max())
    return axis, across / along


def _empty_ridges() -> _Ridges:
    z2, z1 = np.zeros((0, 2)), np.zeros(0)
    zi = np.zeros((0, 2), dtype=np.intp)
    return _Ridges(z2, z2, z1, z1, zi, zi)


def _collinear_ridges(sites: FloatArray, axis: FloatArray) -> _Ridges:
    """Perpendicular bisectors of consecutive sites along their common line (full lines)."""
    order = np.argsort(sites @ axis, kind="stable")
    a, b = order[:-1], order[1:]
    r = a.shape[0]
    normal = np.array([-axis[1], axis[0]])
    return _Ridges(
        origin=0.5 * (sites[a] + sites[b]),
        direction=np.tile(normal, (r, 1)),
        t_lo=np.full(r, -np.inf),
        t_hi=np.full(r, np.inf),
        vertex=np.full((r, 2), -1, dtype=np.intp),
        sites=np.stack([a, b], axis=1).astype(np.intp),
    )


def _voronoi_ridges(vor: Voronoi, sites: FloatArray) -> _Ridges:
    rv = np.asarray(vor.ridge_vertices, dtype=np.intp).reshape(-1, 2)
    rp = np.asarray(vor.ridge_points, dtype=np.intp).reshape(-1, 2)
    # qhull's "Qz" point at infinity (index n, added for co-circular input) is no threat.
    real = np.all(rp < sites.shape[0], axis=1)
    rv, rp = rv[real], rp[real]
    # Put the finite vertex first so that a ray is vertex[0] + t * direction, t >= 0.
    swap = rv[:, 0] < 0
    rv[swap] = rv[swap][:, ::-1]
    verts = np.asarray(vor.vertices, dtype=float)
    finite = rv[:, 1] >= 0
    has_origin = rv[:, 0] >= 0
    tangent = sites[rp[:, 1]] - sites[rp[:, 0]]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    midpoint = 0.5 * (sites[rp[:, 0]] + sites[rp[:, 1]])
    # Rays point away from the sites' centroid (as scipy's voronoi_plot_2d draws them).
    outward = np.sign(((midpoint - sites.mean(axis=0)) * normal).sum(axis=1))
    outward[outward == 0] = 1.0
    origin = np.where(has_origin[:, None], verts[np.maximum(rv[:, 0], 0)], midpoint)
    direction = np.where(
        finite[:, None], verts[np.maximum(rv[:, 1], 0)] - origin, outward[:, None] * normal
    )
    t_lo = np.where(has_origin, 0.0, -np.inf)
    t_hi = np.where(finite, 1.0, np.inf)
    vertex = np.where(rv >= 0, rv, -1)
    return _Ridges(origin, direction, t_lo, t_hi, vertex, rp)


def _clip_ridges(
    vertices: FloatArray, ridges: _Ridges, region: Region
) -> tuple[IntArray, FloatArray, IntArray]:
    """Liang-Barsky clip of every ridge to the region, vectorised.

    Returns ``(ids (R', 2), points (R', 2, 2), sites (R', 2))`` of the kept segments, where
    ``ids`` is the Voronoi vertex of an end that was not cut (else -1).
    """
    o, d = ridges.origin, ridges.direction
    lo, hi = ridges.t_lo.copy(), ridges.t_hi.copy()
    reject = np.zeros(o.shape[0], dtype=bool)
    bounds = (
        (-d[:, 0], o[:, 0] - region[0]),
        (d[:, 0], region[1] - o[:, 0]),
        (-d[:, 1], o[:, 1] - region[2]),
        (d[:, 1], region[3] - o[:, 1]),
    )
    for p, q in bounds:
        reject |= (p == 0) & (q < 0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ratio = q / p
        lo = np.where(p < 0, np.maximum(lo, ratio), lo)
        hi = np.where(p > 0, np.minimum(hi, ratio), hi)
    keep = ~reject & (lo <= hi) & np.isfinite(lo) & np.isfinite(hi)
    o, d, lo, hi = o[keep], d[keep], lo[keep], hi[keep]
    ids = ridges.vertex[keep].copy()
    ids[:, 0] = np.where(lo == ridges.t_lo[keep], ids[:, 0], -1)
    ids[:, 1] = np.where(hi == ridges.t_hi[keep], ids[:, 1], -1)
    points = np.stack([o + lo[:, None] * d, o + hi[:, None] * d], axis=1)
    uncut = ids >= 0
    points[uncut] = vertices[ids[uncut]]
    return ids, points, ridges.sites[keep]


# --- nodes, edges, cells --------------------------------------------------------------------


def _cluster(points: FloatArray, tol: float) -> IntArray:
    """Label of each point's cluster of points closer than ``tol`` (transitively)."""
    n = points.shape[0]
    if n < 2:
        return np.zeros(n, dtype=np.intp)
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    if pairs.shape[0] == 0:
        return np.arange(n, dtype=np.intp)
    adj = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return np.asarray(connected_components(adj, directed=False)[1], dtype=np.intp)


def _merge_points(
    points: FloatArray, seg_ids: IntArray, tol: float, region: Region
) -> tuple[IntArray, FloatArray]:
    """Merge coincident points (and ends that share a Voronoi vertex) into nodes.

    Returns the node index of each point and the node positions, snapped into the region.
    """
    n_ends = seg_ids.size
    labels = np.arange(points.shape[0], dtype=np.intp)
    # Ends that are the same Voronoi vertex get one label before the distance merge.
    flat = seg_ids.reshape(-1)
    named = flat >= 0
    if np.any(named):
        _, first, inverse = np.unique(flat[named], return_index=True, return_inverse=True)
        labels[:n_ends][named] = np.flatnonzero(named)[first][inverse]
    _, rep_first, compact = np.unique(labels, return_index=True, return_inverse=True)
    reps = points[rep_first]
    groups = _cluster(reps, tol)
    _, g_first, g_inv = np.unique(groups, return_index=True, return_inverse=True)
    nodes = reps[g_first]
    nodes = np.clip(nodes, [region[0], region[2]], [region[1], region[3]])
    for axis, lo_hi in ((0, region[:2]), (1, region[2:])):
        for side in lo_hi:
            nodes[np.abs(nodes[:, axis] - side) <= tol, axis] = side
    return g_inv[compact].astype(np.intp), nodes


def _unique_edges(pairs: IntArray) -> IntArray:
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    if pairs.shape[0] == 0:
        return np.zeros((0, 2), dtype=np.intp)
    return np.unique(pairs, axis=0)


def _needs_boundary(edges: IntArray, n_nodes: int) -> bool:
    if edges.shape[0] == 0:
        return True
    used = np.unique(edges)
    remap = np.searchsorted(used, edges)
    m = used.shape[0]
    adj = coo_matrix((np.ones(edges.shape[0]), (remap[:, 0], remap[:, 1])), shape=(m, m))
    return int(connected_components(adj, directed=False)[0]) != 1


def _boundary_edges(nodes: FloatArray, region: Region, tol: float) -> IntArray:
    out = []
    for axis, along in ((1, 0), (0, 1)):
        for side in (region[2 * axis], region[2 * axis + 1]):
            on = np.flatnonzero(np.abs(nodes[:, axis] - side) <= tol)
            on = on[np.argsort(nodes[on, along], kind="stable")]
            out.append(np.stack([on[:-1], on[1:]], axis=1))
    return np.vstack(out)


def _nearest_site(sites: FloatArray, points: FloatArray) -> IntArray:
    if sites.shape[0] == 0:
        return np.zeros(points.shape[0], dtype=np.intp)
    d2 = ((points[:, None, :] - sites[None, :, :]) ** 2).sum(axis=2)
    return np.argmin(d2, axis=1).astype(np.intp)


def _cells(
    n_cells: int,
    seg_sites: IntArray,
    seg_nodes: IntArray,
    corner_cells: IntArray,
    corner_nodes: IntArray,
) -> tuple[IntArray, IntArray]:
    cell = np.concatenate(
        [seg_sites[:, 0], seg_sites[:, 0], seg_sites[:, 1], seg_sites[:, 1], corner_cells]
    )
    node = np.concatenate(
        [seg_nodes[:, 0], seg_nodes[:, 1], seg_nodes[:, 0], seg_nodes[:, 1], corner_nodes]
    )
    pairs = np.unique(np.stack([cell, node], axis=1), axis=0)
    counts = np.bincount(pairs[:, 0], minlength=n_cells)
    ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.intp)
    return ptr, pairs[:, 1].astype(np.intp)


def _adjacency(
    n_nodes: int, edges: IntArray, cost: FloatArray
) -> tuple[
    tuple[tuple[int, ...], ...],
    tuple[tuple[float, ...], ...],
    tuple[tuple[int, ...], ...],
    tuple[IntArray, IntArray, FloatArray],
]:
    """Adjacency lists (neighbours, costs, edge ids) and the symmetric CSR arrays."""
    e = edges.shape[0]
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    eid = np.concatenate([np.arange(e), np.arange(e)])
    order = np.argsort(src, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=n_nodes))]).astype(np.intp)
    indices = dst[order].astype(np.intp)
    data = np.concatenate([cost, cost])[order]
    ptr = indptr.tolist()
    dst_l, cost_l, eid_l = indices.tolist(), data.tolist(), eid[order].tolist()
    spans = list(zip(ptr[:-1], ptr[1:], strict=True))
    return (
        tuple(tuple(dst_l[a:b]) for a, b in spans),
        tuple(tuple(cost_l[a:b]) for a, b in spans),
        tuple(tuple(eid_l[a:b]) for a, b in spans),
        (indptr, indices, data),
    )
