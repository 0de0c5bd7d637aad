"""Benchmark of the intercept manager: TOT* of a team against a brute-force fine-grid baseline.

A team of ``--members`` vehicles with ``--k`` random candidates each (lengths 30-60 km, threat
costs 0-20 km, speeds 90-150 m/s, kappa 0.25). Timed in the same process:

- ``coordination_function`` for every member (what each vehicle does before publishing),
- ``team_tot`` over the team's functions (what each member does once all functions are in),
- the baseline: every member's true cost (each candidate, each orbit count) evaluated on a
  grid of ``--grid-s`` seconds over the common TOT range, summed, argmin (accurate only to the
  grid step).

Prints medians, the ratio baseline / exact, and the baseline's TOT and cost error.
Run: ``.venv/bin/python tools/bench_intercept.py`` (``--orbits 4`` adds loiter variants).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import numpy as np
from rich.console import Console
from rich.progress import track
from rich.table import Table

from companion.intercept import CoordinationFunction, coordination_function, team_tot

KAPPA = 0.25
V_MIN, V_MAX, V_NOM = 90.0, 150.0, 120.0
ORBIT_TIME_S = 2.0 * math.pi / 0.19


def _team(rng: np.random.Generator, members: int, k: int) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(rng.uniform(30e3, 60e3, k), rng.uniform(0.0, 20e3, k)) for _ in range(members)]


def _functions(
    team: list[tuple[np.ndarray, np.ndarray]], orbits: int
) -> dict[str, CoordinationFunction]:
    return {
        f"uav{i}": coordination_function(
            L, J, speed_min_mps=V_MIN, speed_max_mps=V_MAX, speed_nom_mps=V_NOM, kappa=KAPPA,
            orbit_time_s=ORBIT_TIME_S, max_orbits=orbits,
        )
        for i, (L, J) in enumerate(team)
    }  # fmt: skip


def _brute(
    team: list[tuple[np.ndarray, np.ndarray]], step_s: float, orbits: int
) -> tuple[float, float]:
    """Grid argmin of the summed true costs of every candidate and orbit count: (tot_s, cost)."""
    lo = max(float(L.min()) / V_MAX for L, _ in team)
    hi = min(float(L.max()) / V_MIN + orbits * ORBIT_TIME_S for L, _ in team)
    t = np.arange(lo, hi + step_s, step_s)
    total = np.zeros(t.size)
    for L, J in team:
        best = np.full(t.size, np.inf)
        for n in range(orbits + 1):
            s = t[None, :] - n * ORBIT_TIME_S
            with np.errstate(divide="ignore"):
                cost = (
                    KAPPA * L[:, None]
                    + (1 - KAPPA) * J[:, None] * V_NOM * s / L[:, None]
                    + KAPPA * n * ORBIT_TIME_S * L[:, None] / s
                )
            inside = (s >= L[:, None] / V_MAX) & (s <= L[:, None] / V_MIN)
            best = np.minimum(best, np.where(inside, cost, np.inf).min(axis=0))
        total += best
    i = int(np.argmin(total))
    return float(t[i]), float(total[i])


def _median_s(fn: Callable[[], object], reps: int, label: str) -> float:
    times = []
    for _ in track(range(reps), description=label, transient=True):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(members: int, k: int, reps: int, seed: int, grid_s: float, orbits: int) -> None:
    console = Console()
    team = _team(np.random.default_rng(seed), members, k)
    fs = _functions(team, orbits)
    exact = team_tot(fs)
    build = _median_s(lambda: _functions(team, orbits), reps, "coordination functions")
    solve = _median_s(lambda: team_tot(fs), reps, "team_tot")
    table = Table(title=f"intercept manager: {members} members x k={k}, max_orbits={orbits}")
    for col in ("what", "median ms", "ratio baseline/this"):
        table.add_column(col, justify="right")
    brute = _median_s(lambda: _brute(team, grid_s, orbits), reps, "brute-force grid")
    b_tot, b_cost = _brute(team, grid_s, orbits)
    table.add_row(f"brute-force grid ({grid_s} s)", f"{brute * 1e3:.3f}", "1.0")
    table.add_row("coordination_function x members", f"{build * 1e3:.3f}", f"{brute / build:.1f}")
    table.add_row("team_tot", f"{solve * 1e3:.3f}", f"{brute / solve:.1f}")
    table.add_row("both", f"{(build + solve) * 1e3:.3f}", f"{brute / (build + solve):.1f}")
    console.print(table)
    pieces = [len(f.segments) for f in fs.values()]
    console.print(f"TOT* = {exact.tot_s:.4f} s, total cost {exact.total_cost:.3f}, pieces {pieces}")
    console.print(
        f"baseline: TOT {b_tot:.4f} s (off by {b_tot - exact.tot_s:+.4f} s), "
        f"cost {b_cost:.3f} (exact is lower by {b_cost - exact.total_cost:.4f})"
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--members", type=int, default=5)
    p.add_argument("--k", type=int, default=50)
    p.add_argument("--reps", type=int, default=50)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--grid-s", type=float, default=0.01)
    p.add_argument("--orbits", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="smoke run: k = 10, 5 repeats")
    a = p.parse_args()
    if a.quick:
        a.k, a.reps = 10, 5
    main(a.members, a.k, a.reps, a.seed, a.grid_s, a.orbits)
