"""Threat Voronoi graph: clipping, cells, start/goal joins, degenerate threat sets."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import Voronoi

from companion.planner import build_threat_graph, k_best_paths, query_graph

REGION = (-30_000.0, 30_000.0, -20_000.0, 25_000.0)
ALPHA = 6.25e14
KAPPA = 0.25
TOL = 1e-6 * 60_000.0

coord_e = st.floats(REGION[0] + 1.0, REGION[1] - 1.0)
coord_n = st.floats(REGION[2] + 1.0, REGION[3] - 1.0)
point = st.tuples(coord_e, coord_n)
threat_sets = st.lists(point, min_size=0, max_size=25)


def _graph(threats, **kw):
    return build_threat_graph(
        np.asarray(threats, dtype=float).reshape(-1, 2), REGION, alpha=ALPHA, kappa=KAPPA, **kw
    )


def _inside(points, tol=1e-9):
    p = np.asarray(points)
    return (
        (p[:, 0] >= REGION[0] - tol)
        & (p[:, 0] <= REGION[1] + tol)
        & (p[:, 1] >= REGION[2] - tol)
        & (p[:, 1] <= REGION[3] + tol)
    )


def _on_boundary(p, tol=TOL):
    return (
        np.isclose(p[0], REGION[0], atol=tol)
        or np.isclose(p[0], REGION[1], atol=tol)
        or np.isclose(p[1], REGION[2], atol=tol)
        or np.isclose(p[1], REGION[3], atol=tol)
    )


def _clipped_cell(sites, i):
    """Vertices of site i's Voronoi cell in the region by half-plane clipping (independent)."""
    poly = [
        np.array([REGION[0], REGION[2]]),
        np.array([REGION[1], REGION[2]]),
        np.array([REGION[1], REGION[3]]),
        np.array([REGION[0], REGION[3]]),
    ]
    for j in range(len(sites)):
        if j == i:
            continue
        a = sites[j] - sites[i]
        b = 0.5 * (sites[j] @ sites[j] - sites[i] @ sites[i])  # keep a.x <= b
        out = []
        for k, p in enumerate(poly):
            q = poly[(k + 1) % len(poly)]
            fp, fq = a @ p - b, a @ q - b
            if fp <= 0:
                out.append(p)
            if fp * fq < 0:
                out.append(p + (q - p) * fp / (fp - fq))
        poly = out
    return np.array(poly)


def _same_point_sets(a, b, tol):
    a, b = np.asarray(a).reshape(-1, 2), np.asarray(b).reshape(-1, 2)
    da = np.min(np.linalg.norm(a[:, None] - b[None], axis=2), axis=1)
    db = np.min(np.linalg.norm(b[:, None] - a[None], axis=2), axis=1)
    return bool(np.all(da <= tol) and np.all(db <= tol))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(threat_sets)
def test_every_node_lies_in_the_region(threats):
    g = _graph(threats)
    assert np.all(_inside(g.nodes_m))


@settings(max_examples=60, deadline=None)
@given(st.lists(point, min_size=3, max_size=25, unique=True))
def test_voronoi_edges_are_equidistant_from_their_two_nearest_threats(threats):
    g = _graph(threats, boundary_edges=False)
    sites = g.sites_m
    mid = 0.5 * (g.nodes_m[g.edges[:, 0]] + g.nodes_m[g.edges[:, 1]])
    d = np.sort(np.linalg.norm(mid[:, None] - sites[None], axis=2), axis=1)
    if sites.shape[0] >= 2:
        assert np.allclose(d[:, 0], d[:, 1], rtol=1e-6, atol=1e-3)


def test_no_edge_has_zero_length():
    grid = [(e, n) for e in (-20e3, -10e3, 0.0, 10e3) for n in (-10e3, 0.0, 10e3)]  # co-circular
    g = _graph(grid)
    assert g.edge_length_m.min() > 1.0


