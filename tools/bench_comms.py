"""Benchmark: one negotiation epoch over real Zenoh peers on loopback, 5 and 20 vehicles.

Every vehicle runs its own :class:`companion.comms.Negotiator` in its own thread of this one
process (peer mode, multicast off, explicit 127.0.0.1 endpoints, full mesh); the planning
functions are synthetic and cheap (a cheapest-target assignment, an interval-intersection
TOT), so the figures are the communication manager's own cost: tables, assignment digests,
coordination functions and TOT digests, all agreed. Payloads have realistic sizes (a table of
``--targets`` entries, coordination functions of ``--segments`` pieces).

Baseline, measured in the same process: one Zenoh put -> remote callback between two of the
same peers (the floor of any message exchange). Printed: per epoch median / p90 / max wall
time, the ratio to the baseline, messages and bytes published per epoch (all vehicles).
Then how long a lost vehicle stays in the team: its bus closed, its process killed, its
process frozen (SIGSTOP: only the 2 s link lease notices).

    .venv/bin/python tools/bench_comms.py [--vehicles 5 20] [--epochs 20]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from typing import Any

import msgspec
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from companion.comms import MonotonicClock, Negotiator
from companion.comms.bus import CoopBus
from companion.comms.local import (
    free_ports,
    loopback_endpoints,
    open_loopback_bus,
    open_loopback_team,
)

MISSION = "bench"


class CostRow(msgspec.Struct, frozen=True):
    uav: str
    median_length_m: list[float]
    median_threat: list[float]


class Function(msgspec.Struct, frozen=True):
    segments: list[tuple[float, float, float, float]]
    feasible_s: list[tuple[float, float]]


def _assign(tables: dict[str, CostRow]) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for u, t in tables.items():
        j = min(range(len(t.median_length_m)), key=lambda j: (t.median_length_m[j], j))
        out[u] = f"T{j}"
    return out


def _tot(target: str, cfs: dict[str, Function]) -> dict[str, Any]:
    lo = max(f.feasible_s[0][0] for f in cfs.values())
    hi = min(f.feasible_s[-1][1] for f in cfs.values())
    if lo > hi:
        raise ValueError("no common TOT")
    return {"tot_s": lo, "members": sorted(cfs)}


def _table(i: int, uav: str, n_targets: int, epoch: int) -> CostRow:
    lengths = [10000.0 + ((7 * i + 3 * j + epoch) % 11) * 500.0 for j in range(n_targets)]
    return CostRow(uav, lengths, [x / 3.0 for x in lengths])


def _cf(i: int, n_segments: int) -> Function:
    segs = [(100.0 + 10 * s + i, 110.0 + 10 * s + i, 5.0 * s, 5.0 * s + 4.0)
            for s in range(n_segments)]
    return Function(segs, [(segs[0][0], segs[-1][1])])


def baseline_put_latency_s(a: CoopBus, b: CoopBus, n: int = 200) -> float:
    """Median one-way put -> callback time between two peers (a sample subscriber on b)."""
    got = threading.Event()
    sub = b.session.declare_subscriber("bench/ping", lambda s: got.set())
    try:
        deadline = time.monotonic() + 5.0
        while not a.session.info.peers_zid() and time.monotonic() < deadline:
            got.wait(0.01)
        times = []
        for _ in range(n + 10):
            got.clear()
            t = time.perf_counter()
            a.session.put("bench/ping", b"x", express=True)
            if not got.wait(2.0):
                continue
            times.append(time.perf_counter() - t)
        return statistics.median(times[10:])
    finally:
        sub.undeclare()


def run_epochs(
    buses: list[CoopBus], epochs: int, n_targets: int, n_segments: int, progress: Progress
) -> tuple[list[float], list[int], list[int], int]:
    """Wall time per epoch (first start to last finish), messages and bytes per epoch."""
    negs = [Negotiator(b, CostRow, Function) for b in buses]
    walls, msgs, sizes = [], [], []
    failures = 0
    task = progress.add_task(f"{len(buses)} vehicles", total=epochs)
    for epoch in range(epochs):
        before = [b.traffic for b in buses]
        results: dict[str, Any] = {}

        def run(i: int, epoch: int = epoch, results: dict[str, Any] = results) -> None:
            b = buses[i]
            results[b.uav] = negs[i].run_epoch(
                epoch, _table(i, b.uav, n_targets, epoch), _assign,
                lambda a, t, i=i: _cf(i, n_segments), _tot, 5.0,
            )

        threads = [threading.Thread(target=run, args=(i,)) for i in range(len(buses))]
        t = time.perf_counter()
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        walls.append(time.perf_counter() - t)
        failures += sum(not r.agreed for r in results.values())
        digests = {r.assignment_phase.digest for r in results.values()}
        failures += len(digests) - 1
        after = [b.traffic for b in buses]
        msgs.append(sum(x["msgs_out"] - y["msgs_out"] for x, y in zip(after, before, strict=True)))
        sizes.append(sum(x["bytes_out"] - y["bytes_out"] for x, y in zip(after, before,
                                                                         strict=True)))
        progress.advance(task)
    return walls, msgs, sizes, failures


_PEER = """
import sys
from companion.comms import MonotonicClock
from companion.comms.local import open_loopback_bus
bus = open_loopback_bus("bench", "uav01", ["uav00", "uav01"], 1, sys.argv[1].split(","),
                        MonotonicClock())
