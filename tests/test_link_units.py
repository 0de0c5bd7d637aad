"""Pure pieces of companion.link: flavours, ENU/NED conversions, the ArduPlane law, the
mission clock and signing key files."""

from __future__ import annotations

import hashlib
import math
import random
import statistics
from collections import deque

import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link import Link, LinkConfig, telemetry_intervals_s
from companion.link.clock import MissionClock
from companion.link.flavour import MODES, Flavour, detect_flavour, heartbeat_custom_mode, mode_name
from companion.link.guidance import (
    GRAVITY_MPS2,
    CourseLagEstimator,
    GuidanceConfig,
    WindEstimator,
    bank_speed_command,
    course_speed_command,
    enu_heading_to_ned_yaw,
    local_ned_target,
    ned_yaw_to_enu_heading,
    tas_per_eas_from_pressure,
    wrap_pi,
)
from companion.link.signing import SigningKeyError, load_signing_key, signing_timestamp
from companion.link.streaming import stream_period_s
from companion.link.telemetry import Geodetic, vehicle_state_from_global_position
from companion.trajectory import Setpoint
from tests.conftest import wait_until

angles = st.floats(-10.0, 10.0, allow_nan=False)
speeds = st.floats(0.0, 60.0, allow_nan=False)
coords = st.floats(-5e4, 5e4, allow_nan=False)


# -- flavours ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("autopilot", "flavour"),
    [(3, Flavour.ARDUPILOT), (12, Flavour.PX4), (0, Flavour.GENERIC), (8, Flavour.GENERIC)],
)
def test_detect_flavour_maps_mav_autopilot(autopilot: int, flavour: Flavour) -> None:
    assert detect_flavour(autopilot) is flavour


def test_ardupilot_roles_use_arduplane_mode_numbers() -> None:
    modes = MODES[Flavour.ARDUPILOT]
    assert (modes["control"].custom_mode, modes["loiter"].custom_mode,
            modes["takeoff"].custom_mode) == (15, 12, 13)


def test_px4_offboard_and_loiter_pack_main_and_sub_mode() -> None:
    assert heartbeat_custom_mode(Flavour.PX4, MODES[Flavour.PX4]["control"]) == 6 << 16
    loiter = heartbeat_custom_mode(Flavour.PX4, MODES[Flavour.PX4]["loiter"])
    assert loiter == (4 << 16) | (3 << 24)
    assert mode_name(Flavour.PX4, loiter) == "AUTO.LOITER"


def test_mode_name_of_unknown_number_is_explicit() -> None:
    assert mode_name(Flavour.ARDUPILOT, 99) == "MODE(99)"


# -- ENU / NED ----------------------------------------------------------------------------
@given(angles)
def test_heading_yaw_round_trip(heading: float) -> None:
    back = ned_yaw_to_enu_heading(enu_heading_to_ned_yaw(heading))
    assert abs(wrap_pi(back - heading)) < 1e-9


def test_east_heading_is_ned_yaw_90_degrees() -> None:
    assert enu_heading_to_ned_yaw(0.0) == pytest.approx(math.pi / 2)
    assert enu_heading_to_ned_yaw(math.pi / 2) == pytest.approx(0.0)


@given(coords, coords, angles, speeds, st.floats(-0.5, 0.5), st.floats(1.0, 3000.0))
def test_local_ned_target_velocity_points_along_yaw(
    east: float, north: float, heading: float, speed: float, turn: float, alt: float
) -> None:
    tgt = local_ned_target(Setpoint(0.0, east, north, heading, speed, turn), altitude_m=alt)
    assert (tgt.x_m, tgt.y_m, tgt.z_m) == (north, east, -alt)
    assert tgt.vx_mps == pytest.approx(speed * math.cos(tgt.yaw_rad), abs=1e-9)
    assert tgt.vy_mps == pytest.approx(speed * math.sin(tgt.yaw_rad), abs=1e-9)
    assert tgt.yaw_rate_rad_s == -turn


def test_local_ned_target_subtracts_the_autopilot_origin() -> None:
    tgt = local_ned_target(Setpoint(0.0, 100.0, 50.0, 0.0, 20.0, 0.0), altitude_m=80.0,
                           origin_east_m=30.0, origin_north_m=-20.0)
    assert (tgt.x_m, tgt.y_m) == (70.0, 70.0)


# -- ArduPlane course / speed law -----------------------------------------------------------
CFG = GuidanceConfig(speed_min_mps=15.0, speed_max_mps=30.0,
                     turn_rate_max_rad_s=math.radians(10.0))


def test_on_the_reference_the_law_commands_its_heading_and_speed() -> None:
    cmd = course_speed_command(Setpoint(0.0, 10.0, 20.0, 0.3, 22.0, 0.0), 10.0, 20.0, CFG)
    assert cmd.course_rad == pytest.approx(0.3)
    assert cmd.speed_mps == pytest.approx(22.0)
    assert cmd.accel_limit_mps2 == pytest.approx(22.0 * math.radians(10.0))


