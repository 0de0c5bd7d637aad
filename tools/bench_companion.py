"""CPU cost of the companion per vehicle while flying, and of its per-message telemetry path.

1. ``flight``: flies ``MISSION`` with ``companion run --speedup S --flavor F`` and samples
   ``/proc/<pid>/stat`` (utime + stime) of every process of the run: each ``companion fly``
   (its own CPU, not its planning worker's, which is listed apart), the SITL and the sensor.
   Prints CPU % of one core over each process's life and over its steady middle (30-80 %
   of its life: flying), and the flight figures of the report (per-target spread and TOT
   error, cross-track max, the SITL's setpoint gap and effective speed-up). With
   ``--baseline-tree DIR`` the code in DIR (an export of the base branch) flies the same
   mission first, one flight after the other, and the two steady figures are compared.
2. ``parse``: the link's receive path on a recorded telemetry byte stream (every message type
   the bundled SITL sends, at the SITL's default rates), messages per second handled by
   ``Link._parse`` with the message-id pre-filter (the companion's path) and without it
   (every packet decoded by pymavlink first: the old path), in the same process.
3. ``floor``: what this host charges for waking a thread, apart from any work done awake:
   a thread waiting on an event with a timeout (the setpoint stream's tick) and a thread in
   ``select`` on a UDP socket fed by another process (the MAVLink receive thread's datagram),
   each at the rates a fly at ``--speedup`` sees, in the same process; CPU per wake-up, and
   the fly's floor from them (ms of CPU a second that no code change in the fly removes, only
   fewer wake-ups). On the 2-core VMs of this project's CI a wake-up costs 50-100 us.

Usage::

    python tools/bench_companion.py flight [--mission missions/case_study.toml]
        [--speedup 10] [--flavor px4|ardupilot] [--out DIR] [--baseline-tree DIR]
        [--fly-arg=--telemetry-max-host-hz=0]
    python tools/bench_companion.py parse [--seconds 5] [--speedup 10] [--repeat 5]
    python tools/bench_companion.py floor [--seconds 5] [--speedup 4]
    python tools/bench_companion.py --quick    # parse and floor, 1 s each (``make bench``)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_TICK = os.sysconf("SC_CLK_TCK")


@dataclass
class _Proc:
    pid: int
    role: str
    series: list[tuple[float, float]] = field(default_factory=list)  # (host s, cpu s)

    def cpu_pct(self, lo: float = 0.0, hi: float = 1.0) -> tuple[float, float, float]:
        """(life s, cpu s, % of a core) between fractions ``lo`` and ``hi`` of its life."""
        (h0, _), (h1, _) = self.series[0], self.series[-1]
        a = next(x for x in self.series if x[0] >= h0 + lo * (h1 - h0))
        b = next(x for x in reversed(self.series) if x[0] <= h0 + hi * (h1 - h0))
        span = max(b[0] - a[0], 1e-9)
        return h1 - h0, b[1] - a[1], 100.0 * (b[1] - a[1]) / span


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, utime + stime in s) of ``pid``, or None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / _TICK


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _role(argv: list[str], parent_role: str | None) -> str | None:
    if parent_role is not None and parent_role.startswith("fly "):
        return f"worker {parent_role[4:]}"
    for sub in ("fly", "sitl", "sensor"):
        if sub in argv:
            if sub == "fly" and "--uav" in argv:
                return f"fly {argv[argv.index('--uav') + 1]}"
            return sub
    return None


def _sample(root: int, procs: dict[int, _Proc]) -> None:
    now = time.monotonic()
    parents: dict[int, int] = {}
    cpus: dict[int, float] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None:
                parents[int(entry)], cpus[int(entry)] = st
    todo, seen = [root], {root}  # the runner's descendants, parents first
    while todo:
        pid = todo.pop()
        for child, parent in parents.items():
            if parent == pid and child not in seen:
                seen.add(child)
                todo.append(child)
                if child not in procs:
                    parent_proc = procs.get(pid)
                    role = _role(_cmdline(child), parent_proc.role if parent_proc else None)
                    if role is None:
                        continue
                    procs[child] = _Proc(child, role)
                procs[child].series.append((now, cpus[child]))


def fly_once(args: argparse.Namespace, tree: Path | None, out: Path) -> dict[str, Any]:
    """One ``companion run`` of the code in ``tree`` (None: this one); prints and returns
    the per-process CPU figures and the report."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "companion.cli", "run", str(args.mission.resolve()),
           "--speedup", str(args.speedup), "--flavor", args.flavor, "--out", str(out)]
    if args.fly_arg:
        cmd += ["--fly-cmd", " ".join([sys.executable, "-m", "companion.cli", "fly",
                                        *args.fly_arg])]
    print(f"== {tree or 'this tree'}: {' '.join(cmd)}", flush=True)
    procs: dict[int, _Proc] = {}
    t0 = time.monotonic()
    with subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          cwd=tree, env=env) as run:
        while run.poll() is None:
            _sample(run.pid, procs)
            time.sleep(0.25)
    print(f"exit {run.returncode}, {time.monotonic() - t0:.1f} s wall")
    report = out / "report.json"
    rep = json.loads(report.read_text()) if report.exists() else {}
    fly = _print_cpu(procs)
    if rep:
        _print_flight(rep)
    return {"fly_pct": fly, "report": rep}


