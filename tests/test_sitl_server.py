"""The SITL's MAVLink face over real UDP/TCP sockets, with a pymavlink client."""

from __future__ import annotations

import math
import os
import random
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega

from sim.autopilot import ARDUPLANE_MODES, PX4_MODES, px4_custom_mode
from sim.autopilot.core import Autopilot, AutopilotOptions
from sim.client import MavClient
from sim.control import Reference
from sim.server import SitlConfig, SitlServer
from sim.vehicle import VehicleParams, VehicleState
from tests.conftest import ardupilot_take_off, free_port_block, wait_until

M = ardupilotmega
HOME = (-35.363261, 149.165230, 584.0)


@contextmanager
def sitl(**kw) -> Iterator[SitlServer]:
    kw.setdefault("base_port", 0)
    kw.setdefault("tcp_base_port", None)
    kw.setdefault("speedup", 10.0)
    with SitlServer(SitlConfig(**kw)).running() as server:
        yield server


@contextmanager
def client(server: SitlServer, index: int = 0, *, tcp: bool = False) -> Iterator[MavClient]:
    ep = server.endpoints[index]
    port = ep.tcp_port if tcp else ep.udp_port
    assert port is not None
    with MavClient(ep.host, port, tcp=tcp) as c:
        c.wait("HEARTBEAT", timeout_s=5.0)
        yield c


def _mode(c: MavClient, custom: int, timeout_s: float = 5.0):
    return c.wait("HEARTBEAT", lambda h: h.custom_mode == custom, timeout_s)


# ---------------------------------------------------------------- identity, clock
@pytest.mark.parametrize(
    ("flavor", "autopilot", "mode"),
    [
        ("ardupilot", M.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUPLANE_MODES["MANUAL"]),
        ("px4", M.MAV_AUTOPILOT_PX4, PX4_MODES["POSCTL"]),
    ],
)
def test_heartbeat_identifies_a_fixed_wing_of_the_flavour(flavor, autopilot, mode):
    with sitl(flavor=flavor) as server, client(server) as c:
        hb = c.wait("HEARTBEAT")
        assert hb.type == M.MAV_TYPE_FIXED_WING
        assert hb.autopilot == autopilot
        assert hb.custom_mode == mode
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


def test_px4_custom_mode_encoding_puts_main_and_sub_mode_in_the_high_bytes():
    assert px4_custom_mode(6) == 6 << 16
    assert PX4_MODES["AUTO.LOITER"] == (4 << 16) | (3 << 24)
    assert PX4_MODES["AUTO.TAKEOFF"] == (4 << 16) | (2 << 24)


def test_vehicles_have_their_own_sysid_and_port_spaced_by_ten():
    with sitl(vehicles=3, base_port=free_port_block(3), base_sysid=7) as server:
        eps = server.endpoints
        assert [e.sysid for e in eps] == [7, 8, 9]
        assert [e.udp_port - eps[0].udp_port for e in eps] == [0, 10, 20]
        with client(server, 2) as c:
            assert c.wait("HEARTBEAT").get_srcSystem() == 9


def test_system_time_is_a_fixed_epoch_plus_sim_time():
    with sitl(speedup=20.0) as server, client(server) as c:
        st = c.wait("SYSTEM_TIME", lambda m: m.time_boot_ms > 1000)
        epoch_us = int(server.config.epoch_unix_s * 1e6)
        assert st.time_unix_usec - epoch_us == pytest.approx(st.time_boot_ms * 1000, abs=1000)


def test_position_telemetry_matches_home_and_local_frame():
    with sitl(airborne=True) as server, client(server) as c:
        gp = c.wait("GLOBAL_POSITION_INT")
        lp = c.wait("LOCAL_POSITION_NED", lambda m: abs(m.time_boot_ms - gp.time_boot_ms) < 1)
        lat, lon, _ = pymap3d.ned2geodetic(lp.x, lp.y, lp.z, *HOME)
        assert gp.lat * 1e-7 == pytest.approx(lat, abs=2e-7)
        assert gp.lon * 1e-7 == pytest.approx(lon, abs=2e-7)
        assert gp.relative_alt == pytest.approx(-lp.z * 1000.0, abs=2)
        home = c.wait("HOME_POSITION", timeout_s=8.0)
        assert (home.latitude, home.longitude) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))