def test_a_steady_lead_is_integrated_away_within_the_clamp() -> None:
    # a plane that flies faster over the ground than the airspeed it is sent (ArduPlane: TAS
    # above EAS) sits ahead of the reference: the integral keeps lowering the command
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 22.0, 0.0)
    cmd = course_speed_command(sp, 12.0, 0.0, CFG)
    p_only = cmd.speed_mps
    for _ in range(2000):  # 200 s at 10 Hz
        cmd = course_speed_command(sp, 12.0, 0.0, CFG, dt_s=0.1,
                                   along_integral_mps=cmd.along_integral_mps)
    assert cmd.along_integral_mps == pytest.approx(CFG.along_integral_max_mps)
    assert cmd.speed_mps == pytest.approx(p_only - CFG.along_integral_max_mps)


def test_the_along_track_integral_does_not_wind_up_into_a_saturated_command() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 29.0, 0.0)
    cmd = course_speed_command(sp, -100.0, 0.0, CFG)  # far behind: at speed_max already
    for _ in range(100):
        cmd = course_speed_command(sp, -100.0, 0.0, CFG, dt_s=0.1,
                                   along_integral_mps=cmd.along_integral_mps)
    assert cmd.speed_mps == pytest.approx(30.0)
    assert cmd.along_integral_mps == 0.0


def test_the_turn_limit_follows_a_ground_speed_above_the_command() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 22.0, 0.0)
    fast = course_speed_command(sp, 0.0, 0.0, CFG, ground_speed_mps=25.0)
    slow = course_speed_command(sp, 0.0, 0.0, CFG, ground_speed_mps=18.0)
    assert fast.accel_limit_mps2 == pytest.approx(25.0 * math.radians(10.0))
    assert slow.accel_limit_mps2 == pytest.approx(22.0 * math.radians(10.0))


@given(angles, st.floats(1.0, 2000.0))
def test_left_of_the_reference_turns_right_and_never_beyond_perpendicular(
    heading: float, offset: float
) -> None:
    sp = Setpoint(0.0, 0.0, 0.0, heading, 22.0, 0.0)
    left = (-math.sin(heading) * offset, math.cos(heading) * offset)
    delta = wrap_pi(course_speed_command(sp, *left, CFG).course_rad - heading)
    assert -math.pi / 2 < delta < 0.0


@given(st.floats(-5000.0, 5000.0), speeds)
def test_speed_command_corrects_timing_within_limits(along: float, v_ref: float) -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, v_ref, 0.0)
    cmd = course_speed_command(sp, along, 0.0, CFG)
    assert CFG.speed_min_mps <= cmd.speed_mps <= CFG.speed_max_mps
    if along > 1.0 and v_ref > CFG.speed_min_mps + 1.0:
        assert cmd.speed_mps < v_ref  # ahead => slower


def test_left_turn_feeds_forward_a_left_course() -> None:
    cmd = course_speed_command(Setpoint(0.0, 0.0, 0.0, 0.0, 20.0, 0.1), 0.0, 0.0, CFG)
    assert cmd.course_rad == pytest.approx(0.1 * CFG.heading_lag_s)


def test_cross_track_integral_grows_against_a_steady_offset_and_is_clamped() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 20.0, 0.0)
    integral = 0.0
    for _ in range(10_000):
        integral = course_speed_command(sp, 0.0, 10.0, CFG, integral_rad=integral,
                                        dt_s=0.05).integral_rad
    assert integral == pytest.approx(-CFG.integral_max_rad)


@given(angles)
def test_course_compass_degrees_are_in_range(course: float) -> None:
    cmd = course_speed_command(Setpoint(0.0, 0.0, 0.0, course, 20.0, 0.0), 0.0, 0.0, CFG)
    assert 0.0 <= cmd.course_compass_deg < 360.0


# -- ArduPlane bank / speed law ------------------------------------------------------------
def test_on_a_turning_reference_the_bank_law_feeds_the_turns_bank_forward() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 25.0, math.radians(8.0))  # a left turn
    cmd = bank_speed_command(sp, 0.0, 0.0, 0.0, 25.0, CFG)
    bank = math.atan(25.0 * math.radians(8.0) / GRAVITY_MPS2)
    assert cmd.roll_rad == pytest.approx(-bank)  # MAVLink roll: left turn = left wing down
    assert cmd.speed_mps == pytest.approx(25.0)


def test_the_bank_law_feeds_forward_the_turn_rate_of_its_preview() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 25.0, 0.0)
    ahead = Setpoint(0.5, 12.5, 0.0, 0.0, 25.0, math.radians(-8.0))  # a right turn begins
    assert bank_speed_command(sp, 0.0, 0.0, 0.0, 25.0, CFG, preview=ahead).roll_rad > 0.0


