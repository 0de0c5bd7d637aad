"""companion.link against a small pymavlink autopilot peer on a real UDP socket.

The peer (:class:`PeerAutopilot`) is a few dozen lines of MAVLink 2: it answers whoever sent
to it, publishes HEARTBEAT / SYS_STATUS / SYSTEM_TIME / GLOBAL_POSITION_INT on its own
(speed-up aware) clock, acknowledges the commands addressed to its system (or to all),
changes mode and arming as told, answers PARAM_REQUEST_READ from its ``params`` (silence for
a name it does not have, as an autopilot does), and records everything it receives, so each
test can check the order and content of what the link sent. In its take-off mode it climbs
at 20 m/s to its own take-off altitude (``TKOFF_ALT`` / ``MIS_TAKEOFF_ALT`` of ``params``,
100 m without) and levels off there, whatever the companion wants; in GUIDED it climbs or
descends to the altitude of the last MAV_CMD_GUIDED_CHANGE_ALTITUDE.
"""

from __future__ import annotations

import math
import os
import random
import select
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link import (
    EventKind,
    Flavour,
    Geodetic,
    Link,
    LinkConfig,
    LinkError,
    LinkEvent,
    start,
)
from companion.link.guidance import tas_per_eas_from_pressure
from companion.link.sequences import wait_takeoff
from companion.link.transport import open_transport
from companion.trajectory import Setpoint
from tests.conftest import wait_until as wait

HOME = Geodetic(-35.363261, 149.165230, 584.0)
EPOCH_S = 1_767_225_600.0
PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_TAKEOFF = (4 << 16) | (2 << 24)
CLIMB_PER_TICK_M = 2.0  # 20 m/s at the peer's 10 Hz telemetry


