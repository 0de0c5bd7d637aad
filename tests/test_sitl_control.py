"""Vehicle model and tracking law of the bundled SITL (pure, no sockets)."""

from __future__ import annotations

import math

import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.control import Reference, gains_for, orbit_control, tracking_control
from sim.geodesy import LocalFrame
from sim.vehicle import VehicleParams, VehicleState, step_vehicle

PARAMS = VehicleParams()
DT = 0.02


def _track(ref0: Reference, state: VehicleState, duration_s: float, params=PARAMS):
    gains = gains_for(params)
    max_turn = 0.0
    min_speed, max_speed = math.inf, 0.0
    for k in range(int(round(duration_s / DT))):
        ref = ref0.propagate(k * DT)
        v, w = tracking_control(state, ref, gains)
        state = step_vehicle(state, params, v, w, params.altitude_m, DT)
        max_turn = max(max_turn, abs(state.turn_rate_rad_s))
        min_speed = min(min_speed, state.speed_mps)
        max_speed = max(max_speed, state.speed_mps)
    ref = ref0.propagate(duration_s)
    pos_err = math.hypot(ref.east_m - state.east_m, ref.north_m - state.north_m)
    head_err = abs(math.remainder(ref.heading_rad - state.heading_rad, math.tau))
    return pos_err, head_err, max_turn, (min_speed, max_speed)


@pytest.mark.parametrize(
    "start",
    [
        VehicleState(-2000.0, 1500.0, 100.0, math.pi, 23.0),  # behind, offset, flying away
        VehicleState(0.0, 0.0, 100.0, math.pi, 23.0),  # on the reference, heading reversed
        VehicleState(0.0, 200.0, 100.0, -math.pi / 2, 28.0),  # crossing at max speed
        VehicleState(3000.0, -3000.0, 100.0, 0.5, 18.0),  # ahead, far off, slow
    ],
)
@pytest.mark.parametrize("turn_rate", [0.0, 23.0 / 400.0, -0.1])
def test_tracking_converges_from_large_errors_within_saturation(start, turn_rate):
    ref0 = Reference(0.0, 0.0, 0.0, 23.0 if turn_rate >= 0 else 20.0, turn_rate)
    pos_err, head_err, max_turn, (vmin, vmax) = _track(ref0, start, 900.0)
    assert pos_err < 2.0
    assert head_err < math.radians(0.5)
    assert max_turn <= PARAMS.turn_rate_max_rad_s + 1e-12
    assert PARAMS.speed_min_mps - 1e-9 <= vmin and vmax <= PARAMS.speed_max_mps + 1e-9


def test_tracking_is_exact_on_the_reference():
    ref0 = Reference(100.0, -50.0, 1.0, 22.0, 0.05)
    start = VehicleState(100.0, -50.0, 100.0, 1.0, 22.0)
    pos_err, head_err, _, _ = _track(ref0, start, 60.0)
    assert pos_err < 1e-6 and head_err < 1e-9


def test_straight_reverse_heading_is_not_a_stuck_equilibrium():
    # Kanayama's sin(th_e) vanishes at th_e = pi; the half-angle law must still turn round
    ref = Reference(0.0, 0.0, 0.0, 23.0, 0.0)
    state = VehicleState(0.0, 0.0, 100.0, math.pi, 23.0)
    _, w = tracking_control(state, ref, gains_for(PARAMS))
    assert abs(w) >= 0.5 * PARAMS.turn_rate_max_rad_s


@given(
    v0=st.floats(18.0, 28.0),
    w=st.floats(-0.5, 0.5),
    v_cmd=st.floats(0.0, 60.0),
    psi=st.floats(-math.pi, math.pi),
)
@settings(max_examples=60, deadline=None)
def test_step_matches_fine_numerical_integration(v0, w, v_cmd, psi):
    state = VehicleState(0.0, 0.0, 100.0, psi, v0)
    exact = step_vehicle(state, PARAMS, v_cmd, w, 100.0, DT)
    # the same saturated inputs integrated with 2000 midpoint sub-steps
    w_sat = max(-PARAMS.turn_rate_max_rad_s, min(PARAMS.turn_rate_max_rad_s, w))
    a = (exact.speed_mps - v0) / DT
    n = 2000
    h = DT / n
    e = nn = 0.0
    for i in range(n):
        tm = (i + 0.5) * h
        e += (v0 + a * tm) * math.cos(psi + w_sat * tm) * h
        nn += (v0 + a * tm) * math.sin(psi + w_sat * tm) * h
    assert exact.east_m == pytest.approx(e, abs=1e-9)
    assert exact.north_m == pytest.approx(nn, abs=1e-9)


def test_step_respects_speed_turn_and_acceleration_limits():
    state = VehicleState(0.0, 0.0, 100.0, 0.0, 20.0)
    nxt = step_vehicle(state, PARAMS, 100.0, 10.0, 100.0, DT)
    assert nxt.speed_mps == pytest.approx(20.0 + PARAMS.accel_max_mps2 * DT)
    assert nxt.turn_rate_rad_s == pytest.approx(PARAMS.turn_rate_max_rad_s)
    slow = step_vehicle(VehicleState(speed_mps=18.0), PARAMS, 0.0, 0.0, 0.0, DT)
    assert slow.speed_mps == pytest.approx(PARAMS.speed_min_mps)


def test_wind_drifts_the_ground_track():
    windy = VehicleParams(wind_east_mps=5.0)
    state = VehicleState(0.0, 0.0, 100.0, math.pi / 2, 20.0)
    for _ in range(50):
        state = step_vehicle(state, windy, 20.0, 0.0, 100.0, DT)
    assert state.east_m == pytest.approx(5.0, abs=1e-9)
    assert state.north_m == pytest.approx(20.0, abs=1e-9)


def test_orbit_settles_on_the_requested_circle():
    state = VehicleState(1500.0, 0.0, 100.0, 0.0, 23.0)
    radius = 200.0
    dists = []
    for k in range(int(300 / DT)):
        w = orbit_control(state, 0.0, 0.0, radius, PARAMS, clockwise=True)
        state = step_vehicle(state, PARAMS, 23.0, w, 100.0, DT)
        if k * DT > 200.0:
            dists.append(math.hypot(state.east_m, state.north_m))
    assert min(dists) > radius - 10.0 and max(dists) < radius + 10.0


@given(
    east=st.floats(-2e5, 2e5),
    north=st.floats(-2e5, 2e5),
    up=st.floats(-100.0, 10000.0),
    lat0=st.floats(-80.0, 80.0),
    lon0=st.floats(-180.0, 180.0),
)
@settings(max_examples=100, deadline=None)
def test_local_frame_agrees_with_pymap3d(east, north, up, lat0, lon0):
    frame = LocalFrame(lat0, lon0, 100.0)
    lat, lon, alt = frame.enu_to_geodetic(east, north, up)
    ref = pymap3d.enu2geodetic(east, north, up, lat0, lon0, 100.0)
    assert lat == pytest.approx(float(ref[0]), abs=1e-9)
    assert math.remainder(lon - float(ref[1]), 360.0) == pytest.approx(0.0, abs=1e-9)
    assert alt == pytest.approx(float(ref[2]), abs=1e-4)
    back = frame.geodetic_to_enu(lat, lon, alt)
    assert back == pytest.approx((east, north, up), abs=1e-4)