@given(angles, st.floats(1.0, 2000.0))
def test_left_of_the_reference_the_bank_law_banks_right(heading: float, offset: float) -> None:
    sp = Setpoint(0.0, 0.0, 0.0, heading, 22.0, 0.0)
    left = (-math.sin(heading) * offset, math.cos(heading) * offset)
    cmd = bank_speed_command(sp, *left, heading, 22.0, CFG)
    assert cmd.roll_rad > 0.0
    assert -math.pi / 2 < wrap_pi(cmd.course_rad - heading) < 0.0


@given(st.floats(-math.pi, math.pi), st.floats(-2000.0, 2000.0))
def test_the_bank_law_stays_within_the_catch_up_bank(course: float, cross: float) -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 22.0, math.radians(9.0))
    cmd = bank_speed_command(sp, 0.0, cross, course, 22.0, CFG)
    limit = math.atan(22.0 * math.radians(10.0) * CFG.turn_catchup / GRAVITY_MPS2)
    assert abs(cmd.roll_rad) <= limit + 1e-12


def test_a_headwind_asks_for_more_airspeed_and_a_tailwind_for_less() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 22.0, 0.0)  # eastbound
    head = bank_speed_command(sp, 0.0, 0.0, 0.0, 22.0, CFG, wind_en=(-5.0, 0.0))
    tail = bank_speed_command(sp, 0.0, 0.0, 0.0, 22.0, CFG, wind_en=(5.0, 0.0))
    cross = bank_speed_command(sp, 0.0, 0.0, 0.0, 22.0, CFG, wind_en=(0.0, 5.0))
    assert (head.speed_mps, tail.speed_mps) == (pytest.approx(27.0), pytest.approx(17.0 if
                                                CFG.speed_min_mps <= 17.0 else 15.0))
    assert cross.speed_mps == pytest.approx(math.hypot(22.0, 5.0))
    dense = bank_speed_command(sp, 0.0, 0.0, 0.0, 22.0, CFG, wind_en=(0.0, 0.0),
                               tas_per_eas=1.04)
    assert dense.speed_mps == pytest.approx(22.0 / 1.04)


@pytest.mark.parametrize("wind", [(3.0, -4.0), (0.0, 0.0), (-6.0, 2.0)])
def test_the_wind_estimator_finds_wind_and_airspeed_ratio_over_a_turn(
        wind: tuple[float, float]) -> None:
    est = WindEstimator()
    for i in range(700):  # 70 s at 10 Hz, a full turn and more
        h, a = 0.01 * i, 22.0
        est.update(1.04 * a * math.cos(h) + wind[0], 1.04 * a * math.sin(h) + wind[1], a, h, 0.1)
    assert est.wind_en == (pytest.approx(wind[0], abs=0.3), pytest.approx(wind[1], abs=0.3))
    assert est.tas_per_eas == pytest.approx(1.04, abs=0.01)


def test_on_a_straight_leg_the_wind_estimate_predicts_the_ground_speed() -> None:
    est = WindEstimator()
    h = 0.3
    for _ in range(300):
        est.update(1.04 * 22.0 * math.cos(h) + 3.0, 1.04 * 22.0 * math.sin(h) - 4.0, 22.0, h, 0.1)
    we, wn = est.wind_en
    along = est.tas_per_eas * 22.0 + we * math.cos(h) + wn * math.sin(h)
    assert along == pytest.approx(1.04 * 22.0 + 3.0 * math.cos(h) - 4.0 * math.sin(h), abs=0.3)


def test_off_the_references_speed_the_bank_law_flies_its_curvature() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 22.0, math.radians(8.0))  # radius 22 / omega
    fast = bank_speed_command(sp, 0.0, 0.0, 0.0, 27.0, CFG)  # a tailwind it cannot slow in
    omega = math.radians(8.0) * 27.0 / 22.0  # the reference's radius at 27 m/s
    assert fast.roll_rad == pytest.approx(-math.atan(27.0 * omega / GRAVITY_MPS2))


def test_in_a_crosswind_the_bank_law_turns_the_air_velocity() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 22.0, math.radians(8.0))
    calm = bank_speed_command(sp, 0.0, 0.0, 0.0, 22.0, CFG)
    crab = bank_speed_command(sp, 0.0, 0.0, 0.0, 22.0, CFG, wind_en=(0.0, 5.0))
    cos = 22.0 / math.hypot(22.0, 5.0)
    assert math.tan(crab.roll_rad) == pytest.approx(math.tan(calm.roll_rad) / cos)


def test_on_a_straight_take_off_the_wind_estimate_takes_k_from_its_prior() -> None:
    est = WindEstimator()
    k = tas_per_eas_from_pressure(933.7)  # 684 m AMSL
    for _ in range(400):  # 40 s straight, calm: only the air's density makes ground != air
        est.update(k * 22.0, 0.0, 22.0, 0.0, 0.1, prior_k=k)
    assert math.hypot(*est.wind_en) < 0.1
    assert est.tas_per_eas == pytest.approx(k, abs=1e-3)


def test_the_wind_estimator_skips_samples_without_an_airspeed() -> None:
    est = WindEstimator()
    est.update(20.0, 0.0, math.nan, 0.0, 0.1)
    est.update(20.0, 0.0, 2.0, 0.0, 0.1)  # on the ground
    assert (est.wind_en, est.tas_per_eas, est.weight_s) == ((0.0, 0.0), 1.0, 0.0)