def flight(args: argparse.Namespace) -> int:
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_companion_"))
    runs = []
    if args.baseline_tree is not None:
        runs.append(("baseline", fly_once(args, args.baseline_tree.resolve(), out / "baseline")))
    runs.append(("this tree", fly_once(args, None, out / "this")))
    if len(runs) == 2:
        (_, a), (_, b) = runs
        print(f"fly steady % of a core per vehicle: baseline {a['fly_pct']:.1f}, this tree "
              f"{b['fly_pct']:.1f} ({a['fly_pct'] / max(b['fly_pct'], 1e-9):.2f}x less)")
    return 0 if all(r["report"].get("status") == "complete" for _, r in runs) else 1


def _print_cpu(procs: dict[int, _Proc]) -> float:
    """Prints CPU % of a core per process over its life and in its steady middle (30 % to
    80 % of its life: flying, not starting or finishing); the fly processes' mean of the
    latter is returned."""
    print(f"{'process':<14}{'life s':>8}{'cpu s':>8}{'% life':>8}{'% steady':>10}")
    steady = []
    for p in sorted(procs.values(), key=lambda p: p.role):
        if len(p.series) < 4:
            continue
        life, cpu, pct = p.cpu_pct()
        mid = p.cpu_pct(0.3, 0.8)[2]
        if p.role.startswith("fly "):
            steady.append(mid)
        print(f"{p.role:<14}{life:8.1f}{cpu:8.2f}{pct:8.1f}{mid:10.1f}")
    mean = sum(steady) / len(steady) if steady else float("nan")
    print(f"fly mean (steady): {mean:.1f} % of a core per vehicle")
    return mean


def _print_flight(rep: dict[str, Any]) -> None:
    print(f"status {rep.get('status')}")
    for tid, t in sorted((rep.get("targets") or {}).items()):
        err = t.get("tot_error_s") or {}
        worst = max((abs(v) for v in err.values()), default=float("nan"))
        spread = t.get("spread_s")
        print(f"  {tid}: spread_s {spread if spread is None else round(spread, 3)}"
              f"  max|tot_error_s| {worst:.3f}")
    for uid, v in sorted((rep.get("vehicles") or {}).items()):
        print(f"  {uid}: cross_track_max_m {v.get('cross_track_max_m')}")
    print(f"  sitl: {json.dumps(rep.get('sitl'))}")


