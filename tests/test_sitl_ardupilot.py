"""What real ArduPlane taught, in the SITL's ``ardupilot`` flavour (and PX4's parameters).

Black box over real UDP sockets with a pymavlink client: the PARAM protocol, take-off
levelling off at TKOFF_ALT, one system id per instance, roll-limited turns and the TECS
speed lag in GUIDED.  Waiting is for a condition with a deadline, never a sleep.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega

from sim.autopilot import ARDUPLANE_MODES
from sim.autopilot.ardupilot import Guided
from sim.client import MavClient
from sim.server import SitlConfig, SitlServer, VehicleSpec
from sim.vehicle import G_MPS2, VehicleParams, VehicleState
from tests.conftest import ardupilot_take_off, wait_until

M = ardupilotmega
GUIDED = ARDUPLANE_MODES["GUIDED"]
REL_ALT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


@contextmanager
def sitl_client(**kw: Any) -> Iterator[tuple[SitlServer, MavClient]]:
    kw.setdefault("base_port", 0)
    kw.setdefault("tcp_base_port", None)
    kw.setdefault("speedup", 10.0)
    kw.setdefault("flavor", "ardupilot")
    kw.setdefault("guided_lags", True)  # ArduPlane's roll and TECS lags, as measured
    kw.setdefault("vehicles", len(kw.get("specs", ())) or 1)
    index = kw.pop("index", 0)
    with SitlServer(SitlConfig(**kw)).running() as server:
        ep = server.endpoints[index]
        with MavClient(ep.host, ep.udp_port) as c:
            c.wait("HEARTBEAT", timeout_s=5.0)
            yield server, c


def _read(c: MavClient, name: str = "", index: int = -1) -> Any:
    c.send(c.mav.param_request_read_encode(0, 1, name.encode(), index))
    want = name if index < 0 else None
    return c.wait("PARAM_VALUE", lambda p: want is None or p.param_id == want)


def _set(c: MavClient, name: str, value: float) -> Any:
    c.send(c.mav.param_set_encode(0, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
    return c.wait("PARAM_VALUE", lambda p: p.param_id == name)


def _guided(c: MavClient) -> None:
    c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, GUIDED)
    assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED


def _heading(c: MavClient, compass_deg: float, accel_mps2: float) -> None:
    c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_HEADING, REL_ALT,
                  (M.HEADING_TYPE_COURSE_OVER_GROUND, compass_deg, accel_mps2, 0.0))  # fmt: skip
    assert c.ack(M.MAV_CMD_GUIDED_CHANGE_HEADING) == M.MAV_RESULT_ACCEPTED


def _sim_until(server: SitlServer, c: MavClient, t_s: float, timeout_s: float = 30.0) -> None:
    """Wait for sim time ``t_s``, reading (and dropping) telemetry as fast as it comes."""

    def reached() -> bool:
        c.recv(0.01)
        return server.sim_time_s >= t_s

    assert wait_until(reached, timeout_s, poll_s=0.0)


def _attitudes(c: MavClient, t0_s: float, t1_s: float) -> list[tuple[float, Any]]:
    """(sim seconds since t0, ATTITUDE) of the ATTITUDE messages stamped in [t0, t1]."""
    out = []
    while True:
        a = c.wait("ATTITUDE", timeout_s=10.0)
        t = a.time_boot_ms * 1e-3
        if t >= t0_s:
            out.append((t - t0_s, a))
        if t >= t1_s:
            return out


# ---------------------------------------------------------------------- PARAM protocol
def test_param_request_read_by_name_answers_param_value_as_real32():
    with sitl_client() as (_, c):
        p = _read(c, "TKOFF_ALT")
        assert p.param_value == pytest.approx(50.0)
        assert p.param_type == M.MAV_PARAM_TYPE_REAL32


def test_param_request_read_by_index_answers_the_entry_of_the_list_at_that_index():
    with sitl_client() as (_, c):
        by_name = _read(c, "WP_LOITER_RAD")
        by_index = _read(c, index=by_name.param_index)
        assert by_index.param_id == "WP_LOITER_RAD"
        assert by_index.param_value == pytest.approx(by_name.param_value)


def test_param_request_list_sends_every_parameter_once_with_count_and_index():
    with sitl_client() as (_, c):
        c.send(c.mav.param_request_list_encode(0, 1))
        first = c.wait("PARAM_VALUE")
        got = {first.param_index: first.param_id}
        while len(got) < first.param_count:
            p = c.wait("PARAM_VALUE")
            got[p.param_index] = p.param_id
        assert sorted(got) == list(range(first.param_count))
        for name in ("SYSID_THISMAV", "AIRSPEED_MIN", "AIRSPEED_MAX", "ARSPD_FBW_MIN",
                     "ROLL_LIMIT_DEG", "LIM_ROLL_CD", "TKOFF_ALT", "WP_LOITER_RAD"):  # fmt: skip
            assert name in got.values()


def test_param_set_is_echoed_with_param_value_and_read_back():
    with sitl_client() as (_, c):
        assert _set(c, "TKOFF_ALT", 80.0).param_value == pytest.approx(80.0)
        assert _read(c, "TKOFF_ALT").param_value == pytest.approx(80.0)


def test_param_set_of_an_unknown_name_is_not_answered():
    with sitl_client() as (_, c):
        c.send(c.mav.param_set_encode(0, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32))
        with pytest.raises(TimeoutError):
            c.wait("PARAM_VALUE", timeout_s=0.5)


def test_pre_4_5_param_names_read_and_set_the_same_values():
    with sitl_client() as (_, c):
        roll = _read(c, "ROLL_LIMIT_DEG").param_value
        lim_roll_cd = _read(c, "LIM_ROLL_CD")
        assert lim_roll_cd.param_value == pytest.approx(round(100.0 * roll))
        assert lim_roll_cd.param_type == M.MAV_PARAM_TYPE_INT16
        _set(c, "ARSPD_FBW_MIN", 16.0)
        assert _read(c, "AIRSPEED_MIN").param_value == pytest.approx(16.0)


def test_airspeed_and_roll_limit_params_are_those_of_the_vehicle():
    params = VehicleParams(speed_min_mps=15.0, speed_max_mps=35.0,
                           turn_rate_max_rad_s=math.radians(15.0))  # fmt: skip
    with sitl_client(specs=(VehicleSpec(params),)) as (_, c):
        assert _read(c, "AIRSPEED_MIN").param_value == pytest.approx(15.0)
        assert _read(c, "AIRSPEED_MAX").param_value == pytest.approx(35.0)
        assert _read(c, "ARSPD_FBW_MAX").param_value == pytest.approx(35.0)
        # tan(phi) = V omega / g at the top speed (35 m/s): its turns at every speed
        phi = math.degrees(math.atan(35.0 * math.radians(15.0) / G_MPS2))
        assert _read(c, "ROLL_LIMIT_DEG").param_value == pytest.approx(phi, abs=1e-3)


def test_px4_params_are_those_of_the_vehicle_with_its_sysid_as_int32():
    with sitl_client(flavor="px4", vehicles=2, base_sysid=5, index=1) as (_, c):
        assert _read(c, "FW_AIRSPD_MIN").param_value == pytest.approx(18.0)
        assert _read(c, "FW_AIRSPD_MAX").param_value == pytest.approx(28.0)
        phi = math.degrees(math.atan(28.0 * math.radians(10.0) / G_MPS2))  # at the top speed
        assert _read(c, "FW_R_LIM").param_value == pytest.approx(phi, abs=1e-3)
        assert _read(c, "MIS_TAKEOFF_ALT").param_value == pytest.approx(100.0)
        sysid = _read(c, "MAV_SYS_ID")
        assert sysid.param_type == M.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 6  # bytewise


def test_px4_int32_param_set_bytewise_is_echoed_bytewise():
    with sitl_client(flavor="px4") as (_, c):
        bits = struct.unpack("<f", struct.pack("<i", 9))[0]
        c.send(c.mav.param_set_encode(0, 1, b"MAV_SYS_ID", bits, M.MAV_PARAM_TYPE_INT32))
        echo = c.wait("PARAM_VALUE", lambda p: p.param_id == "MAV_SYS_ID")
        assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 9


# ---------------------------------------------------------------------- system ids
def test_sysid_param_follows_the_sysid_base_of_the_instance():
    with sitl_client(vehicles=3, base_sysid=20, index=2) as (_, c):
        assert c.wait("HEARTBEAT").get_srcSystem() == 22
        assert _read(c, "SYSID_THISMAV").param_value == pytest.approx(22.0)


def test_sysid_param_follows_a_vehicle_own_sysid():
    specs = (VehicleSpec(sysid=42), VehicleSpec(VehicleParams(), VehicleState(east_m=200.0)))
    with sitl_client(specs=specs) as (server, c):
        assert [e.sysid for e in server.endpoints] == [42, 2]
        assert _read(c, "SYSID_THISMAV").param_value == pytest.approx(42.0)


# ---------------------------------------------------------------------- take-off
def test_takeoff_levels_off_at_tkoff_alt_whatever_the_mission_altitude():
    with sitl_client(speedup=20.0, prearm_delay_s=0.5) as (server, c):
        assert server.autopilots[0].params.altitude_m == 100.0
        ardupilot_take_off(c)
        _sim_until(server, c, server.sim_time_s + 20.0)
        gp = c.wait("GLOBAL_POSITION_INT")
        assert gp.relative_alt * 1e-3 == pytest.approx(50.0, abs=1.0)
        assert server.autopilots[0].mode_name() == "TAKEOFF"


def test_takeoff_levels_off_at_a_tkoff_alt_set_before_it():
    with sitl_client(speedup=20.0, prearm_delay_s=0.5) as (server, c):
        _set(c, "TKOFF_ALT", 70.0)
        ardupilot_take_off(c)
        gp = c.wait("GLOBAL_POSITION_INT")
        assert gp.relative_alt * 1e-3 == pytest.approx(70.0, abs=1.5)


def test_guided_change_altitude_after_takeoff_climbs_to_the_mission_altitude():
    with sitl_client(speedup=20.0, prearm_delay_s=0.5) as (server, c):
        ardupilot_take_off(c)
        _guided(c)
        c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_ALTITUDE, REL_ALT, z=100.0)
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_ALTITUDE) == M.MAV_RESULT_ACCEPTED
        gp = c.wait("GLOBAL_POSITION_INT", lambda g: g.relative_alt > 99_000, timeout_s=10.0)
        assert gp.relative_alt * 1e-3 == pytest.approx(100.0, abs=1.0)


# ---------------------------------------------------------------------- L1 / TECS lags
def test_heading_command_turns_at_the_rate_of_the_roll_limit():
    # ROLL_LIMIT_DEG 15 at 23 m/s: g tan(15 deg) / V = 0.114 rad/s, below the airframe's
    # 10 deg/s (0.175 rad/s)
    with sitl_client(airborne=True, guided_timeout_s=0.0) as (server, c):
        _set(c, "ROLL_LIMIT_DEG", 15.0)
        _guided(c)
        _heading(c, 250.0, 20.0)  # a left turn of 110 deg from the loiter's right turn
        t0 = server.sim_time_s
        samples = _attitudes(c, t0 + 5.0, t0 + 8.0)  # banked in: 5 roll time constants
        rate = G_MPS2 * math.tan(math.radians(15.0)) / 23.0
        for _, a in samples:
            assert abs(a.yawspeed) == pytest.approx(rate, rel=0.03)
            assert abs(math.degrees(a.roll)) == pytest.approx(15.0, abs=0.5)


def test_heading_command_banks_in_over_the_roll_time_constant():
    with sitl_client(airborne=True, guided_timeout_s=0.0) as (server, c):
        _guided(c)
        _heading(c, 0.0, 20.0)  # north, settle there first
        _sim_until(server, c, server.sim_time_s + 30.0)
        # the bank it can hold: the roll limit, or the turn-rate limit's bank at its speed
        p = VehicleParams()
        flown = math.degrees(math.atan(p.speed_cruise_mps * p.turn_rate_max_rad_s / G_MPS2))
        demand_deg = _read(c, "ROLL_LIMIT_DEG").param_value
        limit_deg = min(demand_deg, flown)
        _heading(c, 240.0, 20.0)
        t0 = server.sim_time_s
        samples = _attitudes(c, t0, t0 + 5.0)
        tau = p.roll_time_constant_s  # 0.5 s, ArduPlane's RLL2SRV_TCONST
        early = [abs(math.degrees(a.roll)) for t, a in samples if 0.05 <= t <= 0.5 * tau]
        late = [abs(math.degrees(a.roll)) for t, a in samples if t >= 8.0 * tau]
        # first order: 1 - exp(-0.5) = 39 % of the limit at half the time constant
        assert early and max(early) < 0.45 * demand_deg
        assert late and min(late) > 0.97 * limit_deg


def _roll_target(c: MavClient, roll_deg: float, type_mask: int) -> None:
    half = math.radians(roll_deg) / 2.0
    c.send(c.mav.set_attitude_target_encode(0, 1, 1, type_mask,
                                            [math.cos(half), math.sin(half), 0.0, 0.0],
                                            0.0, 0.0, 0.0, 0.0))  # fmt: skip


#: roll only, as ArduPlane reads it: roll rate "used", attitude, pitch/yaw rates, throttle not
ROLL_ONLY = (M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
             | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
             | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
             | M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)  # fmt: skip


def test_attitude_target_roll_is_flown_in_guided_over_a_heading_command():
    with sitl_client(airborne=True, guided_timeout_s=0.0) as (server, c):
        _guided(c)
        _heading(c, 0.0, 20.0)
        t0 = server.sim_time_s
        while server.sim_time_s < t0 + 6.0:  # streamed: a right bank of 20 degrees
            _roll_target(c, 20.0, ROLL_ONLY)
            _sim_until(server, c, server.sim_time_s + 0.2)
        a = c.wait("ATTITUDE")
        assert math.degrees(a.roll) == pytest.approx(20.0, abs=0.5)
        assert a.yawspeed > 0.0  # clockwise: a right turn


def test_attitude_target_roll_lapses_after_three_seconds_to_the_heading_command():
    with sitl_client(airborne=True, guided_timeout_s=0.0) as (server, c):
        _guided(c)
        _heading(c, 180.0, 0.0)  # barely turns (param3 floored at 0.05 m/s^2)
        _roll_target(c, -30.0, ROLL_ONLY)
        t0 = server.sim_time_s
        _sim_until(server, c, t0 + 2.5)
        assert math.degrees(c.wait("ATTITUDE").roll) < -20.0
        _sim_until(server, c, t0 + 9.0)
        assert abs(math.degrees(c.wait("ATTITUDE").roll)) < 1.0


def test_attitude_target_without_roll_bits_is_ignored():
    # every attitude bit ignored and the roll rate too: ArduPlane forces nothing
    with sitl_client(airborne=True, guided_timeout_s=0.0) as (server, c):
        _guided(c)
        _heading(c, 180.0, 0.0)
        ap = server.autopilots[0]
        before = ap.counters.setpoints_ignored
        _roll_target(c, 30.0, ROLL_ONLY | M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE)
        wait_until(lambda: ap.counters.setpoints_ignored > before, 5.0)
        assert not isinstance(ap.mode, Guided) or ap.mode.forced_bank_rad(ap) is None


def test_heading_command_without_an_acceleration_limit_barely_turns():
    # ArduPlane floors 43002's param3 at 0.05 m/s^2: a bank of atan(0.05 / g) = 0.3 deg
    with sitl_client(airborne=True, guided_timeout_s=0.0) as (server, c):
        _guided(c)
        _heading(c, 180.0, 0.0)
        t0 = server.sim_time_s
        samples = _attitudes(c, t0 + 6.0, t0 + 8.0)  # the loiter's bank has died out
        assert max(abs(math.degrees(a.roll)) for _, a in samples) < 0.35


def test_speed_command_is_followed_with_the_tecs_time_constant():
    with sitl_client(airborne=True, guided_timeout_s=0.0) as (server, c):
        _guided(c)
        ap = server.autopilots[0]
        v0 = ap.state.speed_mps
        c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_SPEED, REL_ALT,
                      (M.SPEED_TYPE_AIRSPEED, 27.0, 0.0, 0.0))  # fmt: skip
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_SPEED) == M.MAV_RESULT_ACCEPTED
        t0 = server.sim_time_s
        tau = ap.params.speed_time_constant_s
        _sim_until(server, c, t0 + tau)
        assert ap.state.speed_mps == pytest.approx(v0 + (27.0 - v0) * (1 - math.exp(-1)), abs=0.2)
        _sim_until(server, c, t0 + 6.0 * tau)
        assert ap.state.speed_mps == pytest.approx(27.0, abs=0.05)


def test_speed_command_outside_the_airspeed_params_fails():
    with sitl_client(airborne=True, guided_timeout_s=0.0) as (_, c):
        _guided(c)
        _set(c, "AIRSPEED_MAX", 25.0)
        c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_SPEED, REL_ALT,
                      (M.SPEED_TYPE_AIRSPEED, 27.0, 0.0, 0.0))  # fmt: skip
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_SPEED) == M.MAV_RESULT_FAILED


@pytest.mark.parametrize("how", ["vehicle_params", "config"])
def test_lags_off_the_plane_turns_at_its_airframe_limit_at_once(how: str):
    params = VehicleParams()
    if how == "vehicle_params":
        params = VehicleParams(roll_time_constant_s=0.0, speed_time_constant_s=0.0)
    spec = VehicleSpec(params, VehicleState(heading_rad=math.pi / 2))
    with sitl_client(airborne=True, guided_timeout_s=0.0, specs=(spec,),
                     guided_lags=how != "config") as (server, c):  # fmt: skip
        _guided(c)
        _heading(c, 180.0, 0.0)
        t0 = server.sim_time_s
        samples = _attitudes(c, t0 + 0.3, t0 + 2.0)
        assert all(abs(a.yawspeed) == pytest.approx(params.turn_rate_max_rad_s, rel=1e-3)
                   for _, a in samples)  # fmt: skip
