"""k-best loopless paths: the same costs as networkx's Yen, in order, loopless, right ends."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from companion.planner import (
    build_threat_graph,
    k_best_paths,
    k_shortest_simple_paths,
    polyline_threat_cost,
    prepare_goals,
    query_graph,
)

REGION = (0.0, 60_000.0, 0.0, 60_000.0)
ALPHA = 6.25e14
KAPPA = 0.25
coord = st.floats(500.0, 59_500.0)
point = st.tuples(coord, coord)


def _nx_costs(n_nodes, edges, weights, source, target, k):
    g = nx.Graph()
    g.add_nodes_from(range(n_nodes))
    for (u, w), c in zip(np.asarray(edges).tolist(), np.asarray(weights).tolist(), strict=True):
        if u != w:
            g.add_edge(u, w, weight=c)
    try:
        paths = list(itertools.islice(nx.shortest_simple_paths(g, source, target, "weight"), k))
    except nx.NetworkXNoPath:
        return []
    return [sum(g[a][b]["weight"] for a, b in itertools.pairwise(p)) for p in paths]


@st.composite
def random_graphs(draw):
    n = draw(st.integers(2, 14))
    pairs = list(itertools.combinations(range(n), 2))
    chosen = draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=40, unique=True))
    weights = draw(
        st.lists(
            st.one_of(st.just(0.0), st.integers(1, 5).map(float), st.floats(0.01, 100.0)),
            min_size=len(chosen),
            max_size=len(chosen),
        )
    )
    source, target = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
    return n, np.array(chosen), np.array(weights), source, target, draw(st.integers(1, 40))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_graphs())
def test_costs_equal_networkx_yen_on_random_graphs(case):
    n, edges, weights, s, t, k = case
    if s == t:
        return  # networkx yields [s]; covered by its own test
    mine = [c for c, _ in k_shortest_simple_paths(n, edges, weights, s, t, k)]
    ref = _nx_costs(n, edges, weights, s, t, k)
    assert len(mine) == len(ref)
    assert np.allclose(mine, ref, rtol=1e-9, atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(random_graphs())
def test_paths_are_loopless_and_run_from_source_to_target(case):
    n, edges, weights, s, t, k = case
    for cost, path in k_shortest_simple_paths(n, edges, weights, s, t, k):
        assert path[0] == s and path[-1] == t
        assert len(set(path)) == len(path)
        w = {frozenset(map(int, e)): float(c) for e, c in zip(edges, weights, strict=True)}
        assert cost == pytest.approx(sum(w[frozenset(e)] for e in itertools.pairwise(path)))


@settings(max_examples=150, deadline=None)
@given(random_graphs())
def test_paths_are_distinct_and_costs_never_decrease(case):
    n, edges, weights, s, t, k = case
    found = k_shortest_simple_paths(n, edges, weights, s, t, k)
    costs = [c for c, _ in found]
    assert all(b >= a - 1e-12 for a, b in itertools.pairwise(costs))
    assert len({tuple(p) for _, p in found}) == len(found)


def test_fewer_paths_than_asked_when_the_graph_has_fewer():
    found = k_shortest_simple_paths(3, [[0, 1], [1, 2], [0, 2]], [1.0, 1.0, 3.0], 0, 2, 10)
    assert found == [(2.0, [0, 1, 2]), (3.0, [0, 2])]


def test_unreachable_target_gives_no_path():
    assert k_shortest_simple_paths(4, [[0, 1], [2, 3]], [1.0, 1.0], 0, 3, 5) == []


def test_source_equal_to_target_is_the_one_node_path():
    assert k_shortest_simple_paths(2, [[0, 1]], [1.0], 1, 1, 5) == [(0.0, [1])]


def test_negative_weights_are_rejected():
    with pytest.raises(ValueError, match="weights"):
        k_shortest_simple_paths(2, [[0, 1]], [-1.0], 0, 1, 1)


# --- on threat graphs ---------------------------------------------------------------------


def _threat_graph(threats, **kw):
    return build_threat_graph(
        np.asarray(threats, dtype=float).reshape(-1, 2), REGION, alpha=ALPHA, kappa=KAPPA, **kw
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(point, max_size=40), point, point, st.integers(1, 25))
def test_costs_equal_networkx_yen_on_random_threat_layouts(threats, start, goal, k):
    assume(start != goal)  # k_best_paths then returns the point itself
    g = _threat_graph(threats)
    q = query_graph(g, start, goal)
    ref = _nx_costs(q.nodes_m.shape[0], q.edges, q.edge_cost, q.start, q.goal, k)
    mine = [p.cost for p in k_best_paths(g, start, goal, k)]
    assert len(mine) == len(ref)
    assert np.allclose(mine, ref, rtol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.lists(point, max_size=40), point, point)
def test_candidates_start_at_start_end_at_goal_and_never_revisit_a_point(threats, start, goal):
    assume(start != goal)
    g = _threat_graph(threats)
    for p in k_best_paths(g, start, goal, 12):
        assert np.array_equal(p.waypoints_m[0], start)
        assert np.array_equal(p.waypoints_m[-1], goal)
        assert np.unique(p.waypoints_m, axis=0).shape[0] == p.waypoints_m.shape[0]


@settings(max_examples=40, deadline=None)
@given(st.lists(point, min_size=1, max_size=40), point, point)
def test_candidate_figures_are_those_of_its_waypoints(threats, start, goal):
    g = _threat_graph(threats)
    for p in k_best_paths(g, start, goal, 8):
        seg = np.hypot(*np.diff(p.waypoints_m, axis=0).T).sum()
        assert p.length_m == pytest.approx(seg, rel=1e-9)
        threat = polyline_threat_cost(p.waypoints_m, g.threats_m, ALPHA)
        assert p.threat_cost == pytest.approx(threat, rel=1e-9)
        assert p.cost == pytest.approx(KAPPA * p.length_m + (1 - KAPPA) * p.threat_cost)


def test_no_threats_gives_the_straight_line_first():
    g = _threat_graph([])
    best = k_best_paths(g, (1e3, 2e3), (50e3, 40e3), 5)[0]
    assert best.waypoints_m.shape == (2, 2)
    assert best.length_m == pytest.approx(np.hypot(49e3, 38e3))


def test_paths_avoid_a_wall_of_threats_through_the_gap():
    wall = [(30e3, n) for n in np.arange(0.0, 60e3 + 1, 3e3) if not 27e3 < n < 36e3]
    g = _threat_graph(wall + [(10e3, 30e3), (50e3, 30e3)])
    best = k_best_paths(g, (5e3, 5e3), (55e3, 5e3), 1)[0]
    crossing = best.waypoints_m[np.argmin(np.abs(best.waypoints_m[:, 0] - 30e3))]
    assert 27e3 < crossing[1] < 36e3


def test_start_on_a_graph_node_is_not_repeated():
    g = _threat_graph([(20e3, 20e3), (40e3, 20e3), (30e3, 40e3)])
    node = g.nodes_m[int(np.argmax(np.bincount(g.edges.reshape(-1))))]
    for p in k_best_paths(g, node, (55e3, 55e3), 6):
        assert not np.array_equal(p.waypoints_m[0], p.waypoints_m[1])


def test_start_on_a_graph_node_never_comes_back_to_it():
    g = _threat_graph([(20e3, 20e3), (40e3, 20e3), (30e3, 40e3), (10e3, 45e3)])
    node = g.nodes_m[int(np.argmax(np.bincount(g.edges.reshape(-1))))]
    for p in k_best_paths(g, node, (55e3, 55e3), 20):
        assert np.unique(p.waypoints_m, axis=0).shape[0] == p.waypoints_m.shape[0]


def test_start_equal_to_goal_is_one_zero_length_path():
    (p,) = k_best_paths(_threat_graph([(1e3, 1e3)]), (5e3, 5e3), (5e3, 5e3), 4)
    assert p.length_m == 0.0 and p.cost == 0.0
    assert np.array_equal(p.waypoints_m, [[5e3, 5e3], [5e3, 5e3]])


def test_k_zero_gives_nothing():
    assert k_best_paths(_threat_graph([(1e3, 1e3)]), (0.0, 0.0), (5e3, 5e3), 0) == []


def test_one_graph_answers_many_queries_like_fresh_graphs():
    rng = np.random.default_rng(2)
    threats = rng.uniform(0, 60e3, (36, 2))
    shared = _threat_graph(threats)
    goals = [rng.uniform(0, 60e3, 2) for _ in range(3)]
    queries = [(rng.uniform(0, 60e3, 2), goals[i % 3]) for i in range(9)]  # goals repeat
    first = [[p.cost for p in k_best_paths(shared, s, t, 10)] for s, t in queries]
    again = [[p.cost for p in k_best_paths(_threat_graph(threats), s, t, 10)] for s, t in queries]
    assert first == again


def test_per_goal_memo_stays_bounded():
    g = _threat_graph([(20e3, 20e3), (40e3, 20e3), (30e3, 40e3)])
    for i in range(100):
        k_best_paths(g, (5e3, 5e3), (1e3 + 500.0 * i, 55e3), 1)
    assert len(g.query_memo) <= 64


def test_bad_point_is_rejected():
    with pytest.raises(ValueError, match="start_m"):
        k_best_paths(_threat_graph([]), (np.nan, 0.0), (1.0, 1.0), 3)


def test_start_outside_the_region_still_gets_paths_from_its_cell():
    g = _threat_graph([(20e3, 20e3), (40e3, 20e3), (30e3, 40e3)])
    paths = k_best_paths(g, (-5e3, 30e3), (55e3, 55e3), 3)
    assert paths and np.array_equal(paths[0].waypoints_m[0], (-5e3, 30e3))


def test_goal_exactly_on_a_region_corner_off_the_graph_is_still_reached():
    g = _threat_graph([(20e3, 30e3), (40e3, 30e3)])  # one bisector, corners only joined
    corner = (REGION[1], REGION[2])
    paths = k_best_paths(g, (5e3, 50e3), corner, 4)
    assert paths and np.array_equal(paths[0].waypoints_m[-1], corner)
    q = query_graph(g, (5e3, 50e3), corner)
    ref = _nx_costs(q.nodes_m.shape[0], q.edges, q.edge_cost, q.start, q.goal, 4)
    assert np.allclose([p.cost for p in paths], ref)


@settings(max_examples=40, deadline=None)
@given(st.lists(point, min_size=2, max_size=30), st.integers(0, 10_000), point, st.booleans())
def test_costs_equal_networkx_when_an_end_sits_exactly_on_a_node(threats, pick, other, at_goal):
    g = _threat_graph(threats)
    node = tuple(g.nodes_m[pick % g.n_nodes])
    start, goal = (other, node) if at_goal else (node, other)
    assume(start != goal)
    q = query_graph(g, start, goal)
    ref = _nx_costs(q.nodes_m.shape[0], q.edges, q.edge_cost, q.start, q.goal, 12)
    found = k_best_paths(g, start, goal, 12)
    assert np.allclose([p.cost for p in found], ref, rtol=1e-9)
    for p in found:
        assert np.unique(p.waypoints_m, axis=0).shape[0] == p.waypoints_m.shape[0]


@settings(max_examples=40, deadline=None)
@given(st.lists(point, min_size=1, max_size=30, unique=True),
       st.lists(point, min_size=2, max_size=12, unique=True), point)
def test_goals_prepared_at_once_give_the_paths_of_goals_queried_one_by_one(
    threats, goals, start
):
    """prepare_goals (one eq. (1) call, one Dijkstra over every goal) memoises what each
    goal's first query would: the same paths, bit for bit."""
    at_once, one_by_one = _threat_graph(threats), _threat_graph(threats)
    prepare_goals(at_once, goals)
    assert len(at_once.query_memo) == len(goals)
    for goal in goals:
        got = k_best_paths(at_once, start, goal, 4)
        want = k_best_paths(one_by_one, start, goal, 4)
        assert [p.waypoints_m.tobytes() for p in got] == [p.waypoints_m.tobytes() for p in want]
        assert [(p.length_m, p.threat_cost, p.cost) for p in got] == [
            (p.length_m, p.threat_cost, p.cost) for p in want
        ]