# -- mission clock --------------------------------------------------------------------------
class FakeHost:
    """A host monotonic clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _feed(clock: MissionClock, host: FakeHost, *, speedup: float, seconds: float,
          jitter: list[float] | None = None) -> None:
    boot0 = 5.0
    start = host.t
    i = 0
    while host.t - start < seconds:
        boot = boot0 + (host.t - start) * speedup
        delay = jitter[i % len(jitter)] if jitter else 0.0
        clock.observe_system_time(int((1.7e9 + boot) * 1e6), int(boot * 1000), host.t + delay)
        host.t += 0.05
        i += 1


def _feed_speedup_20(clock: MissionClock, host: FakeHost) -> float:
    """2 host s of a speed-up-20 SITL's telemetry, every 10 ms from boot time 5 s; the boot
    time its next message would carry."""
    boot = 5.0
    for _ in range(200):
        clock.observe_boot(int(boot * 1000), host.t)
        host.t += 0.01
        boot += 0.2
    return boot


def test_clock_estimates_the_sitl_speedup() -> None:
    host = FakeHost()
    clock = MissionClock(host)
    _feed(clock, host, speedup=10.0, seconds=2.0)
    assert clock.rate == pytest.approx(10.0, rel=1e-3)
    assert clock.rate_known


def test_clock_fits_the_rate_of_a_fast_sitl_sending_thousands_of_messages_a_second() -> None:
    # speed-up 30, every telemetry stream stamped: 2000 messages per host second would fill
    # the sample buffer in 0.05 s, shorter than the fit needs
    host = FakeHost()
    clock = MissionClock(host)
    boot0, start = 5.0, host.t
    while host.t - start < 0.5:
        clock.observe_boot(int((boot0 + (host.t - start) * 30.0) * 1000), host.t)
        host.t += 0.0005
    assert clock.rate_known
    assert clock.rate == pytest.approx(30.0, rel=1e-2)
    assert clock.boot_s() == pytest.approx(boot0 + 0.5 * 30.0, abs=0.05)


def test_clock_slope_is_the_least_squares_slope_of_its_samples_after_hours_of_changes() -> None:
    # the window keeps running sums (a fit costs the same at any number of samples): after
    # 40 000 random appends, replacements, evictions and clears, starting at a host time of
    # days, its slope is still the two-pass least-squares slope of exactly the samples kept
    from companion.link.clock import _Window

    rng = random.Random(7)
    window, ref = _Window(100), deque[tuple[float, float]](maxlen=100)
    h, b, worst = 3e5, 5.0, 0.0
    for _ in range(40_000):
        r = rng.random()
        if r < 0.7:
            h += rng.expovariate(40.0)
            b += rng.uniform(3.9, 4.1) / 40.0
            window.append((h, b))
            ref.append((h, b))
        elif r < 0.85 and ref:
            last = (ref[-1][0] + 1e-4, ref[-1][1] + 1e-3)
            window.replace_last(last)
            ref[-1] = last
        elif r < 0.999 and len(ref) > 3:
            window.popleft()
            ref.popleft()
        else:
            window.clear()
            ref.clear()
        assert list(window) == list(ref)
        if len(ref) >= 3:
            n = len(ref)
            mh, mb = sum(x for x, _ in ref) / n, sum(y for _, y in ref) / n
            slope = sum((x - mh) * (y - mb) for x, y in ref) / sum((x - mh) ** 2 for x, _ in ref)
            got = window.slope()
            assert got is not None
            worst = max(worst, abs(got - slope) / slope)
    assert worst < 1e-9
    assert window.least_delayed(4.0) == max(ref, key=lambda s: s[1] - 4.0 * s[0])


def test_clock_follows_a_sitl_that_dropped_a_backlog_without_running_back() -> None:
    # speed-up 20; the host stalls the SITL for 0.5 s, of which it catches up only 0.2 s
    # (4 sim s) and drops the rest: its time is then 6 s behind the extrapolation
    host = FakeHost()
    clock = MissionClock(host)
    boot = _feed_speedup_20(clock, host)
    assert clock.rate == pytest.approx(20.0, rel=1e-3)
    readings = []
    for _ in range(50):  # the stall: the companion's stream keeps reading the clock
        host.t += 0.01
        readings.append(clock.boot_s())
    before = readings[-1]
    boot += 4.0
    readings = []
    for _ in range(50):  # 0.5 host s after the stall
        clock.observe_boot(int(boot * 1000), host.t)
        readings.append(clock.boot_s())
        host.t += 0.01
        boot += 0.2
    # never back, never still (a clock held still gives a setpoint stream nothing fresh to
    # send for seconds: PX4's offboard-loss failsafe), and caught up (was 6 s ahead)
    assert before <= readings[0]
    assert all(b > a for a, b in zip(readings, readings[1:], strict=False))
    assert clock.boot_s() == pytest.approx(boot, abs=0.5)
    assert clock.rate == pytest.approx(20.0, rel=1e-2)


def _fly_speedup_20(clock: MissionClock, host: FakeHost, seconds: float, *,
                    hold_s: float = 0.0, late_s: float = 0.0, every_s: float = 2.0,
                    ) -> list[tuple[float, float]]:
    """``seconds`` host s of a speed-up-20 SITL's telemetry (a message every 10 ms), read by
    a setpoint stream every 2 ms. Every ``every_s`` the SITL holds its time for ``hold_s``
    (it sends nothing then: a pace hold), or the companion receives ``late_s`` of messages
    late, all at once at its end (a busy host). The (host s, clock - autopilot time) seen."""
    start, boot_at = host.t, 5.0 - 20.0 * host.t  # autopilot time = boot_at + 20 host
    late: list[int] = []
    errors, next_msg, event = [], host.t, host.t + every_s
    while host.t - start < seconds:
        if hold_s and host.t >= event:
            boot_at -= 20.0 * hold_s  # its time stood still for hold_s
            host.t += hold_s
            next_msg, event = host.t, event + every_s
        if host.t >= next_msg:
            boot_ms = int((boot_at + 20.0 * host.t) * 1000)
            if late_s and event <= host.t < event + late_s:
                late.append(boot_ms)  # held back by the host
            else:
                if late_s and host.t >= event + late_s:
                    for ms in late:  # the late burst arrives, then this one on time
                        clock.observe_boot(ms, host.t)
                    late, event = [], event + every_s
                clock.observe_boot(boot_ms, host.t)
            next_msg += 0.01
        errors.append((host.t, clock.boot_s() - (boot_at + 20.0 * host.t)))
        host.t += 0.002
    return errors


def test_clock_follows_a_sitl_that_holds_its_time_down_within_a_confirmation() -> None:
    # speed-up 20, a 50 ms pace hold every 2 host s: the autopilot's time stands still for
    # 1 s of it each time. Anchored on the samples before the hold for the window's 5 s,
    # the clock ran ahead by every hold in it, up to 3 s (1.2 s in this run) and a
    # case-study team, chasing a reference that far ahead, arrived 1.6 s early
    host = FakeHost()
    clock = MissionClock(host)
    _feed_speedup_20(clock, host)
    start = host.t
    errors = _fly_speedup_20(clock, host, 20.0, hold_s=0.05)
    holds = [start + 2.0 * k for k in range(1, 11)]  # each starts there, in host time
    # ahead by a hold while it lasts and its confirmation (0.05 s), then caught up at a
    # quarter of the rate (1 s in 0.07 s), and within the shift threshold (0.2 s) after
    settled = [e for t, e in errors if not any(t0 <= t < t0 + 0.2 for t0 in holds)]
    assert max(abs(e) for e in settled) < 0.25
    assert max(e for _, e in errors) < 1.3  # the hold itself: 1 s, then 0.05 s at the rate
    readings = [e + 20.0 * t for t, e in errors]
    assert all(b >= a for a, b in zip(readings, readings[1:], strict=False))
    assert clock.rate == pytest.approx(20.0, rel=0.05)
    # what a flight reports of it (the clock against its messages' stamps) sees no lead
    lead = clock.lead()
    assert lead is not None and lead["max_s"] < 0.1 and lead["windows"] > 70


def test_the_clock_reports_the_lead_it_keeps_after_holds_when_it_does_not_follow(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the report's figure sees the defect the hold test guards against: with the shift
    # never confirmed (the old clock) the clock ran up to 1 s ahead, and says so
    from companion.link import clock as clock_module

    monkeypatch.setattr(clock_module, "_SHIFT_CONFIRM_MIN_S", math.inf)
    host = FakeHost()
    clock = MissionClock(host)
    _feed_speedup_20(clock, host)
    errors = _fly_speedup_20(clock, host, 20.0, hold_s=0.05)
    assert max(e for _, e in errors) > 0.9
    lead = clock.lead()
    assert lead is not None and lead["max_s"] > 0.8 and lead["p50_s"] > 0.1


@pytest.mark.parametrize("late_s", [0.05, 0.2])
def test_clock_neither_follows_a_late_burst_behind_nor_runs_ahead_after_it(late_s) -> None:
    # the other side of the trade: a busy companion that receives late_s of messages late,
    # all at once, every 2 s (at speed-up 20, 1 or 4 s of autopilot time late). The burst ends
    # on an on-time message, so the clock is back on the line then: it does not follow the
    # late ones back. 0.2 s is past the stall threshold (3 s), which forgets the samples
    # before it: the burst's first, late, sample then skewed the rate, 1.6 s ahead after it
    host = FakeHost()
    clock = MissionClock(host)
    _feed_speedup_20(clock, host)
    start = host.t
    errors = _fly_speedup_20(clock, host, 20.0, late_s=late_s)
    assert max(e for _, e in errors) < 0.25
    lead = clock.lead()
    assert lead is not None and lead["max_s"] < 0.1
    # (silent, it runs on at real time, behind until the burst: test_..._gone_quiet_...)
    silent = [start + 2.0 * k for k in range(1, 11)]
    settled = [e for t, e in errors if not any(t0 <= t < t0 + late_s + 0.01 for t0 in silent)]
    assert max(abs(e) for e in settled) < 0.25
    assert statistics.median(abs(e) for e in settled) < 0.01


def test_clock_reading_is_the_largest_extrapolation_of_its_samples() -> None:
    """The clock keeps the sample it extrapolates from instead of scanning its samples at
    every reading: the reading is still the largest of the samples' extrapolations."""
    host = FakeHost()
    clock = MissionClock(host)
    _feed(clock, host, speedup=10.0, seconds=3.0, jitter=[0.0, 0.004, 0.011, 0.002, 0.007])
    for dt in (0.0, 0.01, 0.03):
        host.t += dt
        brute = max(b + clock.rate * (host.t - h) for h, b in clock._samples)
        assert clock.boot_s() == pytest.approx(brute, abs=1e-9)