def test_voronoi_vertices_inside_the_region_are_graph_nodes():
    rng = np.random.default_rng(3)
    threats = rng.uniform([REGION[0], REGION[2]], [REGION[1], REGION[3]], (30, 2))
    g = _graph(threats)
    inside = Voronoi(threats).vertices[_inside(Voronoi(threats).vertices)]
    dist = np.min(np.linalg.norm(inside[:, None] - g.nodes_m[None], axis=2), axis=1)
    assert inside.shape[0] > 0 and np.all(dist < TOL)


def test_rays_to_infinity_end_on_the_region_boundary():
    g = _graph([(-5e3, -5e3), (5e3, -5e3), (0.0, 5e3)], boundary_edges=False)
    degree = np.bincount(g.edges.reshape(-1), minlength=g.n_nodes)
    ends = g.nodes_m[degree == 1]
    assert ends.shape[0] == 3
    assert all(_on_boundary(p) for p in ends)


def test_ridge_leaving_the_region_is_cut_on_the_boundary():
    # The circumcentre of this obtuse triangle lies south of the region: the finite ridge
    # between the two southern sites' cells is cut where it crosses north_min.
    threats = np.array([[-20e3, -19e3], [20e3, -19e3], [0.0, -17e3]])
    vertex = Voronoi(threats).vertices[0]
    assert vertex[1] < REGION[2]
    g = _graph(threats, boundary_edges=False)
    on_south = g.nodes_m[np.isclose(g.nodes_m[:, 1], REGION[2])]
    # both ridges from the outside vertex towards the north enter through the south side
    assert on_south.shape[0] >= 2
    assert np.all(_inside(g.nodes_m))


@settings(max_examples=40, deadline=None)
@given(st.lists(point, min_size=1, max_size=15, unique=True), point)
def test_start_is_joined_to_the_vertices_of_its_clipped_cell(threats, start):
    g = _graph(threats)
    q = query_graph(g, start, (0.0, 0.0))
    joined = q.edges[q.edges[:, 0] == q.start, 1]
    joined = joined[joined != q.goal]
    sites = g.sites_m
    i = int(np.argmin(np.linalg.norm(sites - np.asarray(start), axis=1)))
    cell = _clipped_cell(sites, i)
    assert _same_point_sets(q.nodes_m[joined], cell, tol=1e-3)


def test_goal_in_the_start_cell_is_joined_directly():
    g = _graph([(0.0, 0.0), (10e3, 0.0), (0.0, 10e3)])
    q = query_graph(g, (-10e3, -10e3), (-12e3, -5e3))
    assert np.any((q.edges[:, 0] == q.start) & (q.edges[:, 1] == q.goal))


def test_goal_in_another_cell_is_not_joined_directly():
    g = _graph([(0.0, 0.0), (10e3, 0.0), (0.0, 10e3)])
    q = query_graph(g, (-10e3, -10e3), (15e3, 15e3))
    assert not np.any((q.edges[:, 0] == q.start) & (q.edges[:, 1] == q.goal))


@pytest.mark.parametrize(
    ("threats", "layout"),
    [
        ([], "single-cell"),
        ([(1e3, 2e3)], "single-cell"),
        ([(1e3, 2e3)] * 4, "single-cell"),
        ([(-5e3, 0.0), (5e3, 0.0)], "collinear"),
        ([(-10e3, -10e3), (0.0, 0.0), (10e3, 10e3), (20e3, 20e3)], "collinear"),
        ([(0.0, -10e3), (0.0, 0.0), (0.0, 10e3)], "collinear"),
        ([(-10e3, 0.0), (0.0, 1e-9), (10e3, 0.0)], "collinear"),
        ([(-5e3, 0.0), (5e3, 0.0), (5e3, 0.0), (0.0, 5e3)], "voronoi"),
    ],
)
def test_degenerate_threat_sets_still_connect_any_two_points(threats, layout):
    g = _graph(threats)
    assert g.layout == layout
    paths = k_best_paths(g, (-25e3, -15e3), (25e3, 20e3), 3)
    assert len(paths) >= 1
    assert np.allclose(paths[0].waypoints_m[[0, -1]], [(-25e3, -15e3), (25e3, 20e3)])


