"""companion/run/sensor.py: the pop-up sensor service over real Zenoh peers on loopback.

Each test opens its own peers (peer mode, multicast scouting off, explicit
``tcp/127.0.0.1:<free port>`` endpoints): the sensor's monitor bus and the vehicles' buses.
Nothing waits by sleeping: every wait is a condition with a deadline.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from companion.comms import CoopBus, MonotonicClock, ThreatReport
from companion.comms.config import peer_config
from companion.comms.local import free_ports, loopback_endpoints
from companion.mission import load_mission
from companion.run.sensor import SensorService
from companion.vehicle.team import SoloZenohChannel, ZenohChannel
from tests.conftest import MISSIONS, ROOT, write_mission_variant

CLOCK = MonotonicClock()
WAIT_S = 10.0


class ManualClock:
    """Host time a test moves by hand (the channel's rate cap reads it)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def now(self) -> float:
        return self.t


def _wait_for(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    event = threading.Event()
    deadline = CLOCK.now() + timeout_s
    while not cond():
        if CLOCK.now() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        event.wait(0.02)  # a poll interval of the condition, not a synchronisation


@pytest.fixture
def two_uav_popup(tmp_path: Path) -> Path:
    """missions/popup.toml with a second vehicle (uav2), its pop-ups unchanged."""
    src = MISSIONS / "popup.toml"
    import tomllib

    raw = tomllib.loads(src.read_text())
    uav2 = dict(raw["uav"][0], id="uav2", start_m=[-23000.0, -12000.0])
    return write_mission_variant(src, tmp_path / "popup2.toml", uav=[raw["uav"][0], uav2])


@pytest.fixture
def mesh() -> Iterator[Callable[..., CoopBus]]:
    """``open(uav, index, member=True, **kw)``: a bus on endpoint ``index`` of a 4-peer mesh
    (endpoint 0 is the sensor's); every bus opened is closed after the test."""
    ends = loopback_endpoints(free_ports(4))
    opened: list[CoopBus] = []

    def open_bus(mission: Any, uav: str, index: int, *, member: bool = True, **kw: Any) -> CoopBus:
        conf = peer_config([ends[index]], [e for i, e in enumerate(ends[:index])])
        bus = CoopBus.open(
            conf, mission.name, uav, [u.id for u in mission.uavs], CLOCK, member=member, **kw
        )
        opened.append(bus)
        return bus

    yield open_bus
    for bus in reversed(opened):
        bus.close()


@pytest.fixture
def service(two_uav_popup: Path, mesh: Callable[..., CoopBus], tmp_path: Path) -> Iterator[Any]:
    """A running SensorService (thread) on endpoint 0; yields (service, mission, stop)."""
    mission = load_mission(two_uav_popup)
    bus = mesh(mission, "sensor", 0, member=False)
    svc = SensorService(bus, mission, out_path=tmp_path / "sensor.json")
    stop = threading.Event()
    result: list[str] = []
    t = threading.Thread(target=lambda: result.append(svc.run(stop)), daemon=True)
    t.start()
    yield svc, mission, stop, result
    stop.set()
    t.join(timeout=5.0)


def _state(bus: CoopBus, t_s: float, east_m: float, north_m: float, phase: str = "flying") -> None:
    bus.publish_state(t_s=t_s, phase=phase, east_m=east_m, north_m=north_m)


def _until(cond: Callable[[], bool], action: Callable[[], Any], what: str) -> None:
    """Repeat ``action`` until ``cond`` holds: a put made before the peers' links and
    subscriptions are all up is lost, so the first message of a test is sent until it lands."""
    event = threading.Event()
    deadline = CLOCK.now() + WAIT_S
    while True:
        action()
        t_next = CLOCK.now() + 0.3
        while CLOCK.now() < t_next:
            if cond():
                return
            event.wait(0.02)
        if CLOCK.now() > deadline:
            raise AssertionError(f"timed out waiting for {what}")


def _first_state(
    svc: SensorService,
    bus: CoopBus,
    t_s: float,
    east_m: float,
    north_m: float,
    phase: str = "flying",
) -> None:
    """A vehicle's first state, sent until the sensor has it (repeats are ignored)."""
    seen = svc.states_seen[bus.uav]
    _until(
        lambda: svc.states_seen[bus.uav] > seen,
        lambda: _state(bus, t_s, east_m, north_m, phase),
        f"{bus.uav}'s first state",
    )


def _threats(bus: CoopBus) -> dict[str, ThreatReport]:
    return bus.threats()


def test_a_popup_crossed_between_two_states_is_reported_once_at_its_entry(service, mesh) -> None:
    svc, mission, _stop, _ = service
    vehicle = mesh(mission, "uav1", 1, extra_sources=["sensor"])
    _wait_for(lambda: "uav1" in svc.bus.members(), WAIT_S, "the sensor to see uav1")
    # P1 is at (-15000, -2000), detect radius 6000: two states 20 km apart on either side
    _first_state(svc, vehicle, 100.0, -25000.0, -2000.0)
    _state(vehicle, 120.0, -5000.0, -2000.0)
    assert vehicle.wait(lambda: "P1" in _threats(vehicle), CLOCK.now() + WAIT_S)
    report = _threats(vehicle)["P1"]
    assert report.uav == "sensor"
    assert (report.east_m, report.north_m) == (-15000.0, -2000.0)
    assert (report.detect_radius_m, report.lethal_radius_m) == (6000.0, 600.0)
    assert math.isclose(report.t_s, 100.0 + 20.0 * 4000.0 / 20000.0)  # entry at east -21 km
    # coming back through P1 (and P1 again from another vehicle) reports nothing new
    other = mesh(mission, "uav2", 2, extra_sources=["sensor"])
    _state(vehicle, 140.0, -25000.0, -2000.0)
    _first_state(svc, other, 141.0, -15000.0, -2000.0)
    _state(other, 142.0, -15000.0, -2100.0, phase="complete")
    _wait_for(lambda: svc.states_seen["uav2"] >= 2, WAIT_S, "the sensor to see uav2's states")
    assert list(svc.detections) == ["P1"]
    assert svc.detections["P1"].observer == "uav1"
    assert vehicle.drops.get("unknown_sender", 0) == 0
    doc = json.loads(svc.out_path.read_text())
    assert doc["popups"]["P1"]["detected"] and doc["popups"]["P1"]["observer"] == "uav1"
    assert doc["popups"]["P2"]["detected"] is False


def test_the_state_rate_does_not_decide_what_is_detected(service, mesh) -> None:
    """One state every 40 s of mission: a vehicle that passes P2 between them is seen."""
    svc, mission, _stop, _ = service
    vehicle = mesh(mission, "uav2", 1, extra_sources=["sensor"])
    _wait_for(lambda: "uav2" in svc.bus.members(), WAIT_S, "the sensor to see uav2")
    _first_state(svc, vehicle, 0.0, -8000.0, -5000.0)  # 10 km south of P2 (-8000, 5000)
    _state(vehicle, 40.0, -8000.0, 15000.0)  # 10 km north of it
    assert vehicle.wait(lambda: "P2" in _threats(vehicle), CLOCK.now() + WAIT_S)
    assert math.isclose(_threats(vehicle)["P2"].t_s, 40.0 * 4000.0 / 20000.0)
    assert svc.detections["P2"].vehicle_m == pytest.approx((-8000.0, -1000.0))


def test_a_threat_report_from_an_unknown_sender_is_dropped_and_counted(two_uav_popup, mesh) -> None:
    mission = load_mission(two_uav_popup)
    vehicle = mesh(mission, "uav1", 1, extra_sources=["sensor"])
    intruder = mesh(mission, "intruder", 2, member=False)
    _wait_for(lambda: "uav1" in intruder.members(), WAIT_S, "the intruder to see uav1")
    _until(
        lambda: vehicle.drops.get("unknown_sender", 0) >= 1,
        lambda: intruder.report_threat(
            "P9", (0.0, 0.0), lethal_radius_m=500.0, detect_radius_m=1.0, t_s=1.0
        ),
        "the intruder's report to be dropped",
    )
    assert _threats(vehicle) == {}


def test_a_vehicle_without_the_sensor_among_its_sources_drops_its_reports(
    two_uav_popup, mesh
) -> None:
    mission = load_mission(two_uav_popup)
    sensor = mesh(mission, "sensor", 0, member=False)
    vehicle = mesh(mission, "uav1", 1)
    _wait_for(lambda: "uav1" in sensor.members(), WAIT_S, "the sensor to see uav1")
    _until(
        lambda: vehicle.drops.get("unknown_sender", 0) >= 1,
        lambda: sensor.report_threat(
            "P1", (0.0, 0.0), lethal_radius_m=500.0, detect_radius_m=1.0, t_s=1.0
        ),
        "the sensor's report to be dropped",
    )
    assert _threats(vehicle) == {}


def test_the_sensor_is_not_counted_as_a_team_member(service, mesh) -> None:
    svc, mission, _stop, _ = service
    uav1 = mesh(mission, "uav1", 1, extra_sources=["sensor"])
    uav2 = mesh(mission, "uav2", 2, extra_sources=["sensor"])
    assert uav1.wait_for_members(["uav1", "uav2"], WAIT_S)
    _wait_for(lambda: svc.bus.members() == {"uav1", "uav2"}, WAIT_S, "the sensor to see both")
    # a report from the sensor has reached uav1: anything it declared before has, too
    _first_state(svc, uav2, 0.0, -15000.0, -2000.0)
    assert uav1.wait(lambda: "P1" in _threats(uav1), CLOCK.now() + WAIT_S)
    assert uav1.members() == {"uav1", "uav2"}
    replies = uav1.session.liveliness().get(uav1.keys.alive_all)
    tokens = {str(r.ok.key_expr) for r in replies if r.ok is not None}
    assert tokens == {uav1.keys.alive("uav1"), uav1.keys.alive("uav2")}


def test_a_monitor_with_a_vehicle_id_is_refused(two_uav_popup, mesh) -> None:
    with pytest.raises(ValueError, match="impersonate"):
        mesh(load_mission(two_uav_popup), "uav1", 0, member=False)


def test_the_service_ends_when_every_vehicle_reports_a_final_phase(service, mesh) -> None:
    svc, mission, _stop, result = service
    uav1 = mesh(mission, "uav1", 1)
    uav2 = mesh(mission, "uav2", 2)
    _wait_for(lambda: svc.bus.members() == {"uav1", "uav2"}, WAIT_S, "the sensor to see both")
    _first_state(svc, uav1, 10.0, 20000.0, 20000.0, phase="complete")
    _first_state(svc, uav2, 10.0, 20000.0, 20000.0, phase="flying")
    assert result == []
    _state(uav2, 11.0, 20000.0, 20000.0, phase="stopped")
    _wait_for(lambda: result == ["mission over"], WAIT_S, "the service to end")
    assert json.loads(svc.out_path.read_text())["ended"] == "mission over"


def test_state_samples_follow_mission_time_under_a_host_rate_cap(two_uav_popup) -> None:
    mission = load_mission(two_uav_popup)
    clock = ManualClock()
    ends = loopback_endpoints(free_ports(1))
    bus = CoopBus.open(peer_config(ends), mission.name, "uav1", ["uav1", "uav2"], clock)
    channel = ZenohChannel(bus, state_period_s=1.0, max_state_rate_hz=20.0)
    try:
        # 8 Hz telemetry over 5 mission seconds, no host time passing: one per mission second
        sent = [channel.publish_state_sample(0.125 * k, 0.0, 0.0) for k in range(41)]
        assert sum(sent) == 6 and sent[0] and sent[8] and not sent[4]
        # a fast SITL: 100 mission seconds in no host time hits the 20-sample budget
        burst = [channel.publish_state_sample(6.0 + k, 0.0, 0.0) for k in range(100)]
        assert sum(burst) == 20 - 6
        clock.t += 0.5  # half a host second refills half the budget
        assert sum(channel.publish_state_sample(200.0 + k, 0.0, 0.0) for k in range(100)) == 10
        assert bus.traffic["msgs_out"] == 6 + 14 + 10
    finally:
        channel.close()


def test_an_unchanged_status_waits_for_the_heartbeat_and_a_change_goes_at_once(
    two_uav_popup,
) -> None:
    mission = load_mission(two_uav_popup)
    clock = ManualClock()
    ends = loopback_endpoints(free_ports(1))
    bus = CoopBus.open(peer_config(ends), mission.name, "uav1", ["uav1", "uav2"], clock)
    channel = ZenohChannel(bus, status_heartbeat_s=10.0)
    status = {"t_s": 5.0, "phase": "flying", "target": "T1", "east_m": 1.0, "north_m": 2.0}
    try:
        sent = []
        for k in range(5):  # once a host second, moving: only the first goes out
            channel.publish_status({**status, "t_s": 5.0 + k, "east_m": 100.0 * k})
            sent.append(bus.traffic["msgs_out"])
            clock.t += 1.0
        assert sent == [1, 1, 1, 1, 1]
        channel.publish_status({**status, "phase": "holding"})  # a change: at once
        channel.publish_status({**status, "phase": "holding", "visited": {"T1": 9.0}})
        assert bus.traffic["msgs_out"] == 3
        clock.t += 10.0  # the heartbeat: the same status again
        channel.publish_status({**status, "phase": "holding", "visited": {"T1": 9.0}})
        assert bus.traffic["msgs_out"] == 4
    finally:
        channel.close()


def test_a_pose_sample_reaches_the_monitors_and_not_the_team(service, mesh) -> None:
    """Samples go on ``pose/<uav>``: the sensor (a monitor) hears them, a vehicle of the team
    does not subscribe to them; the status stays on ``state/<uav>``, heard by both."""
    svc, mission, _stop, _ = service
    # every status sent (no heartbeat wait): the test repeats one until it lands
    channel = ZenohChannel(mesh(mission, "uav1", 1, extra_sources=["sensor"]),
                           status_heartbeat_s=0.0)
    peer = mesh(mission, "uav2", 2, extra_sources=["sensor"])
    status = {"t_s": 5.0, "phase": "flying", "target": "T1", "east_m": 1.0, "north_m": 2.0}
    _until(lambda: svc.states_seen["uav1"] >= 1 and "uav1" in peer.states(),
           lambda: channel.publish_status(status), "the status")  # fmt: skip
    assert channel.publish_state_sample(7.0, -25000.0, -2000.0, 0.5, 120.0)
    _wait_for(lambda: "uav1" in svc.bus.poses(), WAIT_S, "the sample")
    pose = svc.bus.poses()["uav1"]
    assert (pose.t_s, pose.east_m, pose.north_m, pose.heading_rad, pose.speed_mps) == (
        7.0,
        -25000.0,
        -2000.0,
        0.5,
        120.0,
    )
    assert (svc.bus.states()["uav1"].phase, svc.bus.states()["uav1"].target) == ("flying", "T1")
    # a status sent after the sample reaches the team's vehicle; the sample never did
    _until(lambda: peer.states()["uav1"].t_s == 8.0,
           lambda: channel.publish_status({**status, "t_s": 8.0}), "the next status")  # fmt: skip
    assert peer.poses() == {} and peer.drops == {}


def test_a_solo_channel_with_zenoh_hears_only_popup_reports(service, mesh) -> None:
    svc, mission, _stop, _ = service
    channel = SoloZenohChannel(mesh(mission, "uav1", 1, extra_sources=["sensor"]))
    assert channel.gather(["uav1", "uav2"], 0.1) == ("uav1",)
    other = mesh(mission, "uav2", 2)
    _wait_for(lambda: svc.bus.members() == {"uav1", "uav2"}, WAIT_S, "the sensor to see both")
    _first_state(svc, channel.bus, -1.0, -25000.0, 5000.0)
    assert channel.publish_state_sample(0.0, -25000.0, 5000.0)
    assert channel.publish_state_sample(1.0, 0.0, 5000.0)  # through P2's circle
    events: list[Any] = []
    _wait_for(lambda: bool(events.extend(channel.poll_events()) or events), WAIT_S, "a report")
    assert [(e.kind, e.subject) for e in events] == [("popup", "P2")]
    other.close()


def test_companion_sensor_exits_cleanly_on_sigterm(two_uav_popup: Path, tmp_path: Path) -> None:
    (port,) = free_ports(1)
    argv = [sys.executable, "-m", "companion.cli", "sensor", str(two_uav_popup)]
    argv += ["--out", str(tmp_path), "--zenoh-listen", f"tcp/127.0.0.1:{port}"]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_for((tmp_path / "sensor.json").exists, 60.0, "the service to start")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err.decode()
    assert b"companion sensor: stopped" in out
    assert json.loads((tmp_path / "sensor.json").read_text())["ended"] == "stopped"


def test_companion_sensor_refuses_a_vehicle_id_as_its_source(two_uav_popup: Path) -> None:
    from companion.cli import main

    assert main(["sensor", str(two_uav_popup), "--source-id", "uav1"]) == 2


def test_a_pose_sample_leaves_the_negotiation_phase_a_newcomer_reads(service, mesh) -> None:
    svc, mission, _stop, _ = service
    bus = mesh(mission, "uav1", 1, extra_sources=["sensor"])
    channel = ZenohChannel(bus, status_heartbeat_s=0.0)
    status = {"t_s": 5.0, "phase": "flying", "east_m": 1.0, "north_m": 2.0}
    _until(lambda: svc.states_seen["uav1"] >= 1, lambda: channel.publish_status(status), "status")
    bus.begin_epoch(3)  # the negotiator notes "negotiating" in the retained state
    assert channel.publish_state_sample(6.0, 10.0, 20.0)
    _wait_for(lambda: "uav1" in svc.bus.poses(), WAIT_S, "the sample")
    assert svc.bus.poses()["uav1"].epoch == 3
    newcomer = mesh(mission, "uav2", 2)
    _until(lambda: "uav1" in newcomer.states(),
           lambda: newcomer.fetch_now(newcomer.keys.state_all, 1.0),
           "the retained state")  # fmt: skip
    last = newcomer.states()["uav1"]
    assert (last.epoch, last.phase) == (3, "negotiating")
    assert newcomer.join_epoch(WAIT_S) == 3


def _fly_args(*argv: str) -> Any:
    from companion.cli import build_parser

    cmd = ["fly", "m.toml", "--uav", "uav1", "--mavlink", "udpout:127.0.0.1:9", *argv]
    return build_parser(cmd).parse_args(cmd)


def test_fly_accepts_threat_reports_from_the_sensor_by_default(two_uav_popup) -> None:
    from companion.vehicle.fly import open_team_channel

    (port,) = free_ports(1)
    args = _fly_args("--zenoh-listen", f"tcp/127.0.0.1:{port}")
    channel = open_team_channel(args, load_mission(two_uav_popup), "uav1")
    try:
        assert isinstance(channel, ZenohChannel) and not isinstance(channel, SoloZenohChannel)
        assert channel.bus.sources == {"uav1", "uav2", "sensor"}
        assert channel.state_period_s == 1.0
    finally:
        channel.close()


def test_fly_refuses_a_vehicle_id_as_a_threat_source(two_uav_popup) -> None:
    from companion.mission import MissionError
    from companion.vehicle.fly import open_team_channel

    args = _fly_args("--threat-source", "uav2")
    with pytest.raises(MissionError, match="vehicle of the mission"):
        open_team_channel(args, load_mission(two_uav_popup), "uav1")


def test_fly_solo_with_zenoh_options_gets_a_listening_solo_channel(two_uav_popup) -> None:
    from companion.vehicle.fly import _zenoh_given, open_team_channel

    (port,) = free_ports(1)
    args = _fly_args("--solo", "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--threat-source", "gs")
    assert _zenoh_given(args) and not _zenoh_given(_fly_args("--solo"))
    channel = open_team_channel(args, load_mission(two_uav_popup), "uav1", solo=True)
    try:
        assert isinstance(channel, SoloZenohChannel)
        assert channel.bus.sources == {"uav1", "uav2", "gs"}
    finally:
        channel.close()