class PeerAutopilot:
    """A minimal MAVLink 2 autopilot (sysid 1, component 1) on 127.0.0.1 UDP."""

    def __init__(self, *, autopilot: int = mavlink2.MAV_AUTOPILOT_PX4, sysid: int = 1,
                 speedup: float = 1.0, key: bytes | None = None, armed: bool = False,
                 custom_mode: int = 0, prearm_after_s: float = 0.0,
                 send_to: tuple[str, int] | None = None,
                 position_en: tuple[float, float] = (0.0, 0.0),
                 local_origin_en: tuple[float, float] | None = None,
                 params: dict[str, float] | None = None, up_m: float | None = None,
                 air_data: tuple[float, float | None] | None = None) -> None:
        self.autopilot, self.sysid, self.speedup = autopilot, sysid, speedup
        self.air_data = air_data  # (VFR_HUD airspeed m/s, SCALED_PRESSURE hPa) if sent
        self.params = dict(params or {})
        self.armed, self.custom_mode, self.prearm_after_s = armed, custom_mode, prearm_after_s
        self.east_m, self.north_m = position_en
        self.local_origin_en = local_origin_en
        self.up_m = (100.0 if armed else 0.0) if up_m is None else up_m
        self.guided_alt_m: float | None = None
        self.mode_altitudes: list[tuple[int, float]] = []  # (custom_mode asked, up_m then)
        self.drop_param_requests = 0  # this many PARAM_REQUEST_READ are lost on the way
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.peers: set[tuple[str, int]] = {send_to} if send_to else set()
        self.tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx.robust_parsing = True
        if key is not None:
            self.tx.signing.secret_key = key
            self.tx.signing.sign_outgoing = True
            self.tx.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.rx.signing.secret_key = key
        self.received: list[tuple[float, Any]] = []  # (sim s, message)
        self.bad = 0
        self.silent = threading.Event()
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> PeerAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def sim_s(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup

    def messages(self, msg_id: int) -> list[tuple[float, Any]]:
        with self._lock:
            return [(t, m) for t, m in self.received if m.get_msgId() == msg_id]

    def commands(self, command: int) -> list[tuple[float, Any]]:
        out = self.messages(mavlink2.MAVLINK_MSG_ID_COMMAND_LONG)
        out += self.messages(mavlink2.MAVLINK_MSG_ID_COMMAND_INT)
        return sorted(((t, m) for t, m in out if m.command == command), key=lambda x: x[0])

    def send_raw(self, data: bytes) -> None:
        for peer in list(self.peers):
            self.sock.sendto(data, peer)

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        self.send_raw(bytes(buf))

    # -- loop --------------------------------------------------------------------------
    def _run(self) -> None:
        next_tele = 0.0
        next_hb = 0.0
        while not self._stop.is_set():
            r, _, _ = select.select([self.sock], [], [], 0.005)
            if r:
                self._read()
            now = self.sim_s()
            if self.silent.is_set():
                continue
            if now >= next_hb:
                next_hb = now + 1.0
                self._heartbeat()
            if now >= next_tele:
                next_tele = now + 0.1
                self._telemetry(now)

    def _read(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except BlockingIOError:
                return
            self.peers.add(addr)
            for msg in self.rx.parse_buffer(data) or []:
                if msg.get_msgId() < 0:
                    self.bad += 1
                    continue
                with self._lock:
                    self.received.append((self.sim_s(), msg))
                self._handle(msg)

    def _heartbeat(self) -> None:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        self.send(self.tx.heartbeat_encode(mavlink2.MAV_TYPE_FIXED_WING, self.autopilot, base,
                                           self.custom_mode, mavlink2.MAV_STATE_ACTIVE))

    @property
    def takeoff_alt_m(self) -> float:
        ardupilot = self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
        return self.params.get("TKOFF_ALT" if ardupilot else "MIS_TAKEOFF_ALT", 100.0)

    def _climb(self) -> None:
        target = None
        if self.armed and self.custom_mode in (13, PX4_TAKEOFF):
            target = self.takeoff_alt_m
        elif self.armed and self.custom_mode == 15 and self.guided_alt_m is not None:
            target = self.guided_alt_m
        if target is not None:
            step = min(max(target - self.up_m, -CLIMB_PER_TICK_M), CLIMB_PER_TICK_M)
            self.up_m += step

    def _telemetry(self, now: float) -> None:
        boot_ms = int(now * 1000)
        self._climb()
        prearm = mavlink2.MAV_SYS_STATUS_PREARM_CHECK if now >= self.prearm_after_s else 0
        self.send(self.tx.sys_status_encode(mavlink2.MAV_SYS_STATUS_PREARM_CHECK,
                                            mavlink2.MAV_SYS_STATUS_PREARM_CHECK, prearm,
                                            0, 12000, -1, -1, 0, 0, 0, 0, 0, 0))
        self.send(self.tx.system_time_encode(int((EPOCH_S + now) * 1e6), boot_ms))
        lat, lon, alt = pymap3d.enu2geodetic(self.east_m, self.north_m, self.up_m,
                                             HOME.lat_deg, HOME.lon_deg, HOME.alt_m)
        self.send(self.tx.global_position_int_encode(
            boot_ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(self.up_m * 1000),
            2000, 0, 0, 0))  # 20 m/s north, heading north
        if self.air_data is not None:
            airspeed, press_hpa = self.air_data
            self.send(self.tx.vfr_hud_encode(airspeed, 20.0, 0, 50, 0.0, 0.0))
            if press_hpa is not None:
                self.send(self.tx.scaled_pressure_encode(boot_ms, press_hpa, 0.0, 1500))
        if self.local_origin_en is not None:
            oe, on = self.local_origin_en
            self.send(self.tx.local_position_ned_encode(
                boot_ms, self.north_m - on, self.east_m - oe, -self.up_m, 20.0, 0.0, 0.0))

    def _handle(self, msg: Any) -> None:
        if getattr(msg, "target_system", 0) not in (0, self.sysid):
            return  # for another system on the same link
        msg_id = msg.get_msgId()
        if msg_id in (mavlink2.MAVLINK_MSG_ID_COMMAND_LONG, mavlink2.MAVLINK_MSG_ID_COMMAND_INT):
            self._command(msg, (msg.param1, msg.param2, msg.param3))
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            self._param_request_read(msg)

    def _param_request_read(self, msg: Any) -> None:
        if self.drop_param_requests > 0:
            self.drop_param_requests -= 1
            return
        names = sorted(self.params)
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        if msg.param_index >= 0:
            name = names[msg.param_index] if msg.param_index < len(names) else ""
        if name in self.params:
            self.send(self.tx.param_value_encode(name.encode(), self.params[name],
                                                 mavlink2.MAV_PARAM_TYPE_REAL32, len(names),
                                                 names.index(name)))

    def _command(self, msg: Any, p: tuple[float, float, float]) -> None:
        if msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
            if self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
                self.custom_mode = int(p[1])
            else:
                self.custom_mode = (int(p[1]) << 16) | (int(p[2]) << 24)
            self.mode_altitudes.append((self.custom_mode, self.up_m))
        elif msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = p[0] == 1.0
        elif msg.command == mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            self.guided_alt_m = float(msg.z)
        self.send(self.tx.command_ack_encode(msg.command, mavlink2.MAV_RESULT_ACCEPTED, 0, 0,
                                             0, 0))
        self._heartbeat()




def east_line(t_s: float) -> Setpoint:
    """A straight reference flying east at 20 m/s."""
    return Setpoint(t_s, 20.0 * t_s, 0.0, 0.0, 20.0, 0.0)


def events_of(link: Link) -> list[LinkEvent]:
    out = []
    while not link.events.empty():
        out.append(link.events.get_nowait())
    return out


def open_link(peer: PeerAutopilot, **kwargs: Any) -> Link:
    config = kwargs.pop("config", LinkConfig())
    return Link.open(peer.url, peer.sysid, home=HOME, config=config, **kwargs)


# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("autopilot", "flavour"),
    [(mavlink2.MAV_AUTOPILOT_PX4, Flavour.PX4),
     (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, Flavour.ARDUPILOT),
     (mavlink2.MAV_AUTOPILOT_GENERIC, Flavour.GENERIC)],
)
def test_link_detects_flavour_from_the_autopilot_heartbeat(autopilot: int,
                                                           flavour: Flavour) -> None:
    with PeerAutopilot(autopilot=autopilot) as peer, open_link(peer) as link:
        assert link.wait_ready(5.0) is flavour
        assert any(e.kind is EventKind.FLAVOUR_DETECTED for e in events_of(link))


def test_companion_heartbeat_is_mavlink2_onboard_controller_of_the_vehicle_sysid() -> None:
    with PeerAutopilot(sysid=7) as peer, open_link(peer):
        assert wait(lambda: peer.messages(mavlink2.MAVLINK_MSG_ID_HEARTBEAT), 3.0)
        _, hb = peer.messages(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)[0]
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (7, 191)
        assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.get_msgbuf()[0] == mavlink2.PROTOCOL_MARKER_V2


def test_state_is_enu_metres_from_the_mission_home_with_units() -> None:
    with PeerAutopilot(position_en=(500.0, 1000.0), armed=True) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        state = link.state
        assert state is not None
        assert (state.east_m, state.north_m) == pytest.approx((500.0, 1000.0), abs=0.05)
        assert state.up_m == pytest.approx(100.0, abs=0.05)
        assert state.heading_rad == pytest.approx(math.pi / 2)  # compass 0 = ENU north
        assert state.ground_speed_mps == pytest.approx(20.0)
        assert state.t_s == pytest.approx(link.clock.now(), abs=1.0)
        assert state.t_s > EPOCH_S


def test_link_requests_its_telemetry_with_message_intervals() -> None:
    with PeerAutopilot() as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        wanted = {mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME}

        def asked() -> set[int]:
            return {int(m.param1)
                    for _, m in peer.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)}

        assert wait(lambda: wanted <= asked(), 3.0), asked()  # the peer records on its thread


