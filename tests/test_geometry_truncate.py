"""companion.geometry: the batched radar-circle cut against the one-polyline cut."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.geometry import truncate_all_at_circle, truncate_all_at_circles, truncate_at_circle

coord = st.floats(-3000.0, 3000.0, allow_nan=False)
# coarse coordinates too: legs that touch the circle, zero-length legs, points on the circle
grid = st.sampled_from([-1000.0, -500.0, 0.0, 300.0, 500.0, 1000.0])
polyline = st.lists(st.tuples(st.one_of(coord, grid), st.one_of(coord, grid)), max_size=7)


@settings(max_examples=400, deadline=None)
@given(st.lists(polyline, max_size=8), st.tuples(grid, grid),
       st.sampled_from([0.0, 300.0, 500.0, 1234.5]))
def test_batched_cut_is_the_one_polyline_cut_bit_for_bit(
    lines: list[list[tuple[float, float]]], centre: tuple[float, float], radius: float
) -> None:
    polylines = [np.array(w, dtype=float).reshape(-1, 2) for w in lines]
    c = np.array(centre)
    got = truncate_all_at_circle(polylines, c, radius)
    want = [truncate_at_circle(w, c, radius) for w in polylines]
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape
        assert g.tobytes() == w.tobytes()


def test_batched_cut_returns_copies() -> None:
    w = np.array([[0.0, -2000.0], [0.0, 0.0]])
    out = truncate_all_at_circle([w], np.zeros(2), 0.0)
    assert out[0] is not w and np.array_equal(out[0], w)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(polyline, st.tuples(grid, grid),
                          st.sampled_from([0.0, 300.0, 500.0, 1234.5])), max_size=8))
def test_cut_at_a_circle_per_polyline_is_the_one_polyline_cut_bit_for_bit(
    rows: list[tuple[list[tuple[float, float]], tuple[float, float], float]],
) -> None:
    polylines = [np.array(w, dtype=float).reshape(-1, 2) for w, _, _ in rows]
    centres = np.array([c for _, c, _ in rows], dtype=float).reshape(-1, 2)
    radii = np.array([r for _, _, r in rows], dtype=float)
    got = truncate_all_at_circles(polylines, centres, radii)
    want = [truncate_at_circle(w, c, r) for w, c, r in zip(polylines, centres, radii, strict=True)]
    assert [g.tobytes() for g in got] == [w.tobytes() for w in want]
    assert [g.shape for g in got] == [w.shape for w in want]
