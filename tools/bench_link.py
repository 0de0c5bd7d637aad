"""Benchmark of the companion's MAVLink link against the bundled SITL.

1. Setpoint stream jitter at real time (speed-up 1, PX4 flavour): the arrival intervals of
   SET_POSITION_TARGET_LOCAL_NED at the SITL, for the link's 20 Hz stream and, as the
   baseline measured in the same process, a naive ``send; time.sleep(0.05)`` loop to a second
   vehicle. Reports p50 / p99 / max of |interval - 50 ms| and the ratio baseline / link.
2. Tracking of a TG trajectory (companion.trajectory, a 3-leg waypoint path with two turns)
   in both flavours at ``--speedup``: cross-track and along-track error of the SITL's
   telemetry against the reference at the same mission time, after ``--settle`` seconds.

Usage: ``python tools/bench_link.py [--seconds 10] [--speedup 10] [--settle 20]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import threading
import time
from collections.abc import Sequence

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from rich.console import Console
from rich.table import Table

from companion.link import Geodetic, GuidanceConfig, Link, LinkConfig, start
from companion.trajectory import build_trajectory
from sim.server import SitlConfig, SitlServer, default_specs

PERIOD_S = 0.05


def _jitter_ms(arrivals: Sequence[float]) -> tuple[float, float, float, float]:
    """p50, p99, max of |interval - 50 ms| (ms), and the mean rate (Hz)."""
    dev = sorted(abs(b - a - PERIOD_S) * 1e3 for a, b in zip(arrivals, arrivals[1:],
                                                              strict=False))
    if not dev:
        return (math.nan, math.nan, math.nan, math.nan)
    rate = len(dev) / (arrivals[-1] - arrivals[0])
    return (statistics.median(dev), dev[min(len(dev) - 1, int(0.99 * len(dev)))], dev[-1],
            rate)


def _naive_sender(host: str, port: int, sysid: int, stop: threading.Event) -> None:
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=191)
    while not stop.is_set():
        msg = mav.set_position_target_local_ned_encode(
            0, sysid, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0b111000000, 0.0, 0.0, -100.0, 20.0,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        sock.sendto(bytes(msg.pack(mav)), (host, port))
        time.sleep(PERIOD_S)
    sock.close()


def bench_jitter(seconds: float) -> dict[str, tuple[float, float, float, float]]:
    """Arrival jitter of the link's stream and of the naive loop (see :func:`_jitter_ms`)."""
    cfg = SitlConfig(vehicles=2, flavor="px4", base_port=0, tcp_base_port=None, speedup=1.0,
                     airborne=True)
    stop = threading.Event()
    with SitlServer(cfg).running() as srv:
        try:
            ep, ep_naive = srv.endpoints
            naive = threading.Thread(target=_naive_sender,
                                     args=(ep_naive.host, ep_naive.udp_port, ep_naive.sysid, stop))
            with Link.open(ep.udp_url, ep.sysid) as link:
                link.wait_ready(10.0)
                origin = link.clock.now()
                link.stream(lambda t: _Hold(t), altitude_m=100.0, time_origin_s=origin)
                naive.start()
                time.sleep(seconds)  # the measurement window itself, not a synchronisation
                stop.set()
                naive.join()
            return {"link (20 Hz)": _jitter_ms(srv.setpoint_arrivals_wall_s(0)),
                    "naive sleep loop": _jitter_ms(srv.setpoint_arrivals_wall_s(1))}
        finally:
            stop.set()


class _Hold:
    """A fresh setpoint at (0, 0) flying north (jitter only: position does not matter)."""

    def __init__(self, t_s: float) -> None:
        self.t_s, self.east_m, self.north_m = t_s, 0.0, 0.0
        self.heading_rad, self.speed_mps, self.turn_rate_rad_s = math.pi / 2, 22.0, 0.0