def test_clock_extrapolates_between_messages_at_the_estimated_rate() -> None:
    host = FakeHost()
    clock = MissionClock(host)
    _feed(clock, host, speedup=4.0, seconds=1.0)  # a message every 0.05 host s
    t1 = clock.now()
    host.t += 0.2  # four message intervals without one
    assert clock.now() - t1 == pytest.approx(0.8, rel=1e-2)


def test_clock_of_an_autopilot_gone_quiet_runs_on_at_real_time() -> None:
    # a SITL at speed-up 20 starved by its host (or holding for a companion) for 0.5 s
    # sends nothing and does not run: extrapolated at the rate the clock would be 10 s into
    # its future (setpoints stamped for a part of the trajectory the vehicle has not
    # reached); it runs on at real time instead
    host = FakeHost()
    clock = MissionClock(host)
    boot = _feed_speedup_20(clock, host)
    last = boot - 0.2
    readings = []
    for _ in range(50):
        host.t += 0.01
        readings.append(clock.boot_s())
    assert all(b > a for a, b in zip(readings, readings[1:], strict=False))  # never still
    # 5 intervals (0.05 s) at the rate, then real time: 0.05 * 20 + 0.45 = 1.45 s
    assert readings[-1] - last == pytest.approx(1.45, abs=0.2)
    clock.observe_boot(int(boot * 1000), host.t)  # it resumes where it stopped
    assert clock.boot_s() - boot < 1.6


