"""Benchmark the trajectory generator: real-time setpoints/s, kappa solving, case-study lengths.

Prints, each measured in this process:

1. setpoints per second of ``TrajectoryFollower.step`` (many vehicles at 50 Hz, round robin)
   and of random-access ``at(t)``, against a baseline that evaluates one point at a time with
   the vectorised numpy path (``primitives.evaluate`` on a 1-element array, what
   ``sample_array`` does);
2. the cost of solving the length-matched kappa of one corner (``brentq``) and of
   ``build_trajectory`` per corner;
3. on the case study (``missions/case_study.toml``): every vehicle's k-best candidates to every
   target, cut at the radar circle and smoothed at the nominal speed with the TG's turn rate,
   without and with the vehicle's initial heading: corners, how they were flown, length errors
   (with a heading, corners compensate the initial turn, so their own errors are not zero).

Usage::

    python tools/bench_trajectory.py [--vehicles 200] [--seconds 10] [--mission PATH]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from companion.trajectory import Trajectory, TrajectoryFollower, build_trajectory, corner_family
from companion.trajectory.primitives import evaluate

__all__ = ["bench_case_study", "bench_kappa", "bench_realtime", "main"]

_DEMO_PATH = np.array([[0, 0], [4000, 600], [5600, 3800], [2200, 4600], [3000, 6800],
                       [7500, 7200]], dtype=float)


def _demo_trajectory() -> Trajectory:
    return build_trajectory(_DEMO_PATH, speed_mps=100.0, turn_rate_rad_s=math.radians(15.0),
                            initial_heading_rad=1.0, loiter_turns=1)


def bench_realtime(vehicles: int, seconds: float) -> dict[str, float]:
    """Setpoints per second: follower step / at, and the per-point numpy baseline."""
    tr = _demo_trajectory()
    followers = [TrajectoryFollower(tr, t_s=i * tr.duration_s / vehicles) for i in range(vehicles)]
    steps = int(seconds * 50)
    t0 = time.perf_counter()
    for _ in range(steps):
        for f in followers:
            f.step(0.02)
    step_rate = steps * vehicles / (time.perf_counter() - t0)
    n_at = max(1000, min(100_000, steps * vehicles))
    times = np.random.default_rng(0).uniform(0.0, tr.duration_s, n_at).tolist()
    f = followers[0]
    t0 = time.perf_counter()
    for t in times:
        f.at(t)
    at_rate = len(times) / (time.perf_counter() - t0)
    starts = np.array([p.s0_m for p in tr.primitives])
    n_base = min(5000, n_at)
    t0 = time.perf_counter()
    for t in times[:n_base]:
        evaluate(tr.primitives, starts, np.array([t * tr.speed_mps]))
    base_rate = n_base / (time.perf_counter() - t0)
    return {"step": step_rate, "at": at_rate, "numpy_per_point": base_rate}


def bench_kappa(corners: int = 2000, reps: int = 20) -> dict[str, float]:
    """Microseconds to solve one corner's matched kappa, and build time per corner."""
    rng = np.random.default_rng(1)
    thetas = rng.uniform(math.radians(1.0), math.pi, corners).tolist()
    t0 = time.perf_counter()
    for th in thetas:
        corner_family(th, 500.0).matched_d_m()
    solve_us = (time.perf_counter() - t0) / corners * 1e6
    # A 50-corner path with long legs, built whole.
    h = np.cumsum(rng.uniform(-math.pi, math.pi, 50))
    legs = rng.uniform(8e3, 2e4, 50)[:, None] * np.column_stack([np.cos(h), np.sin(h)])
    w = np.vstack([[0.0, 0.0], np.cumsum(legs, axis=0)])
    t0 = time.perf_counter()
    for _ in range(reps):
        build_trajectory(w, speed_mps=100.0, turn_rate_rad_s=0.2)
    build_us = (time.perf_counter() - t0) / reps / (len(w) - 2) * 1e6
    return {"solve_us": solve_us, "build_us_per_corner": build_us}