class _Silent:
    """A transport with nothing to read: the benchmark feeds the link's parser itself."""

    datagram = True

    def fileno(self) -> int | None:
        return None

    def recv(self) -> bytes:
        return b""

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass


def record_stream(seconds: float, speedup: float) -> list[bytes]:
    """The datagrams one vehicle of the bundled SITL (PX4, airborne) sends in ``seconds``
    (host) to a client that asked for nothing: every stream at its default rate."""
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from sim.server import SitlConfig, SitlServer

    cfg = SitlConfig(vehicles=1, flavor="px4", base_port=0, tcp_base_port=None,
                     speedup=speedup, airborne=True)
    out: list[bytes] = []
    with SitlServer(cfg).running() as srv:
        ep = srv.endpoints[0]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(0.05)
        mav = mavlink2.MAVLink(None, srcSystem=ep.sysid, srcComponent=191)
        hb = bytes(mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav))
        end, next_hb = time.monotonic() + seconds, 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_hb:
                sock.sendto(hb, (ep.host, ep.udp_port))
                next_hb = time.monotonic() + 0.5
            try:
                out.append(sock.recv(65536))
            except TimeoutError:
                continue
        sock.close()
    return out


def parse(args: argparse.Namespace) -> int:
    """Messages per second through the link's receive path, new (pre-filter) and old."""
    from companion.link import Geodetic, Link

    data = record_stream(args.seconds, args.speedup)
    n_bytes = sum(len(d) for d in data)
    home = Geodetic(40.2338, -111.6585, 1400.0)

    def old(link: Link, d: bytes, host_s: float) -> None:
        for msg in link._rx.parse_buffer(d) or []:  # noqa: SLF001 -- the path replaced
            link._accept(msg, host_s)  # noqa: SLF001

    def new(link: Link, d: bytes, host_s: float) -> None:
        link._parse(d, host_s)  # noqa: SLF001

    paths = {"old: pymavlink decodes every packet": old,
             "new: filtered by id, decoded directly": new}
    best = dict.fromkeys(paths, float("inf"))
    totals: dict[str, tuple[int, int]] = {}
    for _ in range(args.repeat):  # interleaved; CPU time of this thread, best of the repeats
        for name, path in paths.items():
            link = Link(_Silent(), 1, home=home)
            try:
                t0 = time.thread_time()
                for d in data:
                    path(link, d, time.monotonic())
                best[name] = min(best[name], time.thread_time() - t0)
                counters = link.counters
            finally:
                link.close(hand_back=False)
            totals[name] = (counters.rx_messages + counters.rx_filtered, counters.rx_filtered)
    results = {}
    for name in paths:
        total, filtered = totals[name]
        results[name] = total / best[name]
        print(f"{name:<40} {total} messages ({filtered} of unused types) in "
              f"{best[name] * 1e3:.1f} ms CPU: {total / best[name]:,.0f} messages/s")
    old_rate, new_rate = results.values()
    print(f"stream: {len(data)} datagrams, {n_bytes} bytes ({args.seconds} s host of one "
          f"vehicle at speed-up {args.speedup:g}); new/old {new_rate / old_rate:.2f}x")
    return 0


def _wake_on_event(hz: float, seconds: float) -> tuple[int, float]:
    """(wake-ups, CPU s) of a thread that only waits on an event, ``hz`` times a second."""
    import threading

    stop, result = threading.Event(), [0, 0.0]

    def run() -> None:
        n, t0, end = 0, time.thread_time(), time.monotonic() + seconds
        while time.monotonic() < end:
            stop.wait(1.0 / hz)
            n += 1
        result[:] = [n, time.thread_time() - t0]

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return int(result[0]), float(result[1])