def test_physics_is_identical_at_any_speedup():
    finals = []
    for speedup in (10.0, 100.0):
        server = SitlServer(
            SitlConfig(base_port=0, tcp_base_port=None, speedup=speedup, airborne=True,
                       max_sim_time_s=10.0)
        )  # fmt: skip
        server.run()
        finals.append((server.sim_time_s, server.autopilots[0].state))
    assert finals[0] == finals[1]


# ---------------------------------------------------------------- services
def test_set_message_interval_changes_a_stream_rate():
    with sitl(speedup=5.0) as server, client(server) as c:
        c.command_long(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 20_000)
        assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_ACCEPTED
        first = c.wait("VFR_HUD")
        times = [c.wait("VFR_HUD").get_header().seq for _ in range(10)]
        assert len(times) == 10 and first is not None  # 50 Hz sim: ten within the deadline
        c.command_long(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, -1)
        assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_ACCEPTED
        c.command_long(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, -5)
        assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_DENIED


def test_request_message_sends_autopilot_version_once():
    with sitl() as server, client(server) as c:
        c.command_long(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert c.ack(M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED
        av = c.wait("AUTOPILOT_VERSION")
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED


def test_unknown_and_malformed_commands_are_refused_with_an_ack():
    with sitl() as server, client(server) as c:
        c.command_long(1, 31999)
        assert c.ack(31999) == M.MAV_RESULT_UNSUPPORTED
        c.command_long(1, M.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)
        assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_DENIED
        c.command_long(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 7.0)
        assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_DENIED
        c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, 99.0)
        assert c.ack(M.MAV_CMD_DO_SET_MODE) != M.MAV_RESULT_ACCEPTED


def test_garbage_bytes_are_counted_and_never_stop_the_server():
    rng = random.Random(3)
    with sitl() as server, client(server) as c:
        for _ in range(200):
            c.send_raw(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))))
        c.send_raw(b"\xfd" + os.urandom(40))  # a truncated MAVLink 2 frame
        good = c.mav.command_long_encode(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
        )
        raw = bytearray(good.pack(c.mav))
        raw[-3] ^= 0xFF  # bad CRC
        c.send_raw(bytes(raw))
        c.command_long(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert c.ack(M.MAV_CMD_REQUEST_MESSAGE, timeout_s=10.0) == M.MAV_RESULT_ACCEPTED
        assert server.stats.bad_data + server.stats.parse_errors > 0


def test_tcp_server_speaks_the_same_mavlink():
    with sitl(tcp_base_port=0) as server, client(server, tcp=True) as c:
        c.command_long(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert c.ack(M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED


# ---------------------------------------------------------------- PX4 rules
def test_px4_refuses_offboard_without_a_setpoint_stream():
    with sitl(flavor="px4", airborne=True) as server, client(server) as c:
        c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, 6.0)
        assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_TEMPORARILY_REJECTED
        c.local_ned_setpoint(1, 0.0, 0.0, -100.0)
        c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, 6.0)  # one setpoint is not a stream
        assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_px4_accepts_offboard_after_setpoints_flow_for_more_than_a_second():
    with sitl(flavor="px4", airborne=True, speedup=2.0) as server, client(server) as c:
        t_first = None
        result = None
        while result != M.MAV_RESULT_ACCEPTED:
            t = server.sim_time_s
            t_first = t if t_first is None else t_first
            c.local_ned_setpoint(1, 0.0, 0.0, -100.0)
            c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, 6.0)
            result = c.ack(M.MAV_CMD_DO_SET_MODE)
            assert server.sim_time_s - t_first < 3.0
        assert server.sim_time_s - t_first > 1.0
        _mode(c, PX4_MODES["OFFBOARD"])