def test_clock_reads_unix_time_from_system_time() -> None:
    host = FakeHost()
    clock = MissionClock(host)
    clock.observe_system_time(int(1_767_225_600.5e6), 500, host.t)
    assert clock.has_unix
    assert clock.now() == pytest.approx(1_767_225_600.5)
    assert clock.to_unix_s(1500) == pytest.approx(1_767_225_601.5)
    assert clock.to_boot_s(1_767_225_601.5) == pytest.approx(1.5)


def test_clock_never_runs_backwards_under_arrival_jitter() -> None:
    host = FakeHost()
    clock = MissionClock(host)
    jitter = [0.0, 0.03, 0.001, 0.02, 0.0, 0.04]
    readings = []
    boot0, start = 5.0, host.t
    for i in range(200):
        boot = boot0 + (host.t - start) * 2.0
        clock.observe_boot(int(boot * 1000), host.t + jitter[i % len(jitter)])
        readings.append(clock.now())
        host.t += 0.05
    assert all(b >= a for a, b in zip(readings, readings[1:], strict=False))


def test_clock_without_samples_is_not_synced() -> None:
    clock = MissionClock(FakeHost())
    assert not clock.synced
    assert math.isnan(clock.boot_s())


def test_clock_wait_until_gives_up_at_its_deadline() -> None:
    clock = MissionClock()
    clock.observe_boot(1000)
    assert not clock.wait_until(1e9, timeout_s=0.05)
    assert clock.wait_until(0.5, timeout_s=0.05)


def test_clock_restarts_after_an_autopilot_reboot() -> None:
    host = FakeHost()
    clock = MissionClock(host)
    _feed(clock, host, speedup=1.0, seconds=1.0)
    clock.observe_boot(200, host.t)  # boot time went from ~6 s back to 0.2 s
    assert clock.boot_s() == pytest.approx(0.2)


# -- signing keys ---------------------------------------------------------------------------
def test_signing_key_raw_32_bytes(tmp_path) -> None:
    key = bytes(range(32))
    (tmp_path / "k").write_bytes(key)
    assert load_signing_key(tmp_path / "k") == key


def test_signing_key_hex(tmp_path) -> None:
    key = bytes(range(100, 132))
    (tmp_path / "k").write_text(key.hex().upper() + "\n")
    assert load_signing_key(tmp_path / "k") == key


def test_signing_key_passphrase_is_sha256_like_mavproxy(tmp_path) -> None:
    (tmp_path / "k").write_text("  correct horse battery staple\n")
    assert load_signing_key(tmp_path / "k") == hashlib.sha256(
        b"correct horse battery staple").digest()


