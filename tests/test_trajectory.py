"""Trajectory generator (issue 5): Algorithms 1 and 2, the kappa family, length matching."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from companion.trajectory import Trajectory, build_trajectory, corner_family
from companion.trajectory.dubins import (
    dubins_lengths,
    dubins_pieces,
    dubins_word_length,
    dubins_words,
    pieces_length_m,
)
from companion.trajectory.primitives import end_state, make_primitive

SPEED = 50.0
RATE = 0.25  # rad/s -> R = 200 m
R = SPEED / RATE
PROPS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])

turns = st.one_of(st.floats(-math.pi, math.pi), st.sampled_from([math.pi, -math.pi, 0.0]))


@st.composite
def paths(draw, min_leg_r: float = 0.05, max_leg_r: float = 6.0, max_n: int = 7):
    """Random waypoint paths: legs in units of R, turn angles up to 180 degrees."""
    n = draw(st.integers(2, max_n))
    h = draw(st.floats(-math.pi, math.pi))
    pts = [np.array([draw(st.floats(-5e3, 5e3)), draw(st.floats(-5e3, 5e3))])]
    for i in range(n - 1):
        if i:
            h += draw(turns)
        leg = draw(st.floats(min_leg_r, max_leg_r)) * R
        pts.append(pts[-1] + leg * np.array([math.cos(h), math.sin(h)]))
    return np.array(pts)


def _leg_heading(w: np.ndarray, i: int) -> float:
    d = w[i + 1] - w[i]
    return math.atan2(d[1], d[0])


def _polyline_distance(xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    a, b = w[:-1], w[1:]
    ab = b - a
    t = np.clip(np.einsum("pkd,kd->pk", xy[:, None] - a[None], ab) / np.sum(ab * ab, axis=1),
                0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(xy[:, None] - near, axis=2).min(axis=1)


def _assert_flyable(tr: Trajectory, w: np.ndarray, h0: float | None) -> None:
    prims = tr.primitives
    assert max(abs(p.turn_rate_rad_s) for p in prims) <= RATE * (1 + 1e-12)
    assert all(p.length_m > 0.0 for p in prims)
    for a, b in zip(prims, prims[1:], strict=False):
        e, n, h = end_state(a)
        assert math.hypot(e - b.east_m, n - b.north_m) < 1e-6  # position continuous
        assert abs(h - b.heading_rad) < 1e-9  # heading continuous => position C1
        assert b.s0_m == pytest.approx(a.end_s_m, abs=1e-9)
    assert (prims[0].east_m, prims[0].north_m) == pytest.approx(tuple(w[0]), abs=1e-9)
    start_h = _leg_heading(w, 0) if h0 is None else h0
    assert math.remainder(prims[0].heading_rad - start_h, 2 * math.pi) == pytest.approx(0.0,
                                                                                      abs=1e-12)
    e, n, h = end_state(prims[-1])
    assert math.hypot(e - w[-1][0], n - w[-1][1]) < 1e-6
    assert abs(math.remainder(h - _leg_heading(w, len(w) - 2), 2 * math.pi)) < 1e-9


@PROPS
@given(paths(), st.one_of(st.none(), st.floats(-math.pi, math.pi)),
       st.sampled_from(["matched", "min_time", "through"]))
def test_any_path_gives_a_continuous_turn_rate_limited_trajectory(w, h0, mode):
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE, initial_heading_rad=h0,
                          mode=mode)
    _assert_flyable(tr, w, h0)


@PROPS
@given(paths(min_leg_r=0.3, max_leg_r=8.0), st.one_of(st.none(), st.floats(-math.pi, math.pi)))
def test_sampled_arrays_respect_turn_rate_and_speed_between_samples(w, h0):
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE, initial_heading_rad=h0)
    dt = 0.1
    s = tr.sample_array(dt)
    steps = np.diff(s["t_s"])
    dh = np.abs(np.remainder(np.diff(s["heading_rad"]) + math.pi, 2 * math.pi) - math.pi)
    dxy = np.hypot(np.diff(s["east_m"]), np.diff(s["north_m"]))
    assert np.all(np.abs(s["turn_rate_rad_s"]) <= RATE * (1 + 1e-12))
    assert np.all(dh <= RATE * steps + 1e-9)
    assert np.all(dxy <= SPEED * steps + 1e-6)
    assert np.all(s["speed_mps"] == SPEED)


@PROPS
@given(paths(min_leg_r=9.0, max_leg_r=30.0))
def test_matched_length_equals_path_length_when_legs_are_long(w):
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE)
    assert abs(tr.length_m - tr.path_length_m) <= 1e-3 * tr.path_length_m
    assert abs(tr.length_m - tr.path_length_m) <= 1e-6  # in fact to rounding
    for c in tr.corners:
        assert abs(c.length_error_m) < 1e-6


@PROPS
@given(paths(), st.one_of(st.none(), st.floats(-math.pi, math.pi)))
def test_reported_length_errors_add_up_to_the_total_error(w, h0):
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE, initial_heading_rad=h0)
    reported = sum(c.length_error_m for c in tr.corners)
    reported += tr.initial_turn.length_error_m if tr.initial_turn else 0.0
    assert reported == pytest.approx(tr.length_error_m, abs=1e-6 * max(1.0, tr.length_m))
    assert tr.length_error_m == pytest.approx(tr.length_m - tr.path_length_m, abs=1e-9)


@PROPS
@given(paths(), st.floats(0.05, 2.0))
def test_arrival_at_last_waypoint_is_length_over_speed_within_one_sample(w, dt):
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE)
    s = tr.sample_array(dt)
    assert tr.duration_s == pytest.approx(tr.length_m / SPEED, rel=1e-12)
    assert s["t_s"][-1] == pytest.approx(tr.duration_s, abs=1e-9)
    assert s["t_s"][-1] - s["t_s"][-2] <= dt + 1e-9
    assert (s["east_m"][-1], s["north_m"][-1]) == pytest.approx(tuple(w[-1]), abs=1e-6)


def _corner_path(theta: float, leg_m: float) -> np.ndarray:
    return np.array([[-leg_m, 0.0], [0.0, 0.0], [leg_m * math.cos(theta), leg_m * math.sin(theta)]])


@PROPS
@given(st.floats(math.radians(1.0), math.radians(170.0)), st.sampled_from([1.0, -1.0]))
def test_kappa_one_is_shorter_than_the_corner_by_the_fillet_formula(theta, sign):
    leg = 2.0 * R * math.tan(theta / 2) + 10.0 * R
    tr = build_trajectory(_corner_path(sign * theta, leg), speed_mps=SPEED,
                          turn_rate_rad_s=RATE, mode="min_time")
    saved = 2 * R * math.tan(theta / 2) - R * theta
    assert tr.path_length_m - tr.length_m == pytest.approx(saved, abs=1e-7 * R)
    assert tr.corners[0].kappa == 1.0
    assert tr.corners[0].length_error_m == pytest.approx(-saved, abs=1e-7 * R)


@PROPS
@given(st.floats(math.radians(2.0), math.pi), st.sampled_from([1.0, -1.0]))
def test_kappa_zero_passes_through_the_waypoint(theta, sign):
    tr = build_trajectory(_corner_path(sign * theta, 10.0 * R), speed_mps=SPEED,
                          turn_rate_rad_s=RATE, mode="through")
    dt = 0.01
    s = tr.sample_array(dt)
    closest = np.min(np.hypot(s["east_m"], s["north_m"]))
    assert closest <= SPEED * dt
    assert tr.corners[0].kappa == 0.0
    assert tr.corners[0].waypoint_miss_m == 0.0
    assert tr.length_m > tr.path_length_m  # Algorithm 2 is longer than the path (Fig. 12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_reversal_is_length_matched_with_a_finite_keyhole(sign):
    tr = build_trajectory(_corner_path(sign * math.pi, 10.0 * R), speed_mps=SPEED,
                          turn_rate_rad_s=RATE)
    corner = tr.corners[0]
    assert tr.length_m == pytest.approx(tr.path_length_m, abs=1e-6)
    # D = (7 pi / 6 - sqrt 3) R from excess = R (pi + 4 pi / 3) - 2 (D + sqrt(3) R) = 0
    assert corner.offset_m + R == pytest.approx((7 * math.pi / 6 - math.sqrt(3)) * R, rel=1e-9)
    assert corner.max_deviation_m == pytest.approx(R, rel=1e-5)


@PROPS
@given(st.floats(math.radians(1.0), math.pi), st.floats(0.0, 1.0))
def test_family_excess_decreases_from_kappa_zero_to_kappa_one(theta, frac):
    fam = corner_family(theta, R)
    hi = min(fam.d_max_m, fam.d_upper_m())
    d = fam.d_min_m + frac * (hi - fam.d_min_m)
    d2 = min(hi, d + 1e-3 * R)
    assert fam.excess_m(fam.d_min_m) > 0.0 > fam.excess_m(hi) or theta < 1e-2
    assert fam.excess_m(d2) <= fam.excess_m(d) + 1e-9 * R
    assert abs(fam.excess_m(fam.matched_d_m())) < 1e-7 * R
    if not math.isinf(fam.d_max_m):
        assert fam.footprint_m(fam.d_max_m) == pytest.approx(R * math.tan(theta / 2), rel=1e-9)


@PROPS
@given(st.floats(math.radians(1.0), math.pi), st.sampled_from([1.0, -1.0]), st.floats(0.0, 1.0))
def test_fixed_kappa_corner_joins_both_legs_with_its_footprint(theta, sign, kappa):
    fam = corner_family(theta, R)
    leg = 4.0 * fam.footprint_m(fam.d_of_kappa(kappa)) + 10.0 * R
    assume(leg < 1e3 * R)  # near a reversal, kappa -> 1 needs legs of R tan(theta / 2)
    w = _corner_path(sign * theta, leg)
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE, kappa=kappa)
    _assert_flyable(tr, w, None)
    assert tr.corners[0].kappa == pytest.approx(kappa, abs=1e-9)
    turns_only = [p for p in tr.primitives if p.turn_rate_rad_s != 0.0]
    first, last = turns_only[0], turns_only[-1]
    foot = tr.corners[0].footprint_m
    assert (first.east_m, first.north_m) == pytest.approx((-foot, 0.0), abs=1e-6)
    e, n, _ = end_state(last)
    assert (e, n) == pytest.approx((foot * math.cos(sign * theta), foot * math.sin(sign * theta)),
                                   abs=1e-6)


@PROPS
@given(paths(min_leg_r=0.2, max_leg_r=10.0), st.one_of(st.none(), st.floats(-math.pi, math.pi)))
def test_reported_max_deviation_bounds_the_distance_to_the_path(w, h0):
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE, initial_heading_rad=h0)
    s = tr.sample_array(0.2)
    dist = _polyline_distance(np.column_stack([s["east_m"], s["north_m"]]), w)
    assert dist.max() <= tr.max_deviation_m + 1e-3 * R


def test_single_corner_deviation_is_the_true_maximum_distance():
    w = _corner_path(math.radians(100.0), 10.0 * R)
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE)
    s = tr.sample_array(0.005)
    dist = _polyline_distance(np.column_stack([s["east_m"], s["north_m"]]), w)
    assert dist.max() == pytest.approx(tr.corners[0].max_deviation_m, rel=1e-3)


def test_initial_heading_excess_is_compensated_by_a_later_corner():
    w = np.array([[0.0, 0.0], [20 * R, 0.0], [20 * R, 20 * R]])
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE,
                          initial_heading_rad=math.radians(40.0))
    assert tr.initial_turn is not None and tr.initial_turn.length_error_m > 0.0
    assert tr.corners[0].length_error_m == pytest.approx(-tr.initial_turn.length_error_m)
    assert tr.length_m == pytest.approx(tr.path_length_m, abs=1e-6)


def test_initial_heading_excess_without_corners_is_reported_not_hidden():
    w = np.array([[0.0, 0.0], [20 * R, 0.0]])
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE,
                          initial_heading_rad=math.radians(90.0))
    assert tr.initial_turn is not None
    assert tr.length_error_m > 0.0
    assert tr.initial_turn.length_error_m == pytest.approx(tr.length_error_m)


def test_short_middle_leg_of_a_zigzag_is_bridged_by_one_manoeuvre():
    w = np.array([[0.0, 0.0], [10 * R, 0.0], [10 * R, 0.3 * R], [20 * R, 0.3 * R]])
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE)
    _assert_flyable(tr, w, None)
    assert [c.method for c in tr.corners] == ["bridge", "bridge"]
    assert tr.corners[0].group == (1, 2)
    assert tr.length_m == pytest.approx(tr.path_length_m, abs=1e-6)  # a longer Dubins word
    assert tr.max_deviation_m < 0.5 * R  # a wiggle, not two loops
    assert all(abs(p.turn_rate_rad_s) * p.length_m / SPEED < math.pi for p in tr.primitives)


@pytest.mark.parametrize("turns", [1, 3])
@pytest.mark.parametrize("direction", [1, -1])
def test_loiter_turns_add_two_pi_over_c_seconds_each(turns, direction):
    w = np.array([[0.0, 0.0], [10 * R, 0.0], [10 * R, 10 * R]])
    base = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE)
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE, loiter_turns=turns,
                          loiter_direction=direction)
    assert tr.duration_s - base.duration_s == pytest.approx(turns * 2 * math.pi / RATE)
    assert tr.loiter_length_m == pytest.approx(turns * 2 * math.pi * R)
    assert tr.length_error_m == pytest.approx(0.0, abs=1e-6)
    assert tr.primitives[0].turn_rate_rad_s == direction * RATE
    sp = tr.sample(turns * 2 * math.pi / RATE)
    assert (sp.east_m, sp.north_m, sp.heading_rad) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


@PROPS
@given(paths(min_leg_r=0.2, max_leg_r=12.0), st.floats(-math.pi, math.pi), st.floats(0.3, 1.0),
       st.integers(0, 2))
def test_a_fixed_turn_radius_gives_every_speed_the_same_geometry_below_the_rate_bound(
        w, h0, slow, turns):
    """What the intercept manager relies on: with the top speed's radius, a slower agreed speed
    flies exactly the length planned at the top speed (its orbits still take 2 pi / c each)."""
    top = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE, initial_heading_rad=h0)
    tr = build_trajectory(w, speed_mps=slow * SPEED, turn_rate_rad_s=RATE, initial_heading_rad=h0,
                          turn_radius_m=R, loiter_turns=turns)
    assert tr.length_m - tr.loiter_length_m == pytest.approx(top.length_m, rel=1e-12, abs=1e-6)
    orbits_s = turns * 2 * math.pi / RATE
    assert tr.duration_s == pytest.approx(top.length_m / (slow * SPEED) + orbits_s)
    path = [p for p in tr.primitives if p.source != "loiter"]
    assert max(abs(p.turn_rate_rad_s) for p in path) <= slow * RATE * (1 + 1e-12)
    assert all(abs(p.turn_rate_rad_s) == RATE for p in tr.primitives if p.source == "loiter")
    if turns == 0:  # the same points at the same arc lengths
        s_top, s = top.sample_array(1.0), tr.sample_array(1.0 / slow)
        n = min(len(s_top["t_s"]), len(s["t_s"]))
        assert np.allclose(s["east_m"][:n], s_top["east_m"][:n], atol=1e-6)
        assert np.allclose(s["north_m"][:n], s_top["north_m"][:n], atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"speed_mps": 0.0}, "speed_mps"),
        ({"turn_rate_rad_s": -1.0}, "turn_rate_rad_s"),
        ({"loiter_turns": -1}, "loiter_turns"),
        ({"loiter_direction": 0}, "loiter_direction"),
        ({"mode": "fast"}, "mode"),
        ({"kappa": 1.5}, "kappa"),
        ({"kappa": 0.5, "mode": "through"}, "not both"),
        ({"turn_radius_m": 0.5 * R}, "turn_radius_m"),
        ({"turn_radius_m": math.nan}, "turn_radius_m"),
    ],
)
def test_out_of_range_parameters_raise_value_error(kwargs, match):
    args = {"speed_mps": SPEED, "turn_rate_rad_s": RATE} | kwargs
    with pytest.raises(ValueError, match=match):
        build_trajectory([[0.0, 0.0], [1000.0, 0.0]], **args)


@pytest.mark.parametrize("w", [[[0.0, 0.0]], [[1.0, 1.0], [1.0, 1.0]], [[0.0, math.nan], [1, 1]],
                               [0.0, 1.0, 2.0]])
def test_degenerate_waypoints_raise_value_error(w):
    with pytest.raises(ValueError, match="waypoints_m"):
        build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE)


def test_repeated_waypoints_are_ignored():
    w = np.array([[0.0, 0.0], [10 * R, 0.0], [10 * R, 0.0], [10 * R, 10 * R]])
    tr = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE)
    assert tr.length_m == pytest.approx(20 * R)
    assert [c.method for c in tr.corners] == ["family"]
    assert tr.corners[0].waypoint_index == 1


poses = st.tuples(st.floats(-5 * R, 5 * R), st.floats(-5 * R, 5 * R), st.floats(-math.pi, math.pi))


@PROPS
@given(poses, poses, st.sampled_from([1.0, R, 795.7747154594767]))
def test_dubins_lengths_are_exactly_the_lengths_of_the_dubins_words(a, b, radius):
    """The bridge searches compare these lengths instead of the paths': bit for bit the
    same numbers, so the same bridges are chosen."""
    want = [pieces_length_m(w) if w is not None else math.inf for w in dubins_words(a, b, radius)]
    assert dubins_lengths(a, b, radius) == want
    assert [dubins_word_length(a, b, radius, w) for w in range(8)] == want


@PROPS
@given(poses, poses)
def test_dubins_bridge_reaches_the_end_pose_no_shorter_than_the_chord(a, b):
    pieces = dubins_pieces(a, b, R)
    state, s0 = a, 0.0
    for sign, length in pieces:
        if length > 0.0:
            state = end_state(make_primitive(state, s0, length, sign, SPEED, RATE, "bridge"))
            s0 += length
    assert (state[0], state[1]) == pytest.approx((b[0], b[1]), abs=1e-6)
    assert math.remainder(state[2] - b[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert s0 >= math.hypot(b[0] - a[0], b[1] - a[1]) - 1e-9
    assert s0 <= math.hypot(b[0] - a[0], b[1] - a[1]) + 4 * math.pi * R  # never a wasted loop


# -- speed ramps: a trajectory that starts at the speed the vehicle has ----------------------

ACCEL = 2.0  # m/s^2


@PROPS
@given(
    paths(min_leg_r=2.0, max_leg_r=12.0),
    st.floats(0.5 * SPEED, 1.5 * SPEED),
    st.floats(0.6, 1.0),
    st.one_of(st.none(), st.floats(-math.pi, math.pi)),
)
def test_a_ramp_starts_at_the_vehicle_speed_and_flies_the_same_geometry(w, v0, share, h0):
    radius = 1.5 * SPEED / RATE  # the geometry of the fastest speed: slower ones stay in bounds
    plain = build_trajectory(w, speed_mps=SPEED, turn_rate_rad_s=RATE, turn_radius_m=radius,
                             initial_heading_rad=h0)
    v = share * 1.5 * SPEED
    tr = build_trajectory(w, speed_mps=v, turn_rate_rad_s=RATE, turn_radius_m=radius,
                          initial_heading_rad=h0, initial_speed_mps=v0, accel_mps2=ACCEL)
    assert tr.length_m == pytest.approx(plain.length_m, rel=1e-12)  # same primitives
    s = tr.sample_array(0.05)
    assert s["speed_mps"][0] == pytest.approx(v0)
    dv = np.abs(np.diff(s["speed_mps"])) / np.maximum(np.diff(s["t_s"]), 1e-12)
    assert np.all(dv <= ACCEL * (1 + 1e-9))
    assert np.all(np.abs(s["turn_rate_rad_s"]) <= RATE * (1 + 1e-12))
    assert tr.max_turn_rate_rad_s <= RATE * (1 + 1e-12)
    ramp_s = abs(v - v0) / ACCEL
    ramp_m = 0.5 * (v + v0) * ramp_s
    assume(ramp_m < tr.length_m)
    assert tr.duration_s == pytest.approx(ramp_s + (tr.length_m - ramp_m) / v, rel=1e-12)
    end = tr.sample(tr.duration_s)
    assert (end.east_m, end.north_m) == pytest.approx(tuple(w[-1]), abs=1e-6)
    # the follower steps through the same reference
    from companion.trajectory import TrajectoryFollower

    f = TrajectoryFollower(tr)
    for t in s["t_s"][1:40]:
        sp = f.at(float(t))
        ref = tr.sample(float(t))
        assert (sp.east_m, sp.north_m, sp.speed_mps) == pytest.approx(
            (ref.east_m, ref.north_m, ref.speed_mps), abs=1e-9
        )


@PROPS
@given(st.floats(3000.0, 30000.0), st.floats(60.0, 160.0), st.floats(0.6, 1.4), st.floats(0.5, 4.0))
def test_cruise_speed_flies_the_path_in_exactly_the_time_given(path_m, v0, ratio, accel):
    from companion.trajectory import SpeedRamp

    flying_s = path_m / (ratio * v0)
    v = SpeedRamp.cruise_speed(path_m, flying_s, v0, accel)
    assume(math.isfinite(v))
    ramp = SpeedRamp(v0, v, accel)
    assume(ramp.length_m <= path_m)
    assert ramp.t_at(path_m) == pytest.approx(flying_s, rel=1e-9)
    assert ramp.s_at(flying_s) == pytest.approx(path_m, rel=1e-9)


def test_a_loiter_cannot_start_by_slowing_down():
    with pytest.raises(ValueError, match="loiter"):
        build_trajectory([[0, 0], [5000, 0]], speed_mps=SPEED, turn_rate_rad_s=RATE,
                         loiter_turns=1, initial_speed_mps=1.2 * SPEED, accel_mps2=ACCEL)


# --- build_trajectories and the exact clearance ----------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(paths(), min_size=1, max_size=4), st.floats(-math.pi, math.pi))
def test_build_trajectories_gives_each_paths_build_trajectory_exactly(ws, heading):
    """Shared bridges and corner solves change nothing: same primitives, same length."""
    import dataclasses

    from companion.trajectory import build_trajectories

    # paths sharing their first legs, as one vehicle's candidates do
    shared = [np.vstack([ws[0][:2], w[1:] + (ws[0][1] - w[0])]) for w in ws]
    kw = {"speed_mps": 100.0, "turn_rate_rad_s": 0.2, "initial_heading_rad": heading}
    for w, traj in zip(shared, build_trajectories(shared, **kw), strict=True):
        one = build_trajectory(w, **kw)
        assert traj.primitives == one.primitives
        assert traj.length_m == one.length_m
        assert [dataclasses.replace(c, max_deviation_m=0.0) for c in traj.corners] == [
            dataclasses.replace(c, max_deviation_m=0.0) for c in one.corners
        ]
    lean = next(build_trajectories(shared[:1], measure=False, **kw))
    assert lean.primitives == build_trajectory(shared[0], **kw).primitives


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(paths(), st.floats(-math.pi, math.pi), st.integers(0, 1), st.integers(0, 2**32 - 1))
def test_clearance_is_the_exact_distance_to_the_track(w, heading, loiter, seed):
    """Within the chord error of a dense sampling of the track, and never above it; the
    same numbers again from the track's cached shape, and from a pickled copy without it."""
    import pickle

    from companion.geometry import polyline_clearance

    traj = build_trajectory(w, speed_mps=100.0, turn_rate_rad_s=0.2, initial_heading_rad=heading,
                            loiter_turns=loiter)  # fmt: skip
    rng = np.random.default_rng(seed)
    lo, hi = w.min(axis=0) - 1500.0, w.max(axis=0) + 1500.0
    points = rng.uniform(lo, hi, size=(25, 2))
    exact = traj.clearance_m(points)
    step_m = 2.0
    s = traj.sample_array(step_m / traj.speed_mps)
    track = np.column_stack([s["east_m"], s["north_m"]])
    sampled = polyline_clearance(track, points)
    band = traj.max_curvature_1pm * step_m**2 / 8.0 + 1e-6
    assert np.all(exact <= sampled + band)
    assert np.all(exact >= sampled - band)
    assert np.array_equal(traj.clearance_m(points[::-1])[::-1], exact)
    assert np.array_equal(pickle.loads(pickle.dumps(traj)).clearance_m(points), exact)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(paths(), st.floats(-math.pi, math.pi), st.floats(0.6, 1.0))
