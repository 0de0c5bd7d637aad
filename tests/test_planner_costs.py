"""Edge costs, eq. (1)-(3): the three-point rule against the exact integral of alpha / d^4."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from companion.planner import edge_costs, edge_threat_costs, polyline_threat_cost

L = 1_000.0
coord = st.floats(-50_000.0, 50_000.0)
pts = st.tuples(coord, coord)


def _exact(threat, alpha=1.0, length=L):
    """alpha * integral over the edge (0,0)-(length,0) of d^-4, adaptive quadrature."""
    tx, ty = threat
    brk = [min(max(tx, 0.0), length)]
    val, _ = quad(
        lambda s: 1.0 / ((s - tx) ** 2 + ty**2) ** 2,
        0.0,
        length,
        points=brk,
        limit=400,
        epsabs=0.0,
        epsrel=1e-10,
    )
    return alpha * val


def _three_point(threat, alpha=1.0, length=L):
    return edge_threat_costs([[0.0, 0.0]], [[length, 0.0]], [threat], alpha)[0]


def _rel_error(threat):
    return abs(_three_point(threat) - _exact(threat)) / _exact(threat)


def test_single_edge_single_threat_matches_eq1_by_hand():
    d = [math.hypot(x - 300.0, 400.0) for x in (L / 6, L / 2, 5 * L / 6)]
    expected = 2.0 * L / 3.0 * sum(di**-4 for di in d)
    assert _three_point((300.0, 400.0), alpha=2.0) == pytest.approx(expected, rel=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(pts, pts), min_size=1, max_size=12), st.lists(pts, max_size=8))
def test_vectorised_costs_equal_a_loop_over_edges_and_threats(edges, threats):
    p0 = np.array([e[0] for e in edges])
    p1 = np.array([e[1] for e in edges])
    got = edge_threat_costs(p0, p1, np.array(threats).reshape(-1, 2), 3.0)
    for i, (a, b) in enumerate(edges):
        length = math.dist(a, b)
        total = 0.0
        for t in threats:
            for f in (1 / 6, 1 / 2, 5 / 6):
                x = (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]))
                d2 = (x[0] - t[0]) ** 2 + (x[1] - t[1]) ** 2
                total += math.inf if d2 == 0 else 1.0 / d2**2
        want = 0.0 if length == 0 else 3.0 * length / 3.0 * total
        assert got[i] == pytest.approx(want, rel=1e-9)


def test_large_threat_sets_are_chunked_without_changing_the_result():
    rng = np.random.default_rng(0)
    p0, p1 = rng.uniform(-5e4, 5e4, (300, 2)), rng.uniform(-5e4, 5e4, (300, 2))
    threats = rng.uniform(-5e4, 5e4, (2_500, 2))  # 300 * 3 * 2500 elements > one chunk
    whole = edge_threat_costs(p0, p1, threats, 1.0)
    halves = (
        np.concatenate(
            [
                edge_threat_costs(p0, p1, threats[:1250], 1.0),
                edge_threat_costs(p0, p1, threats[1250:], 1.0),
            ]
        )
        .reshape(2, -1)
        .sum(axis=0)
    )
    assert np.allclose(whole, halves, rtol=1e-12)


@pytest.mark.parametrize("offset", [0.6, 0.8, 1.0, 1.5, 2.0])
@pytest.mark.parametrize("along", [-0.5, -0.25, 0.0, 0.25, 0.5])
def test_near_threat_abreast_of_the_edge_is_within_two_percent(offset, along):
    # The paper: "errors were typically less than two percent for threats most closely
    # situated to an edge". Holds from an offset of 0.6 edge lengths, threat abreast.
    assert _rel_error((L / 2 + along * L, offset * L)) < 0.02


@pytest.mark.parametrize("angle_deg", range(0, 360, 30))
def test_threat_two_edge_lengths_from_every_point_is_within_two_percent(angle_deg):
    a = math.radians(angle_deg)
    # at least 2 L from the whole segment, in any direction (on the edge's line is the worst)
    c = np.array([L / 2, 0.0]) + (L / 2 + 2 * L) * np.array([math.cos(a), math.sin(a)])
    assert _rel_error(tuple(c)) < 0.02


def test_far_threats_are_within_tenths_of_a_percent():
    assert _rel_error((L / 2, 5 * L)) < 0.002
    assert _rel_error((6 * L, 0.0)) < 0.005  # 5 L beyond the end, on the edge's line


def test_threat_on_the_edge_line_one_length_beyond_its_end_is_off_by_more_than_two_percent():
    # Documented limit: the end of the edge is L/6 from the nearest sample point.
    assert _rel_error((2 * L, 0.0)) > 0.02


@pytest.mark.parametrize(("offset", "at_least"), [(0.3, 0.04), (0.1, 0.5)])
def test_three_point_rule_breaks_down_for_threats_closer_than_the_sample_spacing(offset, at_least):
    # Documented limit: at 0.3 L the error is several percent, at 0.1 L more than 50 %.
    worst = max(_rel_error((L / 2 + a * L, offset * L)) for a in (-0.5, 0.0, 0.5))
    assert worst > at_least


def test_no_threat_costs_nothing():
    assert np.array_equal(edge_threat_costs([[0, 0]], [[1, 1]], np.zeros((0, 2)), 5.0), [0.0])


def test_zero_length_edge_costs_nothing_even_on_a_threat():
    assert edge_threat_costs([[1, 1]], [[1, 1]], [[1, 1]], 5.0)[0] == 0.0


def test_sample_point_on_a_threat_costs_infinity():
    assert edge_threat_costs([[0, 0]], [[2, 0]], [[1, 0]], 1.0)[0] == math.inf


def test_polyline_cost_is_the_sum_over_its_segments():
    w = np.array([[0.0, 0.0], [1e3, 0.0], [1e3, 2e3], [-5e2, 2e3]])
    threats = np.array([[500.0, 700.0], [-2e3, 1e3]])
    segs = sum(edge_threat_costs(w[i : i + 1], w[i + 1 : i + 2], threats, 7.0)[0] for i in range(3))
    assert polyline_threat_cost(w, threats, 7.0) == pytest.approx(segs, rel=1e-12)


def test_polyline_with_one_point_costs_nothing():
    assert polyline_threat_cost([[0.0, 0.0]], [[1.0, 1.0]], 1.0) == 0.0


def test_total_cost_weights_length_by_kappa():
    assert edge_costs([10.0], [2.0], 0.25)[0] == pytest.approx(0.25 * 10 + 0.75 * 2)