def test_duplicate_threats_give_the_same_graph_but_count_twice_in_costs():
    single = _graph([(-5e3, 0.0), (5e3, 0.0), (0.0, 8e3)])
    double = _graph([(-5e3, 0.0), (5e3, 0.0), (0.0, 8e3), (0.0, 8e3)])
    assert np.allclose(single.nodes_m, double.nodes_m)
    assert np.array_equal(single.edges, double.edges)
    assert np.all(double.edge_threat_cost > single.edge_threat_cost)


def test_two_threats_split_the_region_by_their_bisector():
    g = _graph([(-5e3, 0.0), (5e3, 0.0)], boundary_edges=False)
    assert g.n_edges == 1
    ends = g.nodes_m[g.edges[0]]
    assert np.allclose(ends[:, 0], 0.0)
    assert np.allclose(sorted(ends[:, 1]), [REGION[2], REGION[3]])


def test_threats_outside_the_region_still_shape_the_cells():
    g = _graph([(-50e3, 0.0), (50e3, 0.0), (0.0, 60e3)], boundary_edges=False)
    assert g.n_edges >= 1
    assert np.all(_inside(g.nodes_m))


def test_boundary_edges_follow_the_region_sides_when_requested():
    g = _graph([(-5e3, -5e3), (5e3, -5e3), (0.0, 5e3)], boundary_edges=True)
    assert g.boundary_edges
    a, b = g.nodes_m[g.edges[:, 0]], g.nodes_m[g.edges[:, 1]]
    along_side = (np.isclose(a[:, 0], b[:, 0]) & np.array([_on_boundary(p) for p in a])) | (
        np.isclose(a[:, 1], b[:, 1]) & np.array([_on_boundary(p) for p in a])
    )
    assert along_side.sum() == 4 + 3  # 4 corners + 3 ray ends split the perimeter in 7


def test_connected_voronoi_edges_get_no_boundary_edges_by_default():
    rng = np.random.default_rng(5)
    g = _graph(rng.uniform([REGION[0], REGION[2]], [REGION[1], REGION[3]], (36, 2)))
    assert g.layout == "voronoi"
    assert not g.boundary_edges


def test_edge_cost_is_eq3_of_length_and_threat():
    g = _graph([(-5e3, -5e3), (5e3, -5e3), (0.0, 5e3)])
    assert np.allclose(g.edge_cost, KAPPA * g.edge_length_m + (1 - KAPPA) * g.edge_threat_cost)


def test_graph_arrays_are_read_only():
    g = _graph([(-5e3, -5e3), (5e3, -5e3), (0.0, 5e3)])
    with pytest.raises(ValueError):
        g.nodes_m[0, 0] = 1.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"region_m": (1.0, 0.0, 0.0, 1.0)}, "east_min < east_max"),
        ({"region_m": (0.0, 1.0)}, "region_m"),
        ({"kappa": 1.5}, "kappa"),
        ({"alpha": -1.0}, "alpha"),
        ({"threats_m": [[0.0, 0.0, 0.0]]}, "threats_m"),
        ({"threats_m": [[np.nan, 0.0]]}, "threats_m"),
    ],
)
def test_bad_input_is_rejected_with_a_clear_message(kwargs, message):
    args = {"threats_m": [[0.0, 0.0]], "region_m": REGION, "alpha": ALPHA, "kappa": KAPPA}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        build_threat_graph(
            args["threats_m"], args["region_m"], alpha=args["alpha"], kappa=args["kappa"]
        )


def test_sites_collinear_up_to_rounding_use_the_collinear_layout():
    t = np.linspace(-1.0, 1.0, 10)[:, None]
    line = t * np.array([0.8, 0.6]) * 1e4 + np.array([-2e3, 4e3])  # rounding makes it not exact
    g = _graph(line)
    assert g.layout == "collinear"
    assert g.n_edges >= 9