def test_the_wind_estimate_takes_the_air_density_from_the_reported_static_pressure() -> None:
    # 684 m AMSL: true airspeed 3.4 % above the reported one, flown straight north in calm
    # air; read as a density (SCALED_PRESSURE), not as 0.7 m/s of tailwind
    k = tas_per_eas_from_pressure(933.7)
    with PeerAutopilot(air_data=(20.0 / k, 933.7)) as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        assert wait(lambda: link.wind.weight_s > 3.0, 10.0)
        assert link.wind.tas_per_eas == pytest.approx(k, abs=2e-3)
        assert math.hypot(*link.wind.wind_en) < 0.1
        asked = {int(m.param1) for _, m in peer.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)}
        assert mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE in asked


def test_without_a_static_pressure_the_wind_estimate_keeps_its_prior_of_one() -> None:
    # the same flight from an autopilot that sends no SCALED_PRESSURE: the straight leg
    # cannot tell k from a wind along it, and the prior k = 1 puts the gap in w
    k = tas_per_eas_from_pressure(933.7)
    with PeerAutopilot(air_data=(20.0 / k, None)) as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        assert wait(lambda: link.wind.weight_s > 3.0, 10.0)
        assert link.wind.tas_per_eas == pytest.approx(1.0, abs=0.01)
        assert link.wind.wind_en[1] > 0.3  # a tailwind along the leg