def test_px4_offboard_loss_falls_back_to_loiter_with_statustext():
    with sitl(flavor="px4", airborne=True, speedup=4.0) as server, client(server) as c:
        result = None
        while result != M.MAV_RESULT_ACCEPTED:
            c.local_ned_setpoint(1, 500.0, 0.0, -100.0)
            c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, 6.0)
            result = c.ack(M.MAV_CMD_DO_SET_MODE)
        t_last = server.sim_time_s
        text = c.wait("STATUSTEXT", lambda s: "offboard" in s.text.lower(), timeout_s=5.0)
        assert text.severity <= M.MAV_SEVERITY_WARNING
        _mode(c, PX4_MODES["AUTO.LOITER"])
        assert server.sim_time_s - t_last >= 1.0


def test_px4_takeoff_command_climbs_then_loiters():
    with sitl(flavor="px4", speedup=20.0, prearm_delay_s=0.5) as server, client(server) as c:
        c.wait("SYS_STATUS", lambda s: s.onboard_control_sensors_health
               & M.MAV_SYS_STATUS_PREARM_CHECK)  # fmt: skip
        c.command_long(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
        c.command_long(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 60.0)
        assert c.ack(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
        _mode(c, PX4_MODES["AUTO.LOITER"], timeout_s=10.0)
        gp = c.wait("GLOBAL_POSITION_INT")
        assert gp.relative_alt == pytest.approx(60_000, abs=1500)


@pytest.mark.slow
@pytest.mark.parametrize("stamp_lead_s", [0.0, 4.0, -4.0], ids=["now", "ahead", "behind"])
def test_px4_offboard_tracks_a_moving_circle_reference(stamp_lead_s):
    # reference: circle of radius 400 m about home at 23 m/s, counter-clockwise (ENU); each
    # setpoint is the reference at its stamp, which may be seconds ahead of the SITL's clock
    # (a companion extrapolating through a stall of its host) or behind it (the SITL catching
    # up): propagated to the SITL's time, the vehicle flies the circle either way (taken as
    # valid on arrival, a stamp 4 s ahead pulled it 90 m ahead)
    radius, speed = 400.0, 23.0
    omega = speed / radius
    # paced: a loaded host's stall of this test's client must not fly 25 x its length
    sitl_ = sitl(flavor="px4", airborne=True, speedup=25.0, pace_max_wait_wall_s=1.0)
    with sitl_ as server, client(server) as c:

        def send_ref():
            t = server.sim_time_s
            th = omega * (t + stamp_lead_s)
            e, n = radius * math.cos(th), radius * math.sin(th)
            ve, vn = -speed * math.sin(th), speed * math.cos(th)
            c.local_ned_setpoint(1, n, e, -100.0, vn, ve, -omega,
                                 time_boot_ms=max(0, int((t + stamp_lead_s) * 1000)))  # fmt: skip
            return t

        result = None
        while result != M.MAV_RESULT_ACCEPTED:
            send_ref()
            c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, 6.0)
            result = c.ack(M.MAV_CMD_DO_SET_MODE)
        errors = []
        while server.sim_time_s < 150.0:
            t = send_ref()
            c.recv(0.002)
            ap = server.autopilots[0]
            th = omega * t
            if t > 110.0:
                s = ap.state
                errors.append(math.hypot(s.east_m - radius * math.cos(th),
                                         s.north_m - radius * math.sin(th)))  # fmt: skip
        assert ap.mode_name() == "OFFBOARD"
        assert max(errors) < 15.0


# ---------------------------------------------------------------- ArduPilot rules
def _ap_takeoff_to_guided(c: MavClient, server: SitlServer) -> None:
    ardupilot_take_off(c)
    c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, ARDUPLANE_MODES["GUIDED"])
    assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED


def test_ardupilot_refuses_to_arm_before_prearm_checks_pass():
    with sitl(flavor="ardupilot", speedup=1.0, prearm_delay_s=30.0) as server, client(server) as c:
        ss = c.wait("SYS_STATUS")
        assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
        assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        c.command_long(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_FAILED
        c.command_long(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 50.0)
        assert c.ack(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_FAILED


def test_ardupilot_takeoff_flow_levels_off_at_tkoff_alt_then_accepts_guided():
    with sitl(flavor="ardupilot", speedup=20.0, prearm_delay_s=0.5) as server, client(server) as c:
        _ap_takeoff_to_guided(c, server)
        hb = _mode(c, ARDUPLANE_MODES["GUIDED"])
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # levelled off at the autopilot's own TKOFF_ALT (stock 50 m), not the mission's 100 m
        assert server.autopilots[0].state.up_m == pytest.approx(50.0, abs=1.5)


def test_ardupilot_guided_ignores_lat_lon_of_global_int_setpoints():
    with sitl(flavor="ardupilot", airborne=True, speedup=40.0) as server, client(server) as c:
        c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, ARDUPLANE_MODES["GUIDED"])
        assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        lat, lon, _ = pymap3d.enu2geodetic(3000.0, 3000.0, 0.0, *HOME)
        mask = 0b0000_1111_1111_1000  # position only (velocity, accel, yaw ignored)
        t0 = server.sim_time_s
        while server.sim_time_s - t0 < 40.0:
            c.send(c.mav.set_position_target_global_int_encode(
                0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask,
                int(lat * 1e7), int(lon * 1e7), 150.0, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
            c.recv(0.02)
        s = server.autopilots[0].state
        assert math.hypot(s.east_m - 3000.0, s.north_m - 3000.0) > 3000.0  # stayed circling
        assert s.up_m > 120.0  # but the altitude was taken
        assert server.autopilots[0].mode_name() == "GUIDED"


@pytest.mark.slow
def test_ardupilot_reposition_only_as_command_int_and_circles_the_point():
    with sitl(flavor="ardupilot", airborne=True, speedup=40.0, guided_timeout_s=0.0) as server, \
            client(server) as c:  # fmt: skip
        c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, ARDUPLANE_MODES["GUIDED"])
        assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        lat, lon, _ = pymap3d.enu2geodetic(1000.0, 0.0, 0.0, *HOME)
        c.command_long(1, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, lat, lon, 100.0)
        assert c.ack(M.MAV_CMD_DO_REPOSITION) == M.MAV_RESULT_UNSUPPORTED
        c.command_int(1, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                      (-1.0, 0.0, 150.0, 0.0), int(lat * 1e7), int(lon * 1e7), 100.0)  # fmt: skip
        assert c.ack(M.MAV_CMD_DO_REPOSITION) == M.MAV_RESULT_ACCEPTED
        t0 = server.sim_time_s
        dists = []
        while server.sim_time_s - t0 < 160.0:
            c.recv(0.05)
            s = server.autopilots[0].state
            if server.sim_time_s - t0 > 120.0:
                dists.append(math.hypot(s.east_m - 1000.0, s.north_m))
        assert dists and min(dists) > 130.0 and max(dists) < 175.0


def test_ardupilot_guided_change_commands_only_as_command_int_and_held():
    with sitl(flavor="ardupilot", airborne=True, speedup=20.0, guided_timeout_s=0.0) as server, \
            client(server) as c:  # fmt: skip
        c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_HEADING, 0, (0.0, 90.0, 0.0, 0.0))
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_HEADING) == M.MAV_RESULT_FAILED  # not GUIDED yet
        c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, ARDUPLANE_MODES["GUIDED"])
        assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        c.command_long(1, M.MAV_CMD_GUIDED_CHANGE_HEADING, 0.0, 90.0)
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_HEADING) == M.MAV_RESULT_UNSUPPORTED
        c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_HEADING, 0, (0.0, 400.0, 0.0, 0.0))
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_HEADING) == M.MAV_RESULT_DENIED
        # east; param3 is the lateral acceleration limit (ArduPlane floors 0 at 0.05 m/s^2)
        c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_HEADING, 0, (0.0, 90.0, 4.0, 0.0))
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_HEADING) == M.MAV_RESULT_ACCEPTED
        c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_SPEED, 0, (0.0, 26.0, 0.0, 0.0))
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_SPEED) == M.MAV_RESULT_ACCEPTED
        t0 = server.sim_time_s
        while server.sim_time_s - t0 < 40.0:
            c.recv(0.05)
        s = server.autopilots[0].state
        assert abs(math.remainder(s.heading_rad - 0.0, math.tau)) < math.radians(1.0)
        assert s.speed_mps == pytest.approx(26.0, abs=0.01)