print("ready", flush=True)
sys.stdin.read()
bus.close()
"""


def membership_loss_s(how: str) -> float:
    """Seconds from losing a peer (``close``, ``kill``, ``freeze``) to its token vanishing."""
    endpoints = loopback_endpoints(free_ports(2))
    clock = MonotonicClock()
    uavs = ["uav00", "uav01"]
    bus = open_loopback_bus("bench", "uav00", uavs, 0, endpoints, clock)
    proc = None
    try:
        if how == "close":
            other = open_loopback_bus("bench", "uav01", uavs, 1, endpoints, clock)
        else:
            proc = subprocess.Popen([sys.executable, "-c", _PEER, ",".join(endpoints)],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        if not bus.wait_for_members(uavs, 10.0):
            raise RuntimeError("peer never joined")
        t = clock.now()
        if how == "close":
            other.close()
        elif how == "kill":
            assert proc is not None
            proc.kill()
        else:
            assert proc is not None
            os.kill(proc.pid, signal.SIGSTOP)
        if not bus.wait(lambda: "uav01" not in bus.members(), t + 30.0):
            raise RuntimeError("peer never left")
        return clock.now() - t
    finally:
        bus.close()
        if proc is not None:
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
            proc.wait(10)
            for stream in (proc.stdin, proc.stdout):
                if stream is not None:
                    stream.close()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[5, 20])
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--targets", type=int, default=0, help="targets per table (0: 1.5 x vehicles)")
    ap.add_argument("--segments", type=int, default=10)
    ap.add_argument("--skip-membership", action="store_true",
                    help="skip the lost-vehicle timings (close / kill / freeze a peer)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 3 vehicles, 3 epochs")
    args = ap.parse_args(argv)
    if args.quick:
        args.vehicles, args.epochs, args.skip_membership = [3], 3, True
    console = Console(width=140)
    out = Table(title="negotiation epoch over Zenoh on loopback (one process, full mesh)")
    for col in ("vehicles", "targets", "median ms", "p90 ms", "max ms", "x baseline",
                "msgs/epoch", "kB/epoch", "kB/vehicle", "not agreed"):
        out.add_column(col, justify="right")
    with Progress(console=console, transient=True) as progress:
        for n in args.vehicles:
            uavs = [f"uav{i:02d}" for i in range(n)]
            n_targets = args.targets or max(2, round(1.5 * n))
            buses = open_loopback_team(MISSION, uavs, MonotonicClock())
            try:
                base = baseline_put_latency_s(buses[0], buses[1])
                walls, msgs, sizes, fails = run_epochs(
                    buses, args.epochs, n_targets, args.segments, progress
                )
            finally:
                for b in buses:
                    b.close()
            walls_sorted = sorted(walls)
            med = statistics.median(walls)
            out.add_row(
                str(n), str(n_targets), f"{1e3 * med:.1f}",
                f"{1e3 * walls_sorted[int(0.9 * (len(walls) - 1))]:.1f}",
                f"{1e3 * max(walls):.1f}", f"{med / base:.0f}",
                f"{statistics.median(msgs):.0f}", f"{statistics.median(sizes) / 1e3:.1f}",
                f"{statistics.median(sizes) / 1e3 / n:.2f}", str(fails),
            )
            console.print(f"baseline {n} vehicles: put -> remote callback {1e6 * base:.0f} us")
    console.print(out)
    console.print("kB are payload bytes published (each message reaches every other peer).")
    if args.skip_membership:
        return
    lost = Table(title="a lost vehicle leaves the team (liveliness token gone), lease 2 s")
    lost.add_column("how")
    lost.add_column("seconds", justify="right")
    for how in ("close", "kill", "freeze"):
        lost.add_row(how, f"{membership_loss_s(how):.3f}")
    console.print(lost)


if __name__ == "__main__":
    main()
