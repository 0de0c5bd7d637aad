"""``companion fly --solo`` against the bundled SITL over real loopback UDP."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from companion.comms import CoopBus, MonotonicClock
from companion.comms.config import peer_config
from companion.comms.local import free_ports
from companion.geometry import point_polyline_distance
from companion.mission import load_mission
from companion.run.sensor import SensorService
from tests.conftest import (
    MISSIONS,
    ROOT,
    UdpRelay,
    companion,
    flown_turn_rate_max_deg_s,
    sitl_for_mission,
    write_mission_variant,
)

pytestmark = pytest.mark.slow


def _solo_args(mission: Path, out: Path, url: str) -> list[str]:
    """``companion fly`` arguments of the solo vehicle of these tests."""
    return ["fly", str(mission), "--uav", "uav1", "--mavlink", url, "--solo",
            "--speedup", "20", "--out", str(out)]  # fmt: skip


def _fly(mission: Path, out: Path, url: str, *extra: str) -> dict:
    proc = companion(*_solo_args(mission, out, url), *extra, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / "vehicles" / "uav1.json").read_text())


def test_solo_flight_arrives_on_the_radar_boundary_at_the_planned_tot(tmp_path: Path) -> None:
    mission = write_mission_variant(
        MISSIONS / "popup.toml", tmp_path / "m.toml", drop=("popup_threat",)
    )
    with sitl_for_mission(mission, speedup=20.0) as sitl:
        report = _fly(mission, tmp_path / "out", sitl.endpoints[0].udp_url)
    m = load_mission(mission)
    assert report["status"] == "complete"
    assert set(report["arrivals_s"]) == {t.id for t in m.targets}
    planned = {team["target"]: team["tot_s"] for team in report["teams"]}  # last plan per target
    for target, t_arr in report["arrivals_s"].items():
        assert abs(t_arr - planned[target]) < 1.0, (target, t_arr - planned[target])
    assert report["commanded_turn_rate_max_deg_s"] <= m.uavs[0].turn_rate_max_deg_s + 1e-9
    assert flown_turn_rate_max_deg_s(report["track"]) <= 1.01 * m.uavs[0].turn_rate_max_deg_s
    # the flown track really reaches each target's radar boundary (segments between samples)
    track = report["track"]
    flown = np.column_stack([track["east_m"], track["north_m"]])
    for t in m.targets:
        assert point_polyline_distance(np.asarray(t.position_m), flown) <= t.radar_radius_m


@contextmanager
def _sensor_service(mission_path: Path) -> Iterator[tuple[SensorService, int]]:
    """The pop-up sensor service in a thread, listening on a free loopback port."""
    (port,) = free_ports(1)
    mission = load_mission(mission_path)
    conf = peer_config([f"tcp/127.0.0.1:{port}"])
    ids = [u.id for u in mission.uavs]
    bus = CoopBus.open(conf, mission.name, "sensor", ids, MonotonicClock(), member=False)
    service = SensorService(bus, mission)
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield service, port
    finally:
        stop.set()
        thread.join(timeout=10.0)
        bus.close()


def test_solo_flight_replans_around_both_popups(tmp_path: Path) -> None:
    """The lone vehicle learns the pop-ups from the sensor service's reports (Zenoh)."""
    mission = MISSIONS / "popup.toml"
    with sitl_for_mission(mission, speedup=20.0) as sitl, _sensor_service(mission) as (svc, port):
        (own,) = free_ports(1)
        zenoh = ("--zenoh-listen", f"tcp/127.0.0.1:{own}")
        zenoh += ("--zenoh-connect", f"tcp/127.0.0.1:{port}")
        report = _fly(mission, tmp_path / "out", sitl.endpoints[0].udp_url, *zenoh)
    assert set(svc.detections) == {"P1", "P2"}
    assert {d.observer for d in svc.detections.values()} == {"uav1"}
    assert set(report["popups_known"]) == {"P1", "P2"}
    assert report["replans"] >= 3  # two pop-ups, then the second target
    m = load_mission(mission)
    # after each detection the plan avoids the pop-up's lethal circle
    e, n = np.asarray(report["track"]["east_m"]), np.asarray(report["track"]["north_m"])
    for p in m.popup_threats:
        assert np.min(np.hypot(e - p.position_m[0], n - p.position_m[1])) > p.lethal_radius_m
    assert math.isfinite(report["arrivals_s"]["T2"])


def _popen_fly(mission: Path, out: Path, url: str) -> subprocess.Popen:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "fly.log", "w") as log:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion.cli",
                "--log-level",
                "INFO",
                *_solo_args(mission, out, url),
            ],  # fmt: skip
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
        )


