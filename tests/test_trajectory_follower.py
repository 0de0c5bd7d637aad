"""Real-time interface of the trajectory generator: step/at and replanning without a jump."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.trajectory import Setpoint, TrajectoryFollower, build_trajectory

SPEED = 80.0
RATE = math.radians(12.0)
R = SPEED / RATE
PROPS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
PATH = np.array([[0.0, 0.0], [6 * R, 0.0], [6 * R, 5 * R], [R, 6 * R], [4 * R, 0.5 * R]])


def _traj(**kw):
    return build_trajectory(PATH, speed_mps=SPEED, turn_rate_rad_s=RATE, **kw)


def _as_tuple(sp: Setpoint) -> tuple[float, ...]:
    return (sp.east_m, sp.north_m, sp.heading_rad, sp.speed_mps, sp.turn_rate_rad_s)


def test_step_yields_the_same_setpoints_as_the_sampled_arrays():
    tr = _traj(loiter_turns=1)
    arrays = tr.sample_array(0.02)
    f = TrajectoryFollower(tr)
    got = np.array([_as_tuple(f.step(0.02)) for _ in range(len(arrays["t_s"]) - 2)])
    for col, key in enumerate(["east_m", "north_m", "speed_mps"]):
        np.testing.assert_allclose(got[:, [0, 1, 3][col]], arrays[key][1:-1], atol=1e-6)
    dh = np.remainder(got[:, 2] - arrays["heading_rad"][1:-1] + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(dh, 0.0, atol=1e-9)


@PROPS
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=30))
def test_at_in_any_order_equals_sample(fractions):
    tr = _traj(initial_heading_rad=2.0)
    f = TrajectoryFollower(tr)
    for frac in fractions:
        t = frac * tr.duration_s
        assert _as_tuple(f.at(t)) == pytest.approx(_as_tuple(tr.sample(t)), abs=1e-9)
        assert f.t_s == t


def test_setpoint_heading_is_wrapped_and_velocity_follows_eq_8():
    tr = _traj(loiter_turns=2)
    f = TrajectoryFollower(tr)
    dt = 1e-3
    for t in np.linspace(0.0, tr.duration_s - dt, 200):
        a, b = f.at(float(t)), tr.sample(float(t) + dt)
        assert -math.pi <= a.heading_rad <= math.pi
        ve, vn = (b.east_m - a.east_m) / dt, (b.north_m - a.north_m) / dt
        assert ve == pytest.approx(SPEED * math.cos(a.heading_rad), abs=0.5)
        assert vn == pytest.approx(SPEED * math.sin(a.heading_rad), abs=0.5)


def test_after_the_end_the_follower_flies_straight_on_at_the_final_heading():
    tr = _traj()
    f = TrajectoryFollower(tr, t_s=tr.duration_s)
    end = f.current
    assert (end.east_m, end.north_m) == pytest.approx(tuple(PATH[-1]), abs=1e-6)
    later = f.step(10.0)
    assert f.finished
    assert later.turn_rate_rad_s == 0.0
    assert later.east_m - end.east_m == pytest.approx(10 * SPEED * math.cos(end.heading_rad))
    assert later.north_m - end.north_m == pytest.approx(10 * SPEED * math.sin(end.heading_rad))


def test_before_the_start_the_follower_holds_the_start_state():
    tr = _traj()
    sp = TrajectoryFollower(tr).at(-3.0)
    assert sp.t_s == -3.0
    assert (sp.east_m, sp.north_m) == pytest.approx((0.0, 0.0))


@PROPS
@given(st.floats(0.02, 0.98), st.floats(-5 * R, 5 * R), st.floats(-5 * R, 5 * R))
def test_replan_mid_flight_continues_without_a_jump(frac, east, north):
    f = TrajectoryFollower(_traj())
    before = f.at(frac * f.trajectory.duration_s)
    new = f.replan([[east + 20 * R, north], [east + 20 * R, north + 20 * R]], speed_mps=SPEED,
                   turn_rate_rad_s=RATE)
    after = f.current
    assert f.t_s == 0.0 and f.trajectory is new
    assert math.hypot(after.east_m - before.east_m, after.north_m - before.north_m) < 1e-6
    assert abs(math.remainder(after.heading_rad - before.heading_rad, 2 * math.pi)) < 1e-9
    nxt = f.step(0.05)
    assert math.hypot(nxt.east_m - after.east_m, nxt.north_m - after.north_m) <= SPEED * 0.05 + 1e-9


def test_restart_on_a_trajectory_elsewhere_is_refused():
    f = TrajectoryFollower(_traj())
    f.at(10.0)
    other = build_trajectory([[5e4, 5e4], [6e4, 5e4]], speed_mps=SPEED, turn_rate_rad_s=RATE)
    with pytest.raises(ValueError, match="jump"):
        f.restart(other)
    assert f.trajectory is not other


def test_replan_snaps_a_nearby_first_waypoint_to_the_reference():
    f = TrajectoryFollower(_traj())
    sp = f.at(30.0)
    start = [sp.east_m + 5.0, sp.north_m - 5.0]  # the measured position, 7 m off
    new = f.replan([start, [sp.east_m + 30 * R, sp.north_m]], speed_mps=SPEED,
                   turn_rate_rad_s=RATE)
    assert len(new.waypoints_m) == 2
    assert tuple(new.waypoints_m[0]) == pytest.approx((sp.east_m, sp.north_m))