def test_signing_key_empty_or_missing_file_is_an_error(tmp_path) -> None:
    (tmp_path / "k").write_text(" \n")
    with pytest.raises(SigningKeyError):
        load_signing_key(tmp_path / "k")
    with pytest.raises(SigningKeyError):
        load_signing_key(tmp_path / "missing")


@settings(max_examples=20)
@given(st.floats(1.5e9, 2e9))
def test_signing_timestamp_counts_10_microseconds_since_2015(unix_s: float) -> None:
    assert signing_timestamp(unix_s) == pytest.approx((unix_s - 1420070400) * 1e5, abs=2)


def test_unknown_vehicle_limits_keep_the_speed_near_the_reference() -> None:
    cfg = GuidanceConfig()  # no speed range, no turn rate: relative band and fallback
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 120.0, 0.0)
    behind = course_speed_command(sp, -5000.0, 0.0, cfg)
    ahead = course_speed_command(sp, 5000.0, 0.0, cfg)
    assert behind.speed_mps == pytest.approx(120.0 * (1 + cfg.speed_band))
    assert ahead.speed_mps == pytest.approx(120.0 * (1 - cfg.speed_band))
    assert behind.accel_limit_mps2 == pytest.approx(behind.speed_mps
                                                    * cfg.fallback_turn_rate_rad_s)