def test_a_shared_build_cache_changes_no_trajectory(w, heading, share):
    """One path at two speeds on one turn radius (what vehicle_trajectory builds), with a
    cache shared between the builds and without."""
    from companion.trajectory import BuildCache

    cache = BuildCache()
    kw = {"turn_rate_rad_s": RATE, "initial_heading_rad": heading, "turn_radius_m": R}
    for speed in (SPEED, share * SPEED, SPEED):
        shared = build_trajectory(w, speed_mps=speed, cache=cache, **kw)
        alone = build_trajectory(w, speed_mps=speed, **kw)
        assert shared.primitives == alone.primitives
        assert repr(shared.corners) == repr(alone.corners)  # (NaN fields compare unequal)


def test_a_path_back_to_the_start_pose_still_flies_its_loop():
    """Out 400 m west and back, starting heading east: an initial bridge straight to the end
    (where the start pose is again) would fly nothing (found by hypothesis; 54c4c38 raised
    IndexError on an empty trajectory)."""
    w = np.array([[0.0, 0.0], [-400.0, 0.0], [0.0, 0.0]])
    tr = build_trajectory(w, speed_mps=50.0, turn_rate_rad_s=0.25, turn_radius_m=300.0,
                          initial_heading_rad=0.0)  # fmt: skip
    assert tr.primitives and tr.length_m >= tr.path_length_m
    end = tr.sample(tr.duration_s)
    assert (end.east_m, end.north_m) == pytest.approx((0.0, 0.0), abs=1e-6)