def _wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_killing_the_companion_mid_flight_leaves_the_sitl_loitering(tmp_path: Path) -> None:
    mission = write_mission_variant(
        MISSIONS / "popup.toml", tmp_path / "m.toml", drop=("popup_threat",)
    )
    with sitl_for_mission(mission, speedup=20.0) as sitl:
        ap = sitl.autopilots[0]
        proc = _popen_fly(mission, tmp_path / "out", sitl.endpoints[0].udp_url)
        try:
            assert _wait_for(lambda: ap.mode_name() == "OFFBOARD", 60), ap.mode_name()
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
            assert _wait_for(lambda: ap.mode_name() == "AUTO.LOITER", 10), ap.mode_name()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def test_a_5_s_link_outage_is_reported_and_the_flight_resumes(tmp_path: Path) -> None:
    mission = write_mission_variant(
        MISSIONS / "popup.toml", tmp_path / "m.toml", drop=("popup_threat",)
    )
    out = tmp_path / "out"
    with sitl_for_mission(mission, speedup=20.0) as sitl:
        relay = UdpRelay(sitl.endpoints[0].udp_port)
        ap = sitl.autopilots[0]
        proc = _popen_fly(mission, out, f"udpout:127.0.0.1:{relay.port}")
        status = out / "vehicles" / "uav1.status.json"
        try:
            # cut once the plan is flown (an outage during the start sequence fails the start)
            assert _wait_for(
                lambda: status.exists() and json.loads(status.read_text())["phase"] == "flying",
                60,
            )
            assert ap.mode_name() == "OFFBOARD"
            relay.cut.set()
            time.sleep(5.0)  # the outage itself is what is under test
            relay.cut.clear()
            assert proc.wait(timeout=240) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            relay.close()
    report = json.loads((out / "vehicles" / "uav1.json").read_text())
    kinds = [e["kind"] for e in report["events"]]
    assert "link_link_lost" in kinds and "link_link_restored" in kinds
    assert kinds.index("link_link_lost") < kinds.index("link_link_restored")
    assert report["status"] == "complete" and len(report["arrivals_s"]) == 2
    # after the outage the vehicle was replanned, and the new plan was flown on time
    t_restored = next(e["t_s"] for e in report["events"] if e["kind"] == "link_link_restored")
    last = report["teams"][-1]
    assert last["t_start_s"] > t_restored
    assert abs(report["arrivals_s"][last["target"]] - last["tot_s"]) < 1.0


def test_a_mission_faster_than_the_autopilot_allows_exits_2_naming_both_speeds(
    tmp_path: Path,
) -> None:
    """The SITL's autopilot is set up for 90-150 m/s (FW_AIRSPD_MAX 150); a mission asking its
    vehicle for 170 m/s is refused before take-off, with both values named."""
    flown = write_mission_variant(
        MISSIONS / "popup.toml", tmp_path / "m.toml", drop=("popup_threat",)
    )
    raw = tomllib.loads(flown.read_text())
    faster = write_mission_variant(
        flown, tmp_path / "faster.toml", uav=[{**raw["uav"][0], "speed_max_mps": 170.0}]
    )
    with sitl_for_mission(flown, speedup=20.0) as sitl:
        proc = companion(*_solo_args(faster, tmp_path / "out", sitl.endpoints[0].udp_url),
                         timeout=60)
        assert sitl.autopilots[0].mode_name() != "OFFBOARD"  # never handed over
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "mission uav1 speed_max_mps 170 > autopilot FW_AIRSPD_MAX 150" in proc.stderr


@pytest.mark.parametrize("option", ["--telemetry-max-host-hz", "--setpoint-max-host-hz"])
def test_a_negative_host_rate_cap_exits_2_naming_the_option(option: str) -> None:
    proc = companion("fly", str(MISSIONS / "case_study.toml"), "--uav", "uav1",
                     "--mavlink", "udpout:127.0.0.1:9", "--solo", option, "-1", timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert f"{option} = -1.0: must be >= 0" in proc.stderr


def test_a_client_whose_router_never_answers_exits_1_saying_so(tmp_path: Path) -> None:
    # it waits its connect timeout (60 s by default; 1.5 s here), then gives its autopilot
    # back and exits 1, without a traceback
    mission = MISSIONS / "popup.toml"
    port = free_ports(1)[0]
    with sitl_for_mission(mission, speedup=20.0) as sitl:
        proc = companion("fly", str(mission), "--uav", "uav1", "--mavlink",
                         sitl.endpoints[0].udp_url, "--speedup", "20", "--zenoh-mode", "client",
                         "--zenoh-connect", f"tcp/127.0.0.1:{port}",
                         "--zenoh-set", "connect/timeout_ms=1500", timeout=120)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "uav1: the team's Zenoh session did not open" in proc.stderr
    assert "Traceback" not in proc.stderr