def bench_case_study(path: Path, *, with_heading: bool) -> dict[str, float]:
    """Length errors of the TG on every candidate of the case study (needs the planner).

    ``with_heading``: start each trajectory with the vehicle's mission heading (then the turn
    onto the first leg adds length that only the path's corners can give back).
    """
    from companion.epoch.plan import initial_starts, threat_graph, vehicle_candidates
    from companion.geometry import truncate_at_circle
    from companion.mission import load_mission

    mission = load_mission(path)
    threats = np.array([t.position_m for t in mission.threats], dtype=float).reshape(-1, 2)
    graph = threat_graph(mission, threats)
    starts = initial_starts(mission)
    targets = [t.id for t in mission.targets]
    counts = {"paths": 0, "corners": 0, "family": 0, "bridge": 0, "initial": 0, "straight": 0,
              "paths_over": 0}
    worst_corner_rel, worst_path_rel, worst_dev, build_s = 0.0, 0.0, 0.0, 0.0
    for uav in mission.uavs:
        c = mission.trajectory.turn_rate_margin * uav.turn_rate_max_rad_s
        cands = vehicle_candidates(graph, mission, starts[uav.id], targets)
        h0 = starts[uav.id].heading_rad if with_heading else None
        for tid, paths in cands.items():
            tgt = next(t for t in mission.targets if t.id == tid)
            for cand in paths:
                w = truncate_at_circle(cand.waypoints_m, np.asarray(tgt.position_m),
                                       tgt.radar_radius_m)
                t0 = time.perf_counter()
                tr = build_trajectory(w, speed_mps=uav.speed_nom_mps, turn_rate_rad_s=c,
                                      initial_heading_rad=h0)
                build_s += time.perf_counter() - t0
                counts["paths"] += 1
                rel = abs(tr.length_error_m) / tr.path_length_m
                counts["paths_over"] += rel > 1e-3
                worst_path_rel = max(worst_path_rel, rel)
                worst_dev = max(worst_dev, tr.max_deviation_m)
                for corner in tr.corners:
                    counts["corners"] += 1
                    counts[corner.method] += 1
                    worst_corner_rel = max(worst_corner_rel,
                                           abs(corner.length_error_m) / tr.path_length_m)
    return {**{k: float(v) for k, v in counts.items()}, "worst_corner_rel": worst_corner_rel,
            "worst_path_rel": worst_path_rel, "worst_deviation_m": worst_dev,
            "build_ms_per_path": 1e3 * build_s / max(1, counts["paths"])}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds at 50 Hz")
    ap.add_argument("--mission", type=Path, default=Path("missions/case_study.toml"))
    ap.add_argument("--build-reps", type=int, default=20, help="builds of the 50-corner path")
    ap.add_argument("--quick", action="store_true", help="smoke run: 20 vehicles, 2 s, 3 builds")
    args = ap.parse_args(argv)
    if args.quick:
        args.vehicles, args.seconds, args.build_reps = 20, 2.0, 3
    console = Console()
    rt = bench_realtime(args.vehicles, args.seconds)
    table = Table(title="TG real-time interface (one core)")
    for col in ("interface", "setpoints/s", "x numpy per point", "vehicles at 50 Hz"):
        table.add_column(col, justify="right")
    for name in ("step", "at", "numpy_per_point"):
        table.add_row(name, f"{rt[name]:,.0f}", f"{rt[name] / rt['numpy_per_point']:.1f}",
                      f"{rt[name] / 50:,.0f}")
    console.print(table)
    kp = bench_kappa(reps=args.build_reps)
    console.print(f"kappa solve (brentq) per corner: {kp['solve_us']:.1f} us; "
                  f"build_trajectory per corner (50 corners): {kp['build_us_per_corner']:.1f} us")
    if args.mission.exists():
        for with_heading in (False, True):
            cs = bench_case_study(args.mission, with_heading=with_heading)
            console.print(
                f"case study {args.mission}, "
                f"{'mission start headings' if with_heading else 'no initial heading'}: "
                f"{cs['paths']:.0f} paths, {cs['corners']:.0f} corners ({cs['family']:.0f} "
                f"family, {cs['bridge'] + cs['initial']:.0f} bridged); worst corner error "
                f"{100 * cs['worst_corner_rel']:.2g} % of its path, worst path "
                f"{100 * cs['worst_path_rel']:.2g} %, paths over 0.1 %: "
                f"{cs['paths_over']:.0f}; worst deviation {cs['worst_deviation_m']:.0f} m; "
                f"build {cs['build_ms_per_path']:.2f} ms/path")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