def test_px4_offboard_requested_only_after_more_than_1_s_of_setpoints_above_2_hz() -> None:
    with PeerAutopilot(speedup=4.0) as peer, open_link(peer) as link:
        start(link, east_line, altitude_m=100.0, time_origin_s=link.clock.now()
              if link.clock.synced else 0.0, timeout_s=15.0)
        modes = peer.commands(mavlink2.MAV_CMD_DO_SET_MODE)
        offboard_t = next(t for t, m in modes if int(m.param2) == 6)
        setpoints = [t for t, _ in peer.messages(
            mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED) if t < offboard_t]
        assert offboard_t - setpoints[0] > 1.0
        gaps = [b - a for a, b in zip(setpoints, setpoints[1:], strict=False)]
        assert max(gaps) < 0.5
        arm_t = peer.commands(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)[0][0]
        takeoff_t = next(t for t, m in modes if int(m.param2) == 4 and int(m.param3) == 2)
        assert arm_t < takeoff_t < setpoints[0]  # arm, take off, climb, then stream
        assert peer.custom_mode == PX4_OFFBOARD


def test_px4_setpoint_is_local_ned_position_velocity_yaw_and_yaw_rate() -> None:
    with PeerAutopilot(armed=True, custom_mode=PX4_OFFBOARD) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        t0 = link.clock.now()
        link.stream(lambda t: Setpoint(t, 100.0 + 20.0 * t, 50.0, 0.0, 20.0, 0.05),
                    altitude_m=120.0, time_origin_s=t0)
        msg_id = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        assert wait(lambda: len(peer.messages(msg_id)) > 5, 3.0)
        _, sp = peer.messages(msg_id)[-1]
        assert sp.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
        assert (sp.x, sp.z) == (pytest.approx(50.0), pytest.approx(-120.0))
        assert (sp.vx, sp.vy) == (pytest.approx(0.0, abs=1e-5), pytest.approx(20.0))
        assert sp.yaw == pytest.approx(math.pi / 2)
        assert sp.yaw_rate == pytest.approx(-0.05)
        assert sp.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE == 0
        assert sp.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE == 0
        assert sp.get_srcComponent() == 191


def test_ardupilot_sequence_prearm_takeoff_arm_climb_guided_then_course_speed() -> None:
    ap = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    with PeerAutopilot(autopilot=ap, speedup=4.0, prearm_after_s=2.0) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        start(link, east_line, altitude_m=100.0, time_origin_s=link.clock.now(),
              timeout_s=15.0)
        assert wait(lambda: peer.commands(mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING), 3.0)
        modes = [(t, int(m.param2)) for t, m in peer.commands(mavlink2.MAV_CMD_DO_SET_MODE)]
        takeoff_t = next(t for t, n in modes if n == 13)
        guided_t = next(t for t, n in modes if n == 15)
        arm_t = peer.commands(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)[0][0]
        heading = peer.commands(mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING)
        speed = peer.commands(mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED)
        alt = peer.commands(mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE)
        assert 2.0 <= takeoff_t < arm_t < guided_t <= alt[0][0] <= heading[0][0]
        assert speed and speed[0][0] >= guided_t
        assert all(m.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_INT
                   for _, m in heading + speed + alt)
        assert alt[0][1].frame == mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        assert alt[0][1].z == pytest.approx(100.0)
        assert int(heading[0][1].param1) == mavlink2.HEADING_TYPE_COURSE_OVER_GROUND
        assert 0.0 <= heading[-1][1].param2 < 360.0
        assert not peer.messages(mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED)


