"""The arrival on a radar boundary: its time interpolated between two telemetry samples."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.geometry import circle_entry_time


@settings(max_examples=100, deadline=None)
@given(st.floats(0.05, 3.0), st.floats(0.01, 1.0), st.floats(-math.pi, math.pi),
       st.floats(50.0, 200.0), st.floats(-0.9, 0.9))
def test_the_crossing_of_a_straight_constant_speed_flight_is_exact_between_far_samples(
    gap_s: float, where: float, course: float, speed: float, offset: float
) -> None:
    r = 5000.0
    # a chord of the circle at `offset` radii from its centre, entered at t = 100 s
    half = r * math.sqrt(1.0 - offset * offset)
    u = (math.cos(course), math.sin(course))
    n = (-u[1], u[0])
    entry = (offset * r * n[0] - half * u[0], offset * r * n[1] - half * u[1])
    v = (speed * u[0], speed * u[1])

    def at(t: float) -> tuple[float, float]:
        return entry[0] + v[0] * (t - 100.0), entry[1] + v[1] * (t - 100.0)

    t0 = 100.0 - where * gap_s
    t1 = t0 + gap_s
    assert math.hypot(*at(t0)) > r >= math.hypot(*at(t1))
    got = circle_entry_time(t0, at(t0), v, t1, at(t1), v, (0.0, 0.0), r)
    assert got == pytest.approx(100.0, abs=1e-9)


def test_the_crossing_on_a_turn_is_within_a_millisecond_at_a_few_samples_per_second() -> None:
    # 150 m/s on a 12 deg/s turn (the case study's vehicles), samples 0.4 s apart (2.5 Hz)
    speed, w = 150.0, math.radians(12.0)
    rt = speed / w

    def pos(t: float) -> tuple[float, float]:
        return rt * math.sin(w * t), rt * (1.0 - math.cos(w * t))

    def vel(t: float) -> tuple[float, float]:
        return speed * math.cos(w * t), speed * math.sin(w * t)

    # a 3 km radar circle the vehicle enters at t = 10 s, heading for its centre
    r = 3000.0
    centre = (pos(10.0)[0] + r * math.cos(w * 10.0), pos(10.0)[1] + r * math.sin(w * 10.0))
    lo, hi = 9.5, 10.5  # the exact entry, by bisection on the arc itself
    assert math.dist(pos(lo), centre) > r > math.dist(pos(hi), centre)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if math.dist(pos(mid), centre) > r else (lo, mid)
    exact = hi
    assert exact == pytest.approx(10.0, abs=1e-9)
    t0 = exact - 0.13
    t1 = t0 + 0.4
    got = circle_entry_time(t0, pos(t0), vel(t0), t1, pos(t1), vel(t1), centre, r)
    assert got == pytest.approx(exact, abs=1e-3)


def test_a_first_sample_already_inside_is_the_second_samples_time() -> None:
    assert circle_entry_time(0.0, (0.0, 0.0), (1.0, 0.0), 1.0, (1.0, 0.0), (1.0, 0.0),
                             (0.0, 0.0), 10.0) == 1.0
