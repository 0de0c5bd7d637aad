"""Clients nobody here wrote talk to the bundled SITL: MAVSDK (native, 4.x) and MAVProxy."""

from __future__ import annotations

import math
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from sim.server import SitlConfig, SitlServer

pytestmark = pytest.mark.slow  # third-party clients: a few seconds each


@contextmanager
def sitl(**kw) -> Iterator[SitlServer]:
    with SitlServer(SitlConfig(base_port=0, tcp_base_port=0, speedup=5.0, **kw)).running() as s:
        yield s


def _until(cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)  # polling a foreign library's getter, not synchronising
    return cond()


@pytest.mark.parametrize(
    ("flavor", "transport", "mode_name"),
    [("px4", "udp", "POSCTL"), ("ardupilot", "tcp", "MANUAL")],
)
def test_mavsdk_reads_position_and_flight_mode_and_arms(flavor, transport, mode_name):
    mavsdk = pytest.importorskip("mavsdk")
    if not hasattr(mavsdk, "Mavsdk"):
        pytest.skip("needs the native MAVSDK binding (mavsdk >= 4)")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    with sitl(flavor=flavor, prearm_delay_s=0.5) as server:
        ep = server.endpoints[0]
        url = (
            f"tcpout://{ep.host}:{ep.tcp_port}"
            if transport == "tcp"
            else f"udpout://{ep.host}:{ep.udp_port}"
        )
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        sdk = mavsdk.Mavsdk(cfg)
        try:
            assert sdk.add_any_connection(url) == mavsdk.ConnectionResult.SUCCESS
            system = sdk.first_autopilot(10.0)
            assert system is not None and system.get_system_id() == ep.sysid
            telemetry, action = Telemetry(system), Action(system)
            assert _until(lambda: math.isfinite(telemetry.position().latitude_deg), 10.0)
            pos = telemetry.position()
            assert pos.latitude_deg == pytest.approx(server.config.home_lat_deg, abs=1e-5)
            assert pos.longitude_deg == pytest.approx(server.config.home_lon_deg, abs=1e-5)
            assert telemetry.flight_mode() == FlightMode[mode_name]  # decoded per flavour
            assert server.autopilots[0].mode_name() == mode_name
            assert _until(lambda: server.autopilots[0].prearm_ok(server.sim_time_s), 5.0)
            action.arm()
            assert _until(telemetry.armed, 5.0)
            assert server.autopilots[0].armed
        finally:
            sdk.destroy()


def _mavproxy() -> str:
    exe = Path(sys.executable).with_name("mavproxy.py")
    if exe.exists():
        return str(exe)
    found = shutil.which("mavproxy.py")
    if found is None:
        pytest.skip("mavproxy.py not installed")
    return found


def _read_lines(proc: subprocess.Popen[str], out: queue.Queue[str]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        out.put(line)


@pytest.mark.parametrize(("flavor", "mode"), [("ardupilot", "LOITER"), ("px4", "LOITER")])
def test_mavproxy_connects_and_shows_the_flight_mode(tmp_path, flavor, mode):
    with sitl(flavor=flavor, airborne=True) as server:
        ep = server.endpoints[0]
        cmd = [
            _mavproxy(), f"--master={ep.udp_url}", "--non-interactive",
            "--default-modules=mode", "--cmd=mode", f"--state-basedir={tmp_path}",
        ]  # fmt: skip
        env = dict(os.environ, HOME=str(tmp_path))
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
            cwd=tmp_path,
        )  # fmt: skip
        lines: queue.Queue[str] = queue.Queue()
        reader = threading.Thread(target=_read_lines, args=(proc, lines), daemon=True)
        reader.start()
        seen: list[str] = []
        try:
            deadline = time.monotonic() + 15.0
            while time.monotonic() < deadline:
                try:
                    seen.append(lines.get(timeout=0.2))
                except queue.Empty:
                    continue
                if any(f"Mode {mode}" in s for s in seen):
                    break
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            reader.join(timeout=5)
            assert proc.stdout is not None
            proc.stdout.close()
        text = "".join(seen)
        assert f"Detected vehicle {ep.sysid}:1" in text, text
        assert f"Mode {mode}" in text, text
        if flavor == "ardupilot":
            assert "GUIDED" in text  # MAVProxy lists ArduPlane's modes for this vehicle