@pytest.mark.parametrize("tau_s", [0.8, 2.9])
def test_course_lag_estimator_recovers_a_first_order_course_hold(tau_s: float) -> None:
    est = CourseLagEstimator(prior_s=1.5)
    course, dt = 0.0, 0.1
    for k in range(600):  # 60 s of alternating course steps of 20 degrees
        cmd = math.radians(20.0) * (1 if (k // 100) % 2 else -1)
        rate = wrap_pi(cmd - course) / tau_s
        est.update(cmd, course, rate, dt)
        course += rate * dt
    assert est.lag_s == pytest.approx(tau_s, rel=0.02)


def test_course_lag_estimator_keeps_its_prior_without_information() -> None:
    est = CourseLagEstimator(prior_s=1.5)
    for _ in range(100):
        est.update(0.3, 0.3, 0.0, 0.1)  # on course: nothing to learn
    assert est.lag_s == 1.5


def test_turn_preview_replaces_the_rate_feed_forward() -> None:
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 20.0, 0.0)  # still straight...
    ahead = Setpoint(2.0, 40.0, 0.0, 0.2, 20.0, 0.1)  # ...but turning in 2 s
    cmd = course_speed_command(sp, 0.0, 0.0, CFG, preview=ahead)
    assert cmd.course_rad == pytest.approx(0.2)


# -- layering --------------------------------------------------------------------------
_LAYERS = {  # module -> layer; a module imports only modules of lower layers
    "transport": 0, "telemetry": 0, "clock": 0, "flavour": 0, "guidance": 0, "config": 0,
    "events": 0, "signing": 0, "streaming": 0, "identity": 0,
    "link": 1,
    "params": 2, "sequences": 3, "flight": 4,
}


def _link_imports(module: str) -> set[str]:
    import ast
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "companion" / "link" / f"{module}.py"
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("companion.link."):
            names.add(str(node.module).rsplit(".", 1)[1])
    return names


@pytest.mark.parametrize("module", sorted(_LAYERS))
def test_link_modules_import_downwards_only(module: str) -> None:
    upward = {m for m in _link_imports(module) if _LAYERS[m] > _LAYERS[module]}
    level = {m for m in _link_imports(module) if _LAYERS[m] == _LAYERS[module] > 0}
    assert not upward and not level, (module, upward | level)


def test_every_link_module_opens_with_a_contract() -> None:
    import importlib

    for module in _LAYERS:
        doc = importlib.import_module(f"companion.link.{module}").__doc__ or ""
        assert len(doc.splitlines()) > 3, module


# -- telemetry intervals and the receive path -------------------------------------------
@pytest.mark.parametrize("rate", [0.5, 1.0, 2.5, 10.0, 20.0])
def test_pose_telemetry_runs_at_its_rate_of_autopilot_time_bounded_in_host_time(
    rate: float,
) -> None:
    cfg = LinkConfig(telemetry_hz=10.0, telemetry_max_host_hz=25.0)
    for flavour in (Flavour.PX4, Flavour.ARDUPILOT):
        ivs = telemetry_intervals_s(cfg, flavour, rate)
        for msg_id in (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                       mavlink2.MAVLINK_MSG_ID_ATTITUDE):
            assert rate / ivs[msg_id] == pytest.approx(min(10.0 * rate, 25.0))
        slow = [iv for mid, iv in ivs.items() if mid not in (
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink2.MAVLINK_MSG_ID_ATTITUDE)]
        assert all(rate / iv <= 2.0 + 1e-9 for iv in slow)


def test_unbounded_telemetry_asks_for_the_autopilot_rates_at_any_speed_up() -> None:
    cfg = LinkConfig(telemetry_hz=10.0, telemetry_max_host_hz=math.inf)
    ivs = telemetry_intervals_s(cfg, Flavour.PX4, 20.0)
    assert ivs[mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == pytest.approx(0.1)


@settings(max_examples=50, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-500.0, 3000.0))
def test_state_position_is_pymap3d_geodetic2enu(dlat: float, dlon: float, dalt: float) -> None:
    home = Geodetic(40.2338, -111.6585, 1400.0)
    lat_e7, lon_e7 = int((home.lat_deg + dlat) * 1e7), int((home.lon_deg + dlon) * 1e7)
    alt_mm = int((home.alt_m + dalt) * 1000)
    state = vehicle_state_from_global_position(
        t_s=0.0, lat_e7=lat_e7, lon_e7=lon_e7, alt_mm=alt_mm, relative_alt_mm=0, vx_cms=0,
        vy_cms=0, vz_cms=0, hdg_cdeg=0, home=home)
    want = pymap3d.geodetic2enu(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3, home.lat_deg,
                                home.lon_deg, home.alt_m)
    assert (state.east_m, state.north_m, state.up_m) == pytest.approx(want, abs=1e-6)


class _ByteStream:
    """A stream :class:`~companion.link.transport.Transport` (TCP-like) fed by the test."""

    datagram = False

    def __init__(self) -> None:
        self.chunks: deque[bytes] = deque()

    def fileno(self) -> int | None:
        return None

    def recv(self) -> bytes:
        try:
            return self.chunks.popleft()
        except IndexError:
            return b""

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass


def _packets(rng: random.Random, n: int) -> tuple[bytes, int, int]:
    """``n`` packets of system 1 (the link's types and others), their bytes and counts."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    out, used, other = bytearray(), 0, 0
    for i in range(n):
        if rng.random() < 0.5:
            msg = mav.global_position_int_encode(i, 402338000 + i, -1116585000, 1500000,
                                                 100000, 100, -50, 0, 9000)
            used += 1
        else:
            msg = mav.gps_raw_int_encode(i, 3, 402338000, -1116585000, 1500000, 100, 100, 0,
                                         0, 10)
            other += 1
        out += msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
    return bytes(out), used, other


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_packets_split_anywhere_on_a_stream_are_each_decoded_or_filtered_once(seed: int) -> None:
    rng = random.Random(seed)
    data, used, other = _packets(rng, 60)
    transport = _ByteStream()
    cuts = sorted(rng.sample(range(1, len(data)), 25))
    transport.chunks.extend(data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)],
                                                      strict=True))
    link = Link(transport, 1, home=Geodetic(40.2338, -111.6585, 1400.0))
    try:
        assert wait_until(lambda: link.counters.rx_messages + link.counters.rx_filtered
                          >= used + other, 5.0)
        counters = link.counters
        assert (counters.rx_messages, counters.rx_filtered) == (used, other)
        assert counters.rx_corrupt == counters.rx_unknown == 0
        assert link.state is not None
    finally:
        link.close(hand_back=False)


def test_a_corrupt_packet_of_an_unused_type_is_counted_corrupt_not_filtered() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    bad = bytearray(mav.gps_raw_int_encode(0, 3, 1, 2, 3, 4, 5, 6, 7, 8).pack(mav))
    bad[-3] ^= 0xFF
    good = mav.gps_raw_int_encode(0, 3, 1, 2, 3, 4, 5, 6, 7, 8).pack(mav)
    transport = _ByteStream()
    transport.chunks.append(bytes(bad) + bytes(good))
    link = Link(transport, 1, home=Geodetic(40.2338, -111.6585, 1400.0))
    try:
        assert wait_until(lambda: link.counters.rx_filtered >= 1, 5.0)
        assert link.counters.rx_corrupt == 1
    finally:
        link.close(hand_back=False)


@pytest.mark.parametrize("rate", [0.5, 1.0, 4.0, 10.0, 40.0])
def test_stamped_setpoints_are_bounded_in_host_time_but_never_below_their_floor(
    rate: float,
) -> None:
    cfg = LinkConfig(rate_hz=20.0, stamped_max_host_hz=50.0, stamped_min_hz=5.0)
    per_autopilot_s = 1.0 / (stream_period_s(cfg, Flavour.PX4, rate) * rate)
    assert 5.0 - 1e-9 <= per_autopilot_s <= 20.0 + 1e-9
    assert per_autopilot_s * rate <= max(50.0, 5.0 * rate) + 1e-9


def test_the_ardupilot_course_law_keeps_its_rate_up_to_the_host_cap() -> None:
    cfg = LinkConfig(rate_hz=20.0, max_host_rate_hz=200.0)
    assert 1.0 / stream_period_s(cfg, Flavour.ARDUPILOT, 10.0) == pytest.approx(200.0)
    assert 1.0 / stream_period_s(cfg, Flavour.ARDUPILOT, 1.0) == pytest.approx(20.0)