ARDUPILOT = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA


def test_ardupilot_takes_off_to_its_own_tkoff_alt_then_climbs_to_the_mission_altitude() -> None:
    """ArduPlane's TAKEOFF levels off at TKOFF_ALT (50 m) although the mission wants 90 m:
    the companion waits for 50, not 90, then GUIDED and 43001 to 90 m."""
    with PeerAutopilot(autopilot=ARDUPILOT, speedup=4.0, params={"TKOFF_ALT": 50.0}) as peer, \
            open_link(peer) as link:
        started = start(link, east_line, altitude_m=90.0, time_origin_s=0.0, timeout_s=15.0)
        assert started.took_off and started.takeoff_alt_m == 50.0
        guided_up = next(up for mode, up in peer.mode_altitudes if mode == 15)
        assert 47.0 <= guided_up <= 50.0
        alt = peer.commands(mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE)
        assert alt and alt[0][1].z == pytest.approx(90.0)
        assert not peer.messages(mavlink2.MAVLINK_MSG_ID_PARAM_SET)  # its TKOFF_ALT is its own
        assert wait(lambda: peer.up_m >= 89.0, 5.0), peer.up_m


def test_ardupilot_take_off_ends_at_the_level_off_when_tkoff_alt_is_not_reported() -> None:
    with PeerAutopilot(autopilot=ARDUPILOT, speedup=4.0) as peer, open_link(peer) as link:
        started = start(link, east_line, altitude_m=150.0, time_origin_s=0.0, timeout_s=20.0)
        assert started.took_off and started.takeoff_alt_m is None
        guided_up = next(up for mode, up in peer.mode_altitudes if mode == 15)
        assert guided_up == pytest.approx(100.0)  # where the peer's own take-off levelled off


def test_px4_takes_off_to_mis_takeoff_alt_and_its_setpoints_carry_the_mission_altitude() -> None:
    with PeerAutopilot(speedup=4.0, params={"MIS_TAKEOFF_ALT": 40.0}) as peer, \
            open_link(peer) as link:
        started = start(link, east_line, altitude_m=90.0, time_origin_s=0.0, timeout_s=15.0)
        assert started.took_off and started.takeoff_alt_m == 40.0
        offboard_up = next(up for mode, up in peer.mode_altitudes if mode == PX4_OFFBOARD)
        assert 30.0 <= offboard_up <= 40.0  # PX4's climb-out ends within FW_CLMBOUT_DIFF
        _, sp = peer.messages(mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED)[-1]
        assert sp.z == pytest.approx(-90.0)


