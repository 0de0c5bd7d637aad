"""sim/threat_sensor.py: segment entry into a detection circle, once per pop-up, rate-free."""

from __future__ import annotations

import doctest
import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import sim.threat_sensor
from sim.threat_sensor import PopupSensor, segment_entry

PROPS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
coord = st.floats(-5000.0, 5000.0, allow_nan=False)
points = st.tuples(coord, coord)
radii = st.floats(10.0, 3000.0)


def _distance_to_segment(p0: tuple, p1: tuple, c: tuple) -> float:
    a, b, q = np.asarray(p0), np.asarray(p1), np.asarray(c)
    ab = b - a
    den = float(ab @ ab)
    u = 0.0 if den == 0.0 else float(np.clip((q - a) @ ab / den, 0.0, 1.0))
    return float(np.hypot(*(a + u * ab - q)))


def _at(p0: tuple, p1: tuple, u: float) -> tuple[float, float]:
    return (p0[0] + u * (p1[0] - p0[0]), p0[1] + u * (p1[1] - p0[1]))


def test_the_module_examples_run() -> None:
    assert doctest.testmod(sim.threat_sensor).failed == 0


@PROPS
@given(points, points, points, radii)
def test_segment_entry_is_found_iff_the_segment_comes_within_the_radius(p0, p1, c, r) -> None:
    d = _distance_to_segment(p0, p1, c)
    assume(abs(d - r) > 1e-6 * max(1.0, r))  # away from tangency, where rounding decides
    assert (segment_entry(p0, p1, c, r) is not None) == (d <= r)


@PROPS
@given(points, points, points, radii)
def test_segment_entry_is_on_the_circle_and_nothing_before_it_is_inside(p0, p1, c, r) -> None:
    u = segment_entry(p0, p1, c, r)
    assume(u is not None)
    assert u is not None and 0.0 <= u <= 1.0
    e = _at(p0, p1, u)
    if u == 0.0:
        assert math.dist(p0, c) <= r
    else:
        assert math.isclose(math.dist(e, c), r, rel_tol=1e-6, abs_tol=1e-6)
        for k in range(1, 20):  # points strictly before the entry are outside
            assert math.dist(_at(p0, p1, u * k / 20.0), c) > r * (1.0 - 1e-9)


@PROPS
@given(
    st.lists(points, min_size=2, max_size=12),
    st.integers(1, 8),
    st.tuples(st.floats(-3000.0, 3000.0), st.floats(-3000.0, 3000.0)),
    radii,
)
def test_detection_time_and_place_do_not_depend_on_the_sample_rate(track, split, c, r) -> None:
    """The same polyline sampled once per vertex or ``split`` times per leg: same detection."""
    times = [10.0 * i for i in range(len(track))]
    fine_t, fine_p = [times[0]], [track[0]]
    for i in range(1, len(track)):
        for k in range(1, split + 1):
            fine_t.append(times[i - 1] + (times[i] - times[i - 1]) * k / split)
            fine_p.append(_at(track[i - 1], track[i], k / split))

    def first(ts: list[float], ps: list[tuple]) -> tuple | None:
        sensor = PopupSensor([("P", c, r, 100.0)])
        for t, p in zip(ts, ps, strict=True):
            for d in sensor.observe("u1", t, *p):
                return d.t_s, d.vehicle_m
        return None

    coarse, fine = first(times, track), first(fine_t, fine_p)
    # tangent legs may be decided either way by rounding; otherwise the answers agree
    legs = zip(track, track[1:], strict=False)
    assume(all(abs(_distance_to_segment(a, b, c) - r) > 1e-6 * r for a, b in legs))
    assert (coarse is None) == (fine is None)
    if coarse is not None and fine is not None:
        assert math.isclose(coarse[0], fine[0], rel_tol=0.0, abs_tol=1e-6)
        assert math.dist(coarse[1], fine[1]) < 1e-6 * max(1.0, r)


def test_a_vehicle_crossing_the_circle_between_two_samples_is_detected_at_its_entry() -> None:
    sensor = PopupSensor([("P1", (0.0, 0.0), 1000.0, 300.0)])
    assert sensor.observe("uav1", 100.0, -3000.0, 0.0) == []
    (d,) = sensor.observe("uav1", 110.0, 3000.0, 0.0)  # both samples outside, the leg through
    assert d.threat_id == "P1" and d.observer == "uav1"
    assert math.isclose(d.t_s, 100.0 + 10.0 * 2000.0 / 6000.0)
    assert d.vehicle_m is not None and math.isclose(d.vehicle_m[0], -1000.0)
    assert math.isclose(d.range_m, 1000.0)
    assert d.lethal_radius_m == 300.0


def test_each_popup_is_reported_once_whoever_comes_back() -> None:
    sensor = PopupSensor([("P1", (0.0, 0.0), 1000.0, 300.0)])
    assert [d.threat_id for d in sensor.observe("uav1", 0.0, 0.0, 10.0)] == ["P1"]
    assert sensor.observe("uav1", 1.0, 0.0, 20.0) == []
    assert sensor.observe("uav2", 1.0, 5.0, 5.0) == []
    assert sensor.pending == []


def test_a_first_sample_is_a_point_test_and_a_stale_sample_is_ignored() -> None:
    sensor = PopupSensor([("P1", (0.0, 0.0), 1000.0, 300.0)])
    assert sensor.observe("uav1", 50.0, -3000.0, 0.0) == []
    assert sensor.observe("uav1", 50.0, 3000.0, 0.0) == []  # same time: not a segment
    assert sensor.observe("uav1", 40.0, 3000.0, 0.0) == []  # older: ignored
    # the leg is still measured from the last accepted sample, (-3000, 0) at 50 s
    (d,) = sensor.observe("uav1", 60.0, 3000.0, 0.0)
    assert math.isclose(d.t_s, 50.0 + 10.0 / 3.0)


def test_segment_detections_are_sorted_by_time() -> None:
    sensor = PopupSensor([("A", (2000.0, 0.0), 500.0, 100.0), ("B", (-2000.0, 0.0), 500.0, 100.0)])
    found = sensor.update_segment(0.0, (-5000.0, 0.0), 10.0, (5000.0, 0.0))
    assert [d.threat_id for d in found] == ["B", "A"]
    assert found[0].t_s < found[1].t_s


def test_forget_drops_a_popup_reported_elsewhere() -> None:
    sensor = PopupSensor([("P1", (0.0, 0.0), 1000.0, 300.0)])
    sensor.forget("P1")
    assert sensor.update(0.0, 0.0, 0.0) == []


def test_a_non_finite_sample_is_ignored_and_does_not_poison_the_track() -> None:
    sensor = PopupSensor([("P1", (0.0, 0.0), 1000.0, 300.0)])
    assert sensor.observe("uav1", 0.0, -3000.0, 0.0) == []
    assert sensor.observe("uav1", 1.0, math.nan, 0.0) == []
    assert sensor.observe("uav1", math.inf, 0.0, 0.0) == []
    (d,) = sensor.observe("uav1", 2.0, 3000.0, 0.0)
    assert math.isclose(d.t_s, 2.0 / 3.0)
