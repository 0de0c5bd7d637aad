"""Benchmark of the bundled SITL: vehicles x speed-up on one core, and setpoint jitter.

Three measurements, each in one run of this script:

1. Physics+telemetry cost per vehicle-step without sockets (the baseline: one vehicle),
   and the ratio for N vehicles (cost per vehicle-step / baseline).
2. A SITL *process* (its own core) with N vehicles, 50 Hz physics, 10 Hz position
   telemetry, each vehicle in PX4 OFFBOARD fed 20 Hz (sim) setpoints by a load process,
   at several speed-ups: achieved speed-up / requested, SITL CPU share of one core, lag
   events.  "Sustained" = achieved >= 98 % of requested with no lag event.
3. Setpoint stream jitter at real time, measured at the receiving side (the SITL stamps
   each SET_POSITION_TARGET_LOCAL_NED's arrival): |interval - 50 ms| p50 / p99 / max.

Usage::

    python tools/bench_sitl.py [--vehicles 20] [--speedups 1,10,20,40] [--seconds 6]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import socket
import statistics
import threading
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from sim.autopilot import Autopilot, AutopilotOptions
from sim.server import SitlConfig, SitlServer, default_specs

CONSOLE = Console()
M = mavlink


def physics_cost_s(n_vehicles: int, steps: int = 2000) -> float:
    """Seconds per vehicle-step (physics + due telemetry encoding), no sockets."""
    specs = default_specs(n_vehicles)
    aps = [
        Autopilot(AutopilotOptions(sysid=i + 1, airborne=True), s.params, s.start)
        for i, s in enumerate(specs)
    ]
    dt = 0.02
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        t = k * dt
        for ap in aps:
            ap.step(dt, t)
            ap.due(t)
    return (time.perf_counter() - t0) / (steps * n_vehicles)


def _sitl_process(config: SitlConfig, wall_s: float, q: Any) -> None:
    server = SitlServer(config)
    q.put([e.udp_port for e in server.endpoints])
    stop = threading.Event()
    timer = threading.Timer(wall_s, stop.set)
    t0, c0 = time.monotonic(), time.process_time()
    timer.start()
    server.run(stop)
    wall, cpu = time.monotonic() - t0, time.process_time() - c0
    jitter = []
    for i in range(config.vehicles):
        arr = server.setpoint_arrivals_wall_s(i)
        jitter += [abs((b - a) - 0.05 / config.speedup) for a, b in zip(arr, arr[1:], strict=False)]
    q.put(
        {
            "sim_s": server.sim_time_s,
            "wall_s": wall,
            "cpu_s": cpu,
            "lag_events": server.stats.lag_events,
            "messages_in": server.stats.messages_in,
            "sent_datagrams": server.stats.sent_datagrams,
            "modes": [ap.mode_name() for ap in server.autopilots],
            "jitter_s": sorted(jitter),
        }
    )
    server.close()


def _setpoint_packets(sysid: int) -> tuple[bytes, bytes, bytes]:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=191)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 0, 3).pack(mav)
    mask = (
        M.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    )
    sp = mav.set_position_target_local_ned_encode(
        0, sysid, 1, M.MAV_FRAME_LOCAL_NED, mask, 300.0, 0.0, -100.0, 0.0, 23.0, 0.0,
        0, 0, 0, 0, 0.05,
    ).pack(mav)  # fmt: skip
    mode = mav.command_long_encode(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    return hb, sp, mode.pack(mav)


def _load(ports: list[int], speedup: float, wall_s: float, rate_hz: float = 20.0) -> int:
    """Stream setpoints at ``rate_hz`` sim-Hz to every vehicle; drain telemetry unparsed."""
    socks = []
    packets = []
    for i, port in enumerate(ports):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("127.0.0.1", port))
        s.setblocking(False)
        socks.append(s)
        packets.append(_setpoint_packets(i + 1))
    period = 1.0 / (rate_hz * speedup)
    t0 = time.monotonic()
    next_t = t0
    next_hb = t0
    sent = 0
    while (now := time.monotonic()) - t0 < wall_s:
        if now >= next_hb:
            for s, (hb, _, mode) in zip(socks, packets, strict=True):
                s.send(hb)
                if now - t0 > 2.0 / speedup:
                    s.send(mode)  # OFFBOARD once the stream has flowed > 1 s (sim)
            next_hb = now + 0.5
        if now >= next_t:
            for s, (_, sp, _) in zip(socks, packets, strict=True):
                s.send(sp)
                sent += 1
            next_t += period
            if next_t < now - 10 * period:  # the load itself cannot keep up: skip
                next_t = now + period
        for s in socks:
            try:
                while True:
                    s.recv(65535)
            except (BlockingIOError, ConnectionRefusedError):
                pass
        sleep = next_t - time.monotonic()
        if sleep > 0:
            time.sleep(min(sleep, 0.002))
    for s in socks:
        s.close()
    return sent


def run_sitl_load(n: int, speedup: float, wall_s: float) -> dict[str, Any]:
    """One SITL process with ``n`` vehicles at ``speedup`` under setpoint load."""
    config = SitlConfig(
        vehicles=n, base_port=0, tcp_base_port=None, speedup=speedup, airborne=True,
        flavor="px4", telemetry_hz=10.0, physics_hz=50.0,
    )  # fmt: skip
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    proc = ctx.Process(target=_sitl_process, args=(config, wall_s, q))
    proc.start()
    ports = q.get(timeout=30)
    sent = _load(ports, speedup, wall_s)
    result = q.get(timeout=60)
    proc.join(timeout=30)
    result["setpoints_sent"] = sent
    result["speedup"] = speedup
    result["vehicles"] = n
    return result


def _pct(xs: list[float], p: float) -> float:
    if not xs:
        return math.nan
    return xs[min(len(xs) - 1, int(p * len(xs)))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--speedups", default="1,10,20,30")
    ap.add_argument("--sweep", default="40,60", help="more vehicle counts, run at 10x")
    ap.add_argument("--seconds", type=float, default=6.0, help="wall seconds per SITL run")
    ap.add_argument("--physics-steps", type=int, default=2000, help="steps per physics timing")
    ap.add_argument("--quick", action="store_true", help="smoke run: 5 vehicles at 10x, 2 s")
    args = ap.parse_args(argv)
    if args.quick:
        args.vehicles, args.speedups, args.sweep = 5, "10", ""
        args.seconds, args.physics_steps = 2.0, 200
    speedups = [float(s) for s in args.speedups.split(",")]
    cases = [(args.vehicles, s) for s in speedups]
    cases += [(int(n), 10.0) for n in args.sweep.split(",") if n]

    load1, _, _ = os.getloadavg()
    CONSOLE.print(f"machine: {os.cpu_count()} cores, load average {load1:.2f} at start")
    base = physics_cost_s(1, args.physics_steps)
    t = Table(title="physics + telemetry per vehicle-step (no sockets)")
    for col in ("vehicles", "us / vehicle-step", "ratio to 1 vehicle", "max vehicles @50 Hz x10"):
        t.add_column(col, justify="right")
    for n in (1, 5, 20, 50):
        cost = base if n == 1 else physics_cost_s(n, args.physics_steps)
        t.add_row(str(n), f"{cost * 1e6:.1f}", f"{cost / base:.2f}", f"{1 / (cost * 50 * 10):.0f}")
    CONSOLE.print(t)

    runs = []
    with Progress(console=CONSOLE) as progress:
        task = progress.add_task("SITL under load", total=len(cases))
        for n, s in cases:
            runs.append(run_sitl_load(n, s, args.seconds))
            progress.advance(task)
    t = Table(title="one SITL process, 50 Hz physics, 10 Hz telemetry, 20 Hz setpoints in")
    cols = (
        "vehicles", "speed-up", "achieved", "ratio", "lag events", "sustained",
        "SITL CPU share", "CPU s / sim s", "max speed-up, free core", "OFFBOARD",
    )  # fmt: skip
    for col in cols:
        t.add_column(col, justify="right")
    for r in runs:
        achieved = r["sim_s"] / r["wall_s"]
        ratio = achieved / r["speedup"]
        ok = ratio >= 0.98 and r["lag_events"] == 0
        offboard = sum(m == "OFFBOARD" for m in r["modes"])
        cpu_per_sim = r["cpu_s"] / max(r["sim_s"], 1e-9)
        t.add_row(
            str(r["vehicles"]), f"{r['speedup']:g}", f"{achieved:.2f}", f"{ratio:.3f}",
            str(r["lag_events"]), "yes" if ok else "NO", f"{r['cpu_s'] / r['wall_s']:.0%}",
            f"{cpu_per_sim:.3f}", f"{1.0 / cpu_per_sim:.1f}", f"{offboard}/{r['vehicles']}",
        )  # fmt: skip
    CONSOLE.print(t)
    rt = [r for r in runs if r["speedup"] == 1.0 and r["vehicles"] == args.vehicles]
    if rt:
        j = rt[0]["jitter_s"]
        CONSOLE.print(
            f"setpoint jitter at real time, 20 Hz x {args.vehicles} vehicles, received side: "
            f"p50 {_pct(j, 0.5) * 1e3:.2f} ms, p99 {_pct(j, 0.99) * 1e3:.2f} ms, "
            f"max {max(j) * 1e3 if j else math.nan:.2f} ms over {len(j)} intervals"
            f" (mean {statistics.fmean(j) * 1e3 if j else math.nan:.2f} ms)"
        )
    load1, _, _ = os.getloadavg()
    CONSOLE.print(f"load average {load1:.2f} at the end (other processes share the 2 cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