@pytest.mark.parametrize(
    ("autopilot", "mode", "control"),
    [(ARDUPILOT, 12, 15), (ARDUPILOT, 13, 15), (mavlink2.MAV_AUTOPILOT_PX4, PX4_LOITER,
                                                 PX4_OFFBOARD)],
    ids=["ardupilot-loiter", "ardupilot-takeoff", "px4-loiter"],
)
def test_an_airborne_vehicle_in_any_mode_is_adopted_without_a_take_off(
        autopilot: int, mode: int, control: int) -> None:
    with PeerAutopilot(autopilot=autopilot, armed=True, custom_mode=mode, speedup=4.0) as peer, \
            open_link(peer) as link:
        started = start(link, east_line, altitude_m=100.0, time_origin_s=0.0, timeout_s=15.0)
        assert not started.took_off
        assert [m for m, _ in peer.mode_altitudes] == [control]  # no TAKEOFF asked for
        assert not peer.commands(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
        assert not peer.messages(mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ)


def test_an_armed_vehicle_still_on_the_ground_takes_off() -> None:
    with PeerAutopilot(autopilot=ARDUPILOT, armed=True, up_m=0.0, speedup=4.0,
                       params={"TKOFF_ALT": 30.0}) as peer, open_link(peer) as link:
        started = start(link, east_line, altitude_m=100.0, time_origin_s=0.0, timeout_s=15.0)
        assert started.took_off
        assert [m for m, _ in peer.mode_altitudes] == [13, 15]


def test_a_take_off_that_never_climbs_fails_naming_where_it_got_to() -> None:
    with PeerAutopilot(autopilot=ARDUPILOT, speedup=4.0, params={"TKOFF_ALT": 50.0}) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)  # disarmed on the ground: it never climbs
        with pytest.raises(LinkError, match=r"take-off did not reach 50 m within 2.0 s \(at 0 m\)"):
            wait_takeoff(link, 50.0, 2.0)


def _stalling_sources() -> dict[str, Callable[[float], Setpoint | None]]:
    def none_after(t: float) -> Setpoint | None:
        return east_line(t) if t < 1.0 else None

    def raises_after(t: float) -> Setpoint:
        if t >= 1.0:
            raise RuntimeError("planner crashed")
        return east_line(t)

    def frozen_after(t: float) -> Setpoint:
        return east_line(min(t, 1.0))

    def hangs_after(t: float) -> Setpoint:
        if t >= 1.0:
            time.sleep(3.0)  # a planner stuck in a computation
        return east_line(t)

    return {"none": none_after, "raises": raises_after, "frozen": frozen_after,
            "hangs": hangs_after}


@pytest.mark.parametrize("kind", ["none", "raises", "frozen", "hangs"])
def test_watchdog_stops_streaming_and_commands_loiter_when_the_source_stalls(kind: str) -> None:
    source = _stalling_sources()[kind]
    with PeerAutopilot(armed=True, custom_mode=PX4_OFFBOARD, speedup=4.0) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        link.stream(source, altitude_m=100.0, time_origin_s=link.clock.now())
        assert wait(lambda: peer.custom_mode == PX4_LOITER, 3.0)
        kinds = [e.kind for e in events_of(link)]
        assert EventKind.STREAM_STALLED in kinds and EventKind.LOITER_COMMANDED in kinds
        assert not link.streaming
        msg_id = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        count = len(peer.messages(msg_id))
        wait(lambda: False, 0.3)
        assert len(peer.messages(msg_id)) == count  # no blind re-sending after the stall


def test_stop_stream_hands_back_with_loiter_on_ardupilot() -> None:
    ap = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    with PeerAutopilot(autopilot=ap, armed=True, custom_mode=15) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        link.stream(east_line, altitude_m=100.0, time_origin_s=link.clock.now())
        assert wait(lambda: peer.commands(mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING), 3.0)
        link.stop_stream()
        assert wait(lambda: peer.custom_mode == 12, 3.0)


@pytest.mark.slow
def test_link_loss_is_reported_after_3_s_and_resumes_cleanly() -> None:
    with PeerAutopilot(armed=True, custom_mode=PX4_OFFBOARD) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        link.stream(east_line, altitude_m=100.0, time_origin_s=link.clock.now())
        events_of(link)
        peer.silent.set()
        lost_at = time.monotonic()
        assert wait(lambda: link.link_lost, 6.0)
        assert time.monotonic() - lost_at > 2.0  # not before ~3 s of silence
        peer.custom_mode = PX4_LOITER  # the autopilot's own failsafe during the outage
        peer.silent.clear()
        assert wait(lambda: not link.link_lost, 3.0)
        kinds = [e.kind for e in events_of(link)]
        assert kinds.index(EventKind.LINK_LOST) < kinds.index(EventKind.LINK_RESTORED)
        assert wait(lambda: peer.custom_mode == PX4_OFFBOARD, 4.0)  # re-engaged
        assert link.streaming


