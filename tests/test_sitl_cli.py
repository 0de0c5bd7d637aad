"""``companion sitl`` as a user runs it: endpoints printed, mission starts, clean SIGTERM."""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pymap3d
import pytest

from companion.mission import load_mission
from sim.cli import STATS_LINE_PREFIX, SitlUsageError, config_from_args, register
from sim.client import MavClient
from tests.conftest import free_port_block

ROOT = Path(__file__).resolve().parents[1]


def _start(args: list[str]) -> tuple[subprocess.Popen[str], queue.Queue[str]]:
    """The CLI as a subprocess, its output lines pumped into a queue (``proc.pump``)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "sitl", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
    )  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    proc.pump = thread  # type: ignore[attr-defined]
    return proc, lines


def _lines_until(lines: queue.Queue[str], pred, timeout_s: float = 15.0) -> list[str]:
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            seen.append(lines.get(timeout=0.1))
        except queue.Empty:
            continue
        if pred(seen):
            return seen
    raise AssertionError(f"timed out; output so far: {''.join(seen)}")


def _stop(proc: subprocess.Popen[str], lines: queue.Queue[str]) -> str:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    proc.pump.join(timeout=5)  # type: ignore[attr-defined]
    tail = []
    while not lines.empty():
        tail.append(lines.get())
    assert proc.stdout is not None
    proc.stdout.close()
    return "".join(tail)


def test_sitl_command_prints_endpoints_and_stops_cleanly_on_sigterm():
    base = free_port_block(2)
    proc, lines = _start(
        ["--vehicles", "2", "--base-port", str(base), "--no-tcp", "--speedup", "5"]
    )
    try:
        seen = _lines_until(lines, lambda s: sum("sysid" in x for x in s) == 2)
        text = "".join(seen)
        assert f"vehicle 0: sysid 1  udp:127.0.0.1:{base}" in text
        assert f"vehicle 1: sysid 2  udp:127.0.0.1:{base + 10}" in text
        with MavClient("127.0.0.1", base + 10) as c:
            assert c.wait("HEARTBEAT").get_srcSystem() == 2
    finally:
        tail = _stop(proc, lines)
    assert proc.returncode == 0
    assert "SITL stopped" in tail
    # per vehicle: what its setpoint stream looked like (none here)
    assert "vehicle 1: 0 setpoints (0 taken on arrival, 0 malformed), longest gap 0.00 s" in tail


def test_sitl_command_starts_vehicles_where_the_mission_puts_them():
    path = ROOT / "missions" / "small_plane.toml"
    if not path.exists():
        pytest.skip("missions/small_plane.toml not there yet")
    mission = load_mission(path)
    base = free_port_block(len(mission.uavs))
    proc, lines = _start(["--mission", str(path), "--base-port", str(base), "--no-tcp"])
    try:
        _lines_until(lines, lambda s: sum("sysid" in x for x in s) == len(mission.uavs))
        home = mission.mission.home
        for i, uav in enumerate(mission.uavs):
            with MavClient("127.0.0.1", base + 10 * i) as c:
                gp = c.wait("GLOBAL_POSITION_INT")
            e, n, _ = pymap3d.geodetic2enu(gp.lat * 1e-7, gp.lon * 1e-7, home.alt_m,
                                           home.lat_deg, home.lon_deg, home.alt_m)  # fmt: skip
            assert math.hypot(e - uav.start_m[0], n - uav.start_m[1]) < 1.0
            assert gp.hdg == pytest.approx(uav.heading_deg * 100.0, abs=1.0)
    finally:
        _stop(proc, lines)
    assert proc.returncode == 0


def test_sitl_command_exits_2_on_a_bad_command_line():
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "sitl", "--speedup", "0", "--no-tcp"],
        capture_output=True, text=True, cwd=ROOT, timeout=30,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "speedup" in proc.stderr


def test_sitl_command_prints_its_effective_speedup_and_a_json_stats_line_at_shutdown():
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "sitl", "--no-tcp", "--base-port", "0",
         "--speedup", "5", "--duration", "3"],
        capture_output=True, text=True, cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "effective speed-up" in proc.stdout
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith(STATS_LINE_PREFIX)
    stats = json.loads(last[len(STATS_LINE_PREFIX):])
    assert stats["speedup"] == 5.0
    assert stats["sim_time_s"] == pytest.approx(3.0)
    assert 0.0 < stats["effective_speedup"] <= 5.0 * 1.05
    assert stats["unstamped"] == [0] and stats["setpoint_gaps"] == [[]]


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    subparsers = parser.add_subparsers()
    register(subparsers)
    return parser.parse_args(["sitl", *argv])


def test_sysid_base_numbers_the_vehicles_from_it():
    config = config_from_args(_args("--vehicles", "3", "--sysid-base", "11"))
    assert config.base_sysid == 11


def test_sysids_give_each_vehicle_its_own_system_id():
    config = config_from_args(_args("--vehicles", "3", "--sysids", "4,9,2"))
    assert [s.sysid for s in config.vehicle_specs()] == [4, 9, 2]


def test_sysids_for_another_number_of_vehicles_is_a_usage_error():
    with pytest.raises(SitlUsageError):
        config_from_args(_args("--vehicles", "3", "--sysids", "4,9"))


def test_guided_lags_are_on_unless_turned_off():
    assert not config_from_args(_args("--vehicles", "2", "--no-guided-lags")).guided_lags
    assert config_from_args(_args("--vehicles", "2")).guided_lags
    assert config_from_args(_args("--vehicles", "2", "--guided-lags")).guided_lags


def test_companion_pacing_is_on_for_a_second_unless_turned_off():
    assert config_from_args(_args("--vehicles", "2")).pace_max_wait_wall_s == 1.0
    off = config_from_args(_args("--vehicles", "2", "--pace-wall-s", "0"))
    assert off.pace_max_wait_wall_s == 0