def bench_tracking(flavor: str, speedup: float, settle_s: float) -> dict[str, float]:
    """Worst and RMS cross/along-track error flying a TG trajectory in the SITL."""
    params = default_specs(1)[0].params
    cfg = SitlConfig(vehicles=1, flavor=flavor, base_port=0, tcp_base_port=None,
                     speedup=speedup, airborne=True)
    with SitlServer(cfg).running() as srv:
        ep = srv.endpoints[0]
        guidance = GuidanceConfig(speed_min_mps=params.speed_min_mps,
                                  speed_max_mps=params.speed_max_mps,
                                  turn_rate_max_rad_s=params.turn_rate_max_rad_s)
        home = Geodetic(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
        with Link.open(ep.udp_url, ep.sysid, home=home,
                       config=LinkConfig(guidance=guidance)) as link:
            link.wait_ready(10.0)
            state = link.state
            assert state is not None
            e0, n0 = state.east_m, state.north_m
            wps = np.array([[e0, n0], [e0, n0 + 1500.0], [e0 + 1500.0, n0 + 2500.0],
                            [e0 + 1500.0, n0 + 4500.0]])
            traj = build_trajectory(wps, speed_mps=22.0,
                                    turn_rate_rad_s=0.9 * params.turn_rate_max_rad_s,
                                    initial_heading_rad=state.course_rad)
            origin = link.clock.now()
            start(link, traj.sample, altitude_m=100.0, time_origin_s=origin)
            cross, along = _measure(link, traj, origin, settle_s)
            lag = link.course_lag_s
    return {"max_cross_m": max(map(abs, cross)), "rms_cross_m": _rms(cross),
            "max_along_m": max(map(abs, along)), "rms_along_m": _rms(along),
            "duration_s": traj.duration_s, "course_lag_s": lag if flavor == "ardupilot"
            else math.nan}


def _measure(link: Link, traj, origin: float, settle_s: float) -> tuple[list[float],
                                                                         list[float]]:
    cross: list[float] = []
    along: list[float] = []
    last = -math.inf
    while True:
        state = link.state
        if state is not None and state.t_s > last:
            last = state.t_s
            t = state.t_s - origin
            if t > traj.duration_s:
                return cross, along
            if t > settle_s:
                sp = traj.sample(t)
                de, dn = state.east_m - sp.east_m, state.north_m - sp.north_m
                c, s = math.cos(sp.heading_rad), math.sin(sp.heading_rad)
                cross.append(-de * s + dn * c)
                along.append(de * c + dn * s)
        time.sleep(0.005)  # polling telemetry


def _rms(xs: Sequence[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else math.nan


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="jitter window (s)")
    parser.add_argument("--speedup", type=float, default=10.0, help="SITL speed-up (tracking)")
    parser.add_argument("--settle", type=float, default=20.0, help="s before errors count")
    parser.add_argument("--quick", action="store_true", help="smoke run: 2 s window, 20x")
    args = parser.parse_args(argv)
    if args.quick:
        args.seconds, args.speedup = 2.0, 20.0
    console = Console()

    with console.status("stream jitter at real time..."):
        jitter = bench_jitter(args.seconds)
    table = Table(title=f"Setpoint arrival jitter at the SITL, |dt - 50 ms|, {args.seconds} s")
    for col in ("sender", "p50 ms", "p99 ms", "max ms", "mean rate Hz"):
        table.add_column(col)
    for name, (p50, p99, mx, rate) in jitter.items():
        table.add_row(name, f"{p50:.2f}", f"{p99:.2f}", f"{mx:.2f}", f"{rate:.3f}")
    console.print(table)
    base, ours = jitter["naive sleep loop"][1], jitter["link (20 Hz)"][1]
    console.print(f"p99 jitter ratio naive / link: {base / ours:.2f}x (the naive loop also "
                  "drifts: see its mean rate)")

    table = Table(title=f"Tracking a TG trajectory in the SITL at speed-up {args.speedup}")
    for col in ("flavour", "max cross m", "rms cross m", "max along m", "rms along m",
                "course lag s"):
        table.add_column(col)
    for flavor in ("px4", "ardupilot"):
        with console.status(f"tracking, {flavor}..."):
            r = bench_tracking(flavor, args.speedup, args.settle)
        table.add_row(flavor, f"{r['max_cross_m']:.2f}", f"{r['rms_cross_m']:.2f}",
                      f"{r['max_along_m']:.2f}", f"{r['rms_along_m']:.2f}",
                      f"{r['course_lag_s']:.2f}")
    console.print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
