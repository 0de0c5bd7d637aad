"""Shared fixtures: a bundled SITL on ephemeral loopback ports, and mission helpers."""

from __future__ import annotations

import importlib.util
import json
import random
import socket
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from companion.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def load_tool(relpath: str) -> ModuleType:
    """Import a script under ``tools/`` (not a package) as a module named after its file;
    registered in ``sys.modules``, where dataclasses and pickling look their module up."""
    path = ROOT / relpath
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module


def wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.01) -> bool:
    """Whether ``predicate`` came true within ``timeout_s`` (polling a condition with a
    deadline, not a sleep as synchronisation)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def ardupilot_take_off(c: Any) -> None:
    """Take an ArduPilot-flavour SITL vehicle off the way ArduPlane wants it (``c`` a
    :class:`sim.client.MavClient`): pre-arm healthy, mode TAKEOFF, arm, "Takeoff complete"."""
    from pymavlink.dialects.v20 import ardupilotmega as m

    c.wait("SYS_STATUS", lambda s: s.onboard_control_sensors_health
           & m.MAV_SYS_STATUS_PREARM_CHECK)  # fmt: skip
    c.command_long(1, m.MAV_CMD_DO_SET_MODE, 1.0, 13)  # TAKEOFF
    assert c.ack(m.MAV_CMD_DO_SET_MODE) == m.MAV_RESULT_ACCEPTED
    c.command_long(1, m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert c.ack(m.MAV_CMD_COMPONENT_ARM_DISARM) == m.MAV_RESULT_ACCEPTED
    c.wait("STATUSTEXT", lambda s: "Takeoff complete" in s.text, timeout_s=15.0)


def free_port_block(n: int) -> int:
    """A base port whose ``base + 10 i`` (i < n) are all free UDP ports on 127.0.0.1 now
    (the SITL's port layout)."""
    for _ in range(50):
        base = random.randint(20000, 60000 - 10 * n)
        socks = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + 10 * i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port block")


@contextmanager
def sitl_for_mission(mission_path: Path, **overrides: Any) -> Iterator[Any]:
    """A SITL thread flying every vehicle of a mission, on ephemeral 127.0.0.1 UDP ports."""
    from sim.cli import specs_from_mission
    from sim.server import SitlConfig, SitlServer

    mission = load_mission(mission_path)
    home = mission.mission.home
    specs = specs_from_mission(mission)
    config = dict(
        vehicles=len(specs),
        specs=specs,
        base_port=0,
        tcp_base_port=None,
        speedup=20.0,
        home_lat_deg=home.lat_deg,
        home_lon_deg=home.lon_deg,
        home_alt_m=home.alt_m,
        airborne=True,
    )
    config.update(overrides)
    with SitlServer(SitlConfig(**config)).running() as server:
        yield server


def write_mission_variant(src: Path, dst: Path, drop: tuple[str, ...] = (), **tables: Any) -> Path:
    """Copy a mission TOML, dropping whole tables/arrays (e.g. ``popup_threat``)."""
    raw = tomllib.loads(src.read_text())
    for key in drop:
        raw.pop(key, None)
    raw.update(tables)
    dst.write_text(_to_toml(raw))
    return dst


def _to_toml(raw: dict[str, Any]) -> str:
    lines: list[str] = []
    scalars = {k: v for k, v in raw.items() if not isinstance(v, dict | list) or _is_inline(v)}
    for k, v in scalars.items():
        lines.append(f"{k} = {_val(v)}")
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {_val(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"\n[[{k}]]")
                lines += [f"{kk} = {_val(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def _is_inline(v: Any) -> bool:
    return isinstance(v, list) and not (v and isinstance(v[0], dict))


def _val(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_val(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    return repr(v)


def companion(*args: str, timeout: float = 300.0, **kw: Any) -> subprocess.CompletedProcess[str]:
    """Run the ``companion`` CLI in a subprocess (as a user would)."""
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        **kw,
    )


def fly_team_commands(
    mission_path: Path, sitl: Any, out: Path, *, speedup: float, extra: tuple[str, ...] = ()
) -> list[list[str]]:
    """One ``companion fly`` command per vehicle: full Zenoh mesh on loopback, free ports."""
    mission = load_mission(mission_path)
    from companion.comms.local import free_ports

    ports = free_ports(len(mission.uavs))
    cmds = []
    for i, u in enumerate(mission.uavs):
        connect = [
            a
            for j, p in enumerate(ports)
            if j != i
            for a in ("--zenoh-connect", f"tcp/127.0.0.1:{p}")
        ]
        cmds.append(
            [
                sys.executable,
                "-m",
                "companion.cli",
                "--log-level",
                "INFO",
                "fly",
                str(mission_path),
                "--uav",
                u.id,
                "--mavlink",
                sitl.endpoints[i].udp_url,
                "--speedup",
                str(speedup),
                "--out",
                str(out),
                "--zenoh-listen",
                f"tcp/127.0.0.1:{ports[i]}",
                *connect,
                *extra,
            ]
        )
    return cmds


class UdpRelay:
    """A UDP relay between a MAVLink client and a server port that a test can cut.

    The client talks to ``relay.port``; datagrams go to ``server_port`` and replies back to
    the client. While ``cut`` is set every datagram is dropped (a radio link gone quiet).
    """

    def __init__(self, server_port: int) -> None:
        import socket
        import threading

        self.server = ("127.0.0.1", server_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.cut = threading.Event()
        self._stop = threading.Event()
        self._client: tuple[str, int] | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if self.cut.is_set():
                continue
            if addr == self.server:
                if self._client is not None:
                    self.sock.sendto(data, self._client)
            else:
                self._client = addr
                self.sock.sendto(data, self.server)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def assignments_by_epoch(vehicles: Iterable[dict[str, Any]]) -> dict[int, set[str]]:
    """Each agreed epoch of the vehicles' reports -> the distinct G* its members logged (as
    sorted JSON): one each where the team agreed."""
    out: dict[int, set[str]] = {}
    for v in vehicles:
        for e in v["epoch_log"]:
            if e["agreed"]:
                out.setdefault(e["epoch"], set()).add(json.dumps(e["assignment"], sort_keys=True))
    return out


def flight_misses(targets: dict[str, Any], vehicles: dict[str, dict[str, Any]]) -> list[Any]:
    """Every way a flight missed the paper's claims, with its figures (empty: none).

    ``targets`` is a report's (``companion/run/report.py``), ``vehicles`` the per-vehicle
    reports. A miss is: a target not visited; a team member without an arrival on the radar
    boundary (``missing``) or that left its team on a late plan (``dropped``); a team whose
    arrivals spread over 1 s or more; an arrival 1 s or more off TOT*; a flown turn rate (from
    the telemetry track) above the vehicle's limit. No miss is excused.
    """
    misses: list[Any] = []
    for tid, t in targets.items():
        if not t.get("visited", True):
            misses.append((tid, "not visited"))
        for key in ("missing", "dropped"):
            if t.get(key):
                misses.append((tid, key, t[key]))
        if t["spread_s"] is not None and t["spread_s"] >= 1.0:
            misses.append((tid, "spread_s", round(t["spread_s"], 3)))
        for u, err in t["tot_error_s"].items():
            if abs(err) >= 1.0:
                misses.append((tid, "tot_error_s", u, round(err, 3)))
    for u, v in vehicles.items():
        flown = flown_turn_rate_max_deg_s(v["track"])
        if flown > 1.01 * v["turn_rate_limit_deg_s"]:
            misses.append((u, "flown turn rate deg/s", round(flown, 2), v["turn_rate_limit_deg_s"]))
    return misses


def flown_turn_rate_max_deg_s(track: dict[str, list[float]]) -> float:
    """The largest turn rate flown, from the telemetry track's headings (samples at least
    0.2 s apart, headings unwrapped)."""
    t = np.asarray(track["t_s"], dtype=float)
    if len(t) < 2:
        return 0.0
    h = np.unwrap(np.asarray(track["heading_rad"], dtype=float))
    dt, dh = np.diff(t), np.diff(h)
    ok = dt >= 0.2
    return float(np.degrees(np.abs(dh[ok] / dt[ok])).max(initial=0.0))