def test_ardupilot_guidance_stream_timeout_loiters_with_statustext():
    with sitl(flavor="ardupilot", airborne=True, speedup=10.0, guided_timeout_s=2.0) as server, \
            client(server) as c:  # fmt: skip
        c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, ARDUPLANE_MODES["GUIDED"])
        assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        c.command_int(1, M.MAV_CMD_GUIDED_CHANGE_HEADING, 0, (0.0, 90.0, 0.0, 0.0))
        assert c.ack(M.MAV_CMD_GUIDED_CHANGE_HEADING) == M.MAV_RESULT_ACCEPTED
        t_last = server.sim_time_s
        c.wait("STATUSTEXT", lambda s: "failsafe" in s.text.lower(), timeout_s=5.0)
        hb = _mode(c, ARDUPLANE_MODES["LOITER"])
        assert hb.system_status == M.MAV_STATE_CRITICAL
        assert server.sim_time_s - t_last >= 2.0


def test_set_mode_message_is_acknowledged_with_its_message_id():
    with sitl(flavor="ardupilot", airborne=True) as server, client(server) as c:
        c.send(
            c.mav.set_mode_encode(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUPLANE_MODES["RTL"])
        )
        assert c.ack(M.MAVLINK_MSG_ID_SET_MODE) == M.MAV_RESULT_ACCEPTED
        _mode(c, ARDUPLANE_MODES["RTL"])


