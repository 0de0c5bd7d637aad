"""``companion sitl`` as a user runs it: endpoints printed, mission starts, clean SIGTERM."""

from __future__ import annotations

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