def _wake_on_datagrams(hz: float, seconds: float) -> tuple[int, float]:
    """(datagrams, CPU s) of a thread in ``select`` on a socket that another process sends
    ``hz`` datagrams a second of 60 bytes (a MAVLink pose message) to, each read alone."""
    import select
    import socket

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    port = rx.getsockname()[1]
    sender = subprocess.Popen([sys.executable, "-c", (
        "import socket, time\n"
        "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
        f"p, t = 1.0 / {hz}, time.monotonic()\n"
        "while True:\n"
        f"    s.sendto(bytes(60), ('127.0.0.1', {port}))\n"
        "    t += p\n"
        "    time.sleep(max(0.0, t - time.monotonic()))\n")])
    try:
        rx.settimeout(10.0)
        rx.recv(2048)  # the sender is up
        rx.setblocking(False)
        n, t0, end = 0, time.thread_time(), time.monotonic() + seconds
        while time.monotonic() < end:
            if select.select([rx], [], [], 0.05)[0]:
                with contextlib.suppress(BlockingIOError):
                    while True:
                        rx.recv(2048)
                        n += 1
        return n, time.thread_time() - t0
    finally:
        sender.kill()
        sender.wait()
        rx.close()


def floor(args: argparse.Namespace) -> int:
    """CPU per thread wake-up on this host, and a fly's floor at ``--speedup``."""
    from companion.link import LinkConfig, telemetry_intervals_s
    from companion.link.flavour import Flavour
    from companion.link.streaming import stream_period_s

    cfg, rate = LinkConfig(), args.speedup
    ticks_hz = 1.0 / stream_period_s(cfg, Flavour.PX4, rate)
    pose_hz = rate / min(telemetry_intervals_s(cfg, Flavour.PX4, rate).values())
    cases = {"event wait (setpoint tick)": (_wake_on_event, ticks_hz),
             "select + recv (telemetry datagram)": (_wake_on_datagrams, pose_hz)}
    per_wake = {}
    for name, (fn, hz) in cases.items():
        n, cpu = fn(hz, args.seconds)
        per_wake[name] = cpu / max(n, 1)
        print(f"{name:<36} {hz:6.1f} /s: {n} wake-ups, {cpu / args.seconds * 1e3:5.1f} ms CPU "
              f"a second, {per_wake[name] * 1e6:5.0f} us each")
    ev, dg = per_wake.values()
    print(f"a fly's floor at speed-up {rate:g}: {ticks_hz:.0f} setpoint ticks and ~{pose_hz:.0f} "
          f"datagrams a second (one pose each) = {(ticks_hz * ev + pose_hz * dg) * 1e3:.1f} ms of "
          f"CPU a second before any work (datagram / event wake-up {dg / max(ev, 1e-12):.2f}x)")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv == ["--quick"]:  # ``make bench``'s smoke run: the two that need no flight, briefly
        return max(main(["parse", "--seconds", "1", "--repeat", "2"]),
                   main(["floor", "--seconds", "1"]))
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    f = sub.add_parser("flight")
    f.add_argument("--mission", type=Path, default=Path("missions/case_study.toml"))
    f.add_argument("--speedup", type=float, default=10.0)
    f.add_argument("--flavor", choices=("px4", "ardupilot"), default="px4")
    f.add_argument("--out", type=Path, default=None)
    f.add_argument("--fly-arg", action="append", default=[],
                   help="extra argument of every companion fly (repeatable)")
    f.add_argument("--baseline-tree", type=Path, default=None, metavar="DIR",
                   help="first fly the code of DIR (e.g. `git archive lead | tar -x -C DIR`)")
    f.set_defaults(func=flight)
    q = sub.add_parser("parse")
    q.add_argument("--seconds", type=float, default=5.0, help="host seconds recorded")
    q.add_argument("--speedup", type=float, default=10.0)
    q.add_argument("--repeat", type=int, default=20)
    q.set_defaults(func=parse)
    w = sub.add_parser("floor")
    w.add_argument("--seconds", type=float, default=5.0, help="host seconds each case runs")
    w.add_argument("--speedup", type=float, default=4.0)
    w.set_defaults(func=floor)
    args = p.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