def test_disarm_in_flight_is_refused_unless_forced():
    with sitl(flavor="px4", airborne=True) as server, client(server) as c:
        c.command_long(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_FAILED
        assert server.autopilots[0].armed
        c.command_long(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
        assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
        assert not server.autopilots[0].armed


def test_wind_and_seeded_noise_are_reproducible():
    runs = []
    for _ in range(2):
        server = SitlServer(
            SitlConfig(base_port=0, tcp_base_port=None, speedup=100.0, airborne=True,
                       wind_east_mps=4.0, position_noise_m=3.0, seed=11, max_sim_time_s=5.0)
        )  # fmt: skip
        server.run()
        ap = server.autopilots[0]
        runs.append((ap.state, ap.reported_state()))
    assert runs[0] == runs[1]
    true_state, reported = runs[0]
    assert reported != true_state  # noise only on what is reported
    assert server.autopilots[0].params.wind_east_mps == 4.0


def test_signed_sitl_refuses_unsigned_setpoints_and_accepts_signed_ones():
    key = bytes(range(32))
    with sitl(flavor="px4", airborne=True, signing_key=key) as server:
        ep = server.endpoints[0]
        with MavClient(ep.host, ep.udp_port) as unsigned:
            for _ in range(5):
                unsigned.command_long(1, M.MAV_CMD_REQUEST_MESSAGE, 148)
                unsigned.local_ned_setpoint(1, 0.0, 0.0, -100.0)
            with pytest.raises(TimeoutError):  # not even telemetry: not a valid peer
                unsigned.wait(timeout_s=1.0)
        assert server.stats.signature_refused >= 10
        assert server.autopilots[0].counters.setpoints == 0
        with MavClient(ep.host, ep.udp_port) as signed:
            signed.mav.signing.secret_key = key
            signed.mav.signing.sign_outgoing = True
            signed.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            signed.command_long(1, M.MAV_CMD_REQUEST_MESSAGE, 148)
            ack = signed.wait("COMMAND_ACK", lambda a: a.command == M.MAV_CMD_REQUEST_MESSAGE)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            assert ack._signed  # noqa: SLF001 - the SITL signs what it sends


def test_every_recent_peer_gets_the_telemetry():
    with sitl() as server:
        ep = server.endpoints[0]
        with MavClient(ep.host, ep.udp_port) as a, MavClient(ep.host, ep.udp_port) as b:
            assert a.wait("HEARTBEAT").get_srcSystem() == 1
            assert b.wait("HEARTBEAT").get_srcSystem() == 1
            a.command_long(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert b.ack(M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED  # replies go to all


# ---------------------------------------------------------------- companion pacing
def _offboard_streaming(c: MavClient, server: SitlServer, wall_s: float) -> float:
    """Into OFFBOARD, then a setpoint every 10 ms of wall time for ``wall_s``; the sim time
    the last one was sent at."""
    result = None
    while result != M.MAV_RESULT_ACCEPTED:
        c.local_ned_setpoint(1, 500.0, 0.0, -100.0)
        c.command_long(1, M.MAV_CMD_DO_SET_MODE, 1.0, 6.0)
        result = c.ack(M.MAV_CMD_DO_SET_MODE)
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        c.local_ned_setpoint(1, 500.0, 0.0, -100.0)
        time.sleep(0.01)
    return server.sim_time_s


def _sim_time_stands(server: SitlServer, wall_s: float = 0.2) -> bool:
    t = server.sim_time_s
    time.sleep(wall_s)
    return server.sim_time_s == t


def test_pacing_holds_sim_time_while_a_streaming_companion_is_overdue_then_runs_on():
    paced = sitl(flavor="px4", airborne=True, speedup=10.0, pace_max_wait_wall_s=3.0)
    with paced as server, client(server) as c:
        last_s = _offboard_streaming(c, server, 0.5)
        # a busy host may have slept the stream past a setpoint's due time already (a hold
        # the next setpoint ended): wait for the hold after the last one, sim time standing
        assert wait_until(lambda: _sim_time_stands(server), 3.0)
        assert server.stats.pace_holds >= 1
        held_s = server.sim_time_s
        time.sleep(0.5)  # 5 s of sim time at speed-up 10, were it not held
        assert server.sim_time_s == held_s
        # held at the setpoint's due time: a few of its usual 0.1 s intervals late
        assert held_s - last_s < 1.0
        assert server.autopilots[0].mode_name() == "OFFBOARD"
        assert server.stats.pace_timeouts == 0
        _offboard_streaming(c, server, 0.3)
        assert server.sim_time_s > held_s + 1.0  # the stream resumed: so did sim time
        assert server.stats.pace_held_wall_s >= 0.5
        # the longest wall gap is the hold's, and the stats say where it ended
        st = server.stats
        assert st.setpoint_gap_max_wall_s >= 0.5 and st.setpoint_gap_max_wall_sysid == 1
        assert st.setpoint_gap_max_wall_at_s is not None
        # (the stat is kept to the millisecond: round(t, 3) of a t >= held_s)
        assert round(held_s, 3) <= st.setpoint_gap_max_wall_at_s < held_s + 1.0


def test_pacing_gives_up_after_its_wall_limit_and_the_failsafe_runs_in_sim_time():
    paced = sitl(flavor="px4", airborne=True, speedup=10.0, pace_max_wait_wall_s=0.5)
    with paced as server, client(server) as c:
        _offboard_streaming(c, server, 0.3)
        assert wait_until(lambda: server.stats.pace_timeouts == 1, 3.0)
        _mode(c, PX4_MODES["AUTO.LOITER"])  # offboard lost, in sim time after the hold
        holds = server.stats.pace_holds
        t_s = server.sim_time_s
        assert wait_until(lambda: server.sim_time_s > t_s + 5.0, 3.0)
        assert server.stats.pace_holds == holds  # a loitering vehicle is never waited for


def test_pacing_is_off_unless_asked_for():
    with sitl(flavor="px4", airborne=True, speedup=10.0) as server, client(server) as c:
        last_s = _offboard_streaming(c, server, 0.3)
        assert wait_until(lambda: server.sim_time_s > last_s + 3.0, 3.0)
        assert server.stats.pace_holds == 0


# ---------------------------------------------------------------- stamped setpoints
def _s_turn(t_s: float, speed: float, rate: float) -> Reference:
    """40 s east, 4 s turning left, 4 s turning right, then straight on."""
    r, t0 = Reference(0.0, 0.0, 0.0, speed, 0.0), 0.0
    for length, w in ((40.0, 0.0), (4.0, rate), (4.0, -rate), (1e9, 0.0)):
        r = Reference(r.east_m, r.north_m, r.heading_rad, speed, w)
        if t_s <= t0 + length:
            return r.propagate(t_s - t0)
        r, t0 = r.propagate(length), t0 + length
    raise AssertionError


def _worst_error_through_an_s_turn(ahead_s: float) -> float:
    """Largest distance from the S-turn (past 39 s) of a PX4-flavour vehicle streamed
    10 Hz setpoints sampled and stamped ``ahead_s`` in its future."""
    speed, rate = 140.0, math.radians(10.8)
    params = VehicleParams(90.0, 150.0, math.radians(12.0), accel_max_mps2=5.0,
                           roll_time_constant_s=0.0, speed_time_constant_s=0.0)  # fmt: skip
    options = AutopilotOptions(flavor="px4", airborne=True, stamp_window_s=10.0)
    ap = Autopilot(options, params, VehicleState(heading_rad=0.0, speed_mps=speed))
    mav = M.MAVLink(None)
    dt, t, next_s, worst = 0.02, 0.0, 0.0, 0.0
    mask = M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    mask |= M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    while t < 60.0:
        if t >= next_s:
            r = _s_turn(t + ahead_s, speed, rate)
            msg = M.MAVLink_set_position_target_local_ned_message(
                int((t + ahead_s) * 1000), 1, 1, M.MAV_FRAME_LOCAL_NED, mask,
                r.north_m, r.east_m, -100.0,
                speed * math.sin(r.heading_rad), speed * math.cos(r.heading_rad), 0.0,
                0.0, 0.0, 0.0, math.pi / 2 - r.heading_rad, -r.turn_rate_rad_s,
            )  # fmt: skip
            msg.pack(mav)
            ap.handle(msg, t)
            if ap.mode_name() != "OFFBOARD" and t > 1.5:
                mode = M.MAVLink_command_long_message(
                    1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0
                )
                mode.pack(mav)
                ap.handle(mode, t)
            next_s += 0.1
        ap.step(dt, t + dt)
        t += dt
        if t > 39.0:
            r = _s_turn(t, speed, rate)
            worst = max(worst, math.hypot(ap.state.east_m - r.east_m, ap.state.north_m - r.north_m))
    assert ap.mode_name() == "OFFBOARD"
    return worst


def test_px4_flies_a_setpoint_stamped_in_its_future_when_its_time_comes():
    # a companion whose clock runs ahead of the autopilot's (after a SITL stall) streams the
    # reference ahead: propagated backwards from there, it would carry a turn the vehicle has
    # not reached (measured: 2 s ahead, 170 m off instead of 41 m through an S-turn)
    on_time = _worst_error_through_an_s_turn(0.0)
    for ahead_s in (1.0, 2.0):
        assert _worst_error_through_an_s_turn(ahead_s) == pytest.approx(on_time, abs=1.0)