def test_corrupt_bytes_and_foreign_packets_are_dropped_and_counted() -> None:
    rng = random.Random(6)
    with PeerAutopilot() as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        foreign = mavlink2.MAVLink(None, srcSystem=99, srcComponent=1)
        other_comp = mavlink2.MAVLink(None, srcSystem=1, srcComponent=50)
        hb_args = (mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
        good = bytearray(peer.tx.heartbeat_encode(*hb_args).pack(peer.tx))
        good[-3] ^= 0xFF  # payload byte flipped: bad CRC
        for _ in range(30):
            peer.send_raw(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
        peer.send_raw(bytes(good))
        peer.send_raw(bytes([0xFD, 0xFF, 0x00]) + bytes(20))  # truncated header
        peer.send_raw(bytes(foreign.heartbeat_encode(*hb_args).pack(foreign)))
        peer.send_raw(bytes(other_comp.heartbeat_encode(*hb_args).pack(other_comp)))
        assert wait(lambda: link.counters.rx_corrupt > 0 and link.counters.rx_foreign >= 2,
                    3.0)
        before = link.counters.rx_messages
        assert wait(lambda: link.counters.rx_messages > before + 5, 3.0)  # still alive
        assert link.flavour is Flavour.PX4  # the foreign ArduPilot heartbeats were ignored


def test_udpin_endpoint_answers_an_autopilot_that_sends_first() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    link = Link(open_transport(f"udpin:127.0.0.1:{port}", sysid=1), 1, home=HOME)
    try:
        with PeerAutopilot(send_to=("127.0.0.1", port)) as peer:
            assert link.wait_ready(5.0) is Flavour.PX4
            assert wait(lambda: peer.messages(mavlink2.MAVLINK_MSG_ID_HEARTBEAT), 3.0)
    finally:
        link.close()


KEY = bytes(range(1, 33))


def test_signed_link_signs_everything_it_sends_and_accepts_a_signed_autopilot() -> None:
    with PeerAutopilot(key=KEY) as peer, open_link(peer, signing_key=KEY) as link:
        assert link.wait_ready(5.0) is Flavour.PX4
        hbs = peer.messages(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
        assert hbs and all(m._signed for _, m in hbs)  # noqa: SLF001
        assert link.counters.rx_unsigned_refused == 0


def test_signed_link_refuses_an_unsigned_autopilot() -> None:
    with PeerAutopilot() as peer, open_link(peer, signing_key=KEY) as link:
        assert wait(lambda: link.counters.rx_unsigned_refused > 5, 3.0)
        assert link.status is None and link.state is None


def test_signed_link_refuses_a_wrong_key() -> None:
    with PeerAutopilot(key=bytes(32)) as peer, open_link(peer, signing_key=KEY) as link:
        assert wait(lambda: link.counters.rx_unsigned_refused > 5, 3.0)
        assert link.status is None


def test_close_hands_the_vehicle_back_with_loiter() -> None:
    with PeerAutopilot(armed=True, custom_mode=PX4_OFFBOARD) as peer:
        link = open_link(peer)
        link.wait_ready(5.0)
        link.stream(east_line, altitude_m=100.0, time_origin_s=link.clock.now())
        link.close()
        assert wait(lambda: peer.custom_mode == PX4_LOITER, 2.0)


def test_a_pilot_mode_change_is_reported_and_never_overridden() -> None:
    with PeerAutopilot(armed=True, custom_mode=PX4_OFFBOARD) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        link.stream(east_line, altitude_m=100.0, time_origin_s=link.clock.now())
        rtl = (4 << 16) | (5 << 24)
        peer.custom_mode = rtl  # the pilot (or a geofence) takes over
        assert wait(lambda: any(e.kind is EventKind.CONTROL_LOST for e in events_of(link)),
                    3.0)
        wait(lambda: False, 0.5)
        assert peer.custom_mode == rtl
        assert not [m for t, m in peer.commands(mavlink2.MAV_CMD_DO_SET_MODE)]


def test_generic_autopilot_gets_local_ned_setpoints() -> None:
    with PeerAutopilot(autopilot=mavlink2.MAV_AUTOPILOT_GENERIC, armed=True) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        link.stream(east_line, altitude_m=100.0, time_origin_s=link.clock.now())
        msg_id = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        assert wait(lambda: len(peer.messages(msg_id)) > 3, 3.0)


def test_px4_setpoints_are_relative_to_the_autopilot_local_origin() -> None:
    with PeerAutopilot(armed=True, custom_mode=PX4_OFFBOARD, position_en=(300.0, 400.0),
                       local_origin_en=(100.0, -50.0)) as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        assert wait(lambda: link.local_origin_en is not None, 3.0)
        link.stream(lambda t: Setpoint(t, 1000.0, 2000.0, 0.0, 20.0, 0.0), altitude_m=100.0,
                    time_origin_s=link.clock.now())
        msg_id = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        assert wait(lambda: len(peer.messages(msg_id)) > 3, 3.0)
        _, sp = peer.messages(msg_id)[-1]
        assert (sp.x, sp.y) == (pytest.approx(2050.0, abs=0.5), pytest.approx(900.0, abs=0.5))


def test_serial_device_with_a_baud_rate_reaches_the_autopilot() -> None:
    master, slave = os.openpty()
    device = os.ttyname(slave)
    stop = threading.Event()
    seen_companion: list[Any] = []

    def autopilot_on_the_wire() -> None:
        tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        rx = mavlink2.MAVLink(None)
        rx.robust_parsing = True
        t0 = time.monotonic()
        while not stop.is_set():
            now = time.monotonic() - t0
            boot_ms = int(now * 1000)
            for msg in (
                tx.heartbeat_encode(mavlink2.MAV_TYPE_FIXED_WING,
                                    mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0),
                tx.system_time_encode(int((EPOCH_S + now) * 1e6), boot_ms),
                tx.global_position_int_encode(boot_ms, int(HOME.lat_deg * 1e7),
                                              int(HOME.lon_deg * 1e7), int(HOME.alt_m * 1e3),
                                              0, 0, 0, 0, 0),
            ):
                os.write(master, bytes(msg.pack(tx)))
            r, _, _ = select.select([master], [], [], 0.05)
            if r:
                seen_companion.extend(m for m in rx.parse_buffer(os.read(master, 4096)) or []
                                      if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_HEARTBEAT)

    feeder = threading.Thread(target=autopilot_on_the_wire, daemon=True)
    feeder.start()
    try:
        with Link.open(device, 1, baud=57600, home=HOME) as link:
            assert link.wait_ready(5.0) is Flavour.ARDUPILOT
            assert wait(lambda: bool(seen_companion), 3.0)
            assert seen_companion[0].get_srcComponent() == 191
    finally:
        stop.set()
        feeder.join(timeout=2.0)
        os.close(master)
        os.close(slave)


def test_a_sped_up_autopilot_is_asked_for_its_pose_at_a_bounded_host_rate() -> None:
    with PeerAutopilot(speedup=8.0) as peer, open_link(
            peer, config=LinkConfig(telemetry_max_host_hz=20.0)) as link:
        link.wait_ready(5.0)

        def pose_interval_s() -> float:
            asked = [m for _, m in peer.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)
                     if int(m.param1) == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
            return asked[-1].param2 * 1e-6 if asked else 0.0

        # 10 Hz of autopilot time would be 80 per host second: 2.5 Hz of its time is 20
        assert wait(lambda: pose_interval_s() == pytest.approx(0.4, rel=0.2), 5.0), (
            pose_interval_s())


def test_packets_of_types_the_link_does_not_use_are_dropped_before_decoding() -> None:
    with PeerAutopilot() as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        unused = peer.tx.gps_raw_int_encode(0, 3, 1, 2, 3, 4, 5, 6, 7, 8)
        for _ in range(5):
            peer.send(unused)
        assert wait(lambda: link.counters.rx_filtered >= 5, 3.0)
        assert link.counters.rx_corrupt == 0
