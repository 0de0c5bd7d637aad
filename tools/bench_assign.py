"""Benchmark: enumeration (the paper's method) vs the exact branch and bound of companion.assign.

For each (M vehicles, N targets) from (5, 6) to (20, 30): random worlds like the paper's trials
(100 km, vehicles in the 20 km border band, targets and ``--threats`` threats uniform),
companion.planner's k-best medians, eq. (5)-(6) at ``--selectivity``; then G* by the search
and, where prod |S_Vi| <= ``--enum-cap``, by enumeration, both in this process. Prints time
and nodes of each and their ratios (enumeration / search). Every solve runs in a worker with a
``--timeout``; a search that does not finish in time is reported as such (never hidden).

Run: ``.venv/bin/python tools/bench_assign.py`` (``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent / "experiments"))

from assign_common import random_world, trial_rngs, world_medians  # noqa: E402

from companion.assign import DEFAULT_EPSILON, satisficing, solve_assignment  # noqa: E402

SIZES = [(5, 6), (6, 10), (8, 12), (10, 15), (12, 18), (15, 22), (20, 30)]


def _timed(args: tuple[Any, str, float]) -> tuple[float, Any]:
    sat, method, eps = args
    t0 = time.perf_counter()
    res = solve_assignment(sat, epsilon=eps, method=method)  # type: ignore[arg-type]
    return time.perf_counter() - t0, res


def timed_solve(sat: Any, method: str, eps: float, timeout_s: float) -> tuple[float, Any] | None:
    """(seconds, result) in a worker process, or None after ``timeout_s``."""
    ctx = multiprocessing.get_context("fork")
    pool = ctx.Pool(1)
    try:
        return pool.apply_async(_timed, ((sat, method, eps),)).get(timeout=timeout_s)
    except multiprocessing.TimeoutError:
        return None
    finally:
        pool.terminate()
        pool.join()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=3)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--threats", type=int, default=30)
    ap.add_argument("--selectivity", type=float, default=1.0)
    ap.add_argument("--epsilon", type=float, default=DEFAULT_EPSILON)
    ap.add_argument("--enum-cap", type=float, default=3e5)
    ap.add_argument("--timeout", type=float, default=20.0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--quick", action="store_true", help="two small sizes, one instance")
    args = ap.parse_args(argv)
    sizes = SIZES[:2] if args.quick else SIZES
    n_inst = 1 if args.quick else args.instances
    rows = []
    with Progress(transient=True) as progress:
        task = progress.add_task("bench", total=len(sizes) * n_inst)
        for m, n in sizes:
            for seq in trial_rngs(args.seed + 1000 * m + n, n_inst):
                rng = np.random.default_rng(seq)
                world = random_world(rng, m, n)
                threats = rng.uniform(0.0, world.size_m, size=(args.threats, 2))
                sat = satisficing(*world_medians(world, threats), selectivity=args.selectivity)
                space = math.prod(len(s) for s in sat.sets if s)
                row: dict[str, Any] = {"M": m, "N": n, "space": space}
                got = timed_solve(sat, "search", args.epsilon, args.timeout)
                row["search_s"], row["search_nodes"] = (
                    (got[0], got[1].nodes_visited) if got else (None, None))
                if space <= args.enum_cap:
                    ref = timed_solve(sat, "enumerate", args.epsilon, args.timeout)
                    if ref is not None:
                        row["enum_s"], row["enum_nodes"] = ref[0], ref[1].nodes_visited
                        row["agree"] = got is not None and got[1].assignment == ref[1].assignment
                rows.append(row)
                progress.advance(task)
    print_rows(rows, args)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    return 0


def print_rows(rows: list[dict[str, Any]], args: argparse.Namespace) -> None:
    table = Table(title=f"assignment: enumeration vs exact search ({args.threats} threats, "
                        f"b={args.selectivity}, eps={args.epsilon}, timeout {args.timeout} s)")
    for col in ("M x N", "prod|S_Vi|", "search nodes", "search s", "enum s", "space/nodes",
                "enum s / search s", "agree"):
        table.add_column(col, justify="right")
    for r in rows:
        s_s, s_n = r["search_s"], r["search_nodes"]
        e_s = r.get("enum_s")
        table.add_row(
            f"{r['M']} x {r['N']}", f"{r['space']:.3g}",
            "timeout" if s_n is None else str(s_n),
            "-" if s_s is None else f"{s_s:.4f}",
            "-" if e_s is None else f"{e_s:.3f}",
            "-" if s_n is None else f"{r['space'] / s_n:.3g}",
            "-" if (e_s is None or s_s is None) else f"{e_s / s_s:.0f}x",
            str(r.get("agree", "-")),
        )
    Console(width=140).print(table)


if __name__ == "__main__":
    raise SystemExit(main())
