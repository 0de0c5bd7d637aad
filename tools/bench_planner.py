"""Benchmark of the path planner against networkx's Yen on the same graphs.

Prints, per scenario, the graph size, graph build time, k-best time of
``companion.planner.k_best_paths`` and of ``networkx.shortest_simple_paths`` (weight = eq. (3)
edge cost, on the same query graph: the threat graph plus the start and goal joins), their
ratio, and whether the two cost sequences agree. Both are timed in this process, one after the
other, with ``time.perf_counter``: ours as the best of 5 runs of build + all queries, networkx
per query as the best of 3 where one run takes under 0.2 s (else one run); networkx's time
excludes building its ``nx.Graph``.

Scenarios: a case-study-like layout (36 threats in a 60 km region, 5 starts on the border,
6 goals inside, k = 10: all 30 queries, graph build included), ``missions/case_study.toml``
when it loads, and 100, 300, 1000 random threats with k = 10 and 50.

Usage::

    python tools/bench_planner.py            # full run (about a minute, most of it networkx)
    python tools/bench_planner.py --quick    # smoke run (a few seconds)
"""

from __future__ import annotations

import argparse
import itertools
import time
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from companion.planner import ThreatGraph, build_threat_graph, k_best_paths, query_graph

__all__ = ["Row", "main"]

ALPHA = 6.25e14
KAPPA = 0.25


@dataclass(frozen=True)
class Row:
    """One scenario's figures (times in seconds, totals over its queries)."""

    name: str
    nodes: int
    edges: int
    queries: int
    k: int
    build_s: float
    ours_s: float
    nx_s: float
    same_costs: bool


def case_study_layout(seed: int = 7) -> tuple[np.ndarray, tuple, np.ndarray, np.ndarray]:
    """36 threats in a 60 km square, 5 starts on its southern/western border band, 6 goals."""
    rng = np.random.default_rng(seed)
    region = (-30_000.0, 30_000.0, -30_000.0, 30_000.0)
    threats = rng.uniform(-24_000.0, 24_000.0, (36, 2))
    starts = np.array([[-29e3, -25e3], [-29e3, 0.0], [-29e3, 22e3], [-10e3, -29e3], [15e3, -29e3]])
    goals = rng.uniform(-5_000.0, 27_000.0, (6, 2))
    return threats, region, starts, goals


def _nx_graph(graph: ThreatGraph, start: np.ndarray, goal: np.ndarray) -> tuple[nx.Graph, int, int]:
    q = query_graph(graph, start, goal)
    g = nx.Graph()
    for (u, w), c in zip(q.edges.tolist(), q.edge_cost.tolist(), strict=True):
        g.add_edge(u, w, weight=c)
    return g, q.start, q.goal


def _nx_costs(g: nx.Graph, s: int, t: int, k: int) -> tuple[list[float], float]:
    t0 = time.perf_counter()
    try:
        paths = list(itertools.islice(nx.shortest_simple_paths(g, s, t, weight="weight"), k))
    except (nx.NetworkXNoPath, nx.NodeNotFound):
        paths = []
    elapsed = time.perf_counter() - t0
    return [sum(g[a][b]["weight"] for a, b in itertools.pairwise(p)) for p in paths], elapsed


def run_scenario(
    name: str,
    threats: np.ndarray,
    region: tuple,
    pairs: list[tuple[np.ndarray, np.ndarray]],
    k: int,
    *,
    alpha: float = ALPHA,
    kappa: float = KAPPA,
    repeats: int = 3,
) -> Row:
    """Time build + all queries (best of ``repeats``) and networkx on the same query graphs."""
    best_build, best_total = np.inf, np.inf
    ours: list[list[float]] = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        graph = build_threat_graph(threats, region, alpha=alpha, kappa=kappa)
        t1 = time.perf_counter()
        ours = [[c.cost for c in k_best_paths(graph, s, t, k)] for s, t in pairs]
        t2 = time.perf_counter()
        best_build, best_total = min(best_build, t1 - t0), min(best_total, t2 - t0)
    nx_total, same = 0.0, True
    for (s, t), mine in zip(pairs, ours, strict=True):
        g, a, b = _nx_graph(graph, s, t)
        ref, elapsed = _nx_costs(g, a, b, k)
        if elapsed < 0.2:  # cheap enough: best of 3, like ours, so load noise favours no one
            elapsed = min(elapsed, *(_nx_costs(g, a, b, k)[1] for _ in range(2)))
        nx_total += elapsed
        same &= len(ref) == len(mine) and bool(np.allclose(ref, mine, rtol=1e-9))
    return Row(
        name,
        graph.n_nodes,
        graph.n_edges,
        len(pairs),
        k,
        best_build,
        best_total - best_build,
        nx_total,
        same,
    )


def _random_pairs(
    rng: np.random.Generator, region: tuple, n: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    lo, hi = np.array([region[0], region[2]]), np.array([region[1], region[3]])
    return [(rng.uniform(lo, hi), rng.uniform(lo, hi)) for _ in range(n)]


def _mission_scenario(path: Path) -> tuple[np.ndarray, tuple, list, int, float, float] | None:
    try:
        from companion.mission import load_mission
    except ImportError:
        return None
    if not path.exists():
        return None
    m = load_mission(path)
    threats = np.array([t.position_m for t in m.threats], dtype=float).reshape(-1, 2)
    pairs = [
        (np.asarray(u.start_m, dtype=float), np.asarray(t.position_m, dtype=float))
        for u in m.uavs
        for t in m.targets
    ]
    return (
        threats,
        m.mission.region_m.as_tuple(),
        pairs,
        m.planner.k,
        m.planner.alpha,
        m.planner.kappa,
    )


def scenarios(quick: bool, seed: int) -> list[tuple]:
    """``(name, threats, region, pairs, k, alpha, kappa)`` of every scenario to run."""
    threats, region, starts, goals = case_study_layout()
    pairs = [(s, g) for s in starts for g in goals]
    out: list[tuple] = [("case-study layout 5x6", threats, region, pairs, 10, ALPHA, KAPPA)]
    mission = _mission_scenario(Path(__file__).resolve().parents[1] / "missions/case_study.toml")
    if mission is not None:
        out.append(("missions/case_study.toml", *mission))
    rng = np.random.default_rng(seed)
    sizes = [(100, (10,))] if quick else [(100, (10, 50)), (300, (10, 50)), (1000, (10, 50))]
    for n, ks in sizes:
        side = 60_000.0 * np.sqrt(n / 36.0)  # keep the threat density of the case study
        reg = (0.0, side, 0.0, side)
        th = rng.uniform(0.0, side, (n, 2))
        qp = _random_pairs(rng, reg, 2 if quick else 4)
        out.extend((f"{n} random threats", th, reg, qp, k, ALPHA, KAPPA) for k in ks)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table; exit status 1 if any cost sequence differs."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: small sizes, two repeats")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    console = Console(width=150)
    rows = []
    todo = scenarios(args.quick, args.seed)
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("benchmark", total=len(todo))
        for name, th, reg, pairs, k, alpha, kappa in todo:
            progress.update(task, description=f"{name}, k={k}")
            rows.append(
                run_scenario(
                    name,
                    th,
                    reg,
                    pairs,
                    k,
                    alpha=alpha,
                    kappa=kappa,
                    repeats=2 if args.quick else 5,
                )
            )
            progress.advance(task)
    console.print(_table(rows))
    return 0 if all(r.same_costs for r in rows) else 1


def _table(rows: list[Row]) -> Table:
    t = Table(title="k-best paths: companion.planner vs networkx.shortest_simple_paths (Yen)")
    for col in (
        "scenario",
        "nodes",
        "edges",
        "queries",
        "k",
        "build ms",
        "k-best ms",
        "build+k-best ms",
        "networkx ms",
        "ratio (k-best)",
        "same costs",
    ):
        t.add_column(col, justify="left" if col == "scenario" else "right")
    for r in rows:
        t.add_row(
            r.name,
            str(r.nodes),
            str(r.edges),
            str(r.queries),
            str(r.k),
            f"{r.build_s * 1e3:.1f}",
            f"{r.ours_s * 1e3:.1f}",
            f"{(r.build_s + r.ours_s) * 1e3:.1f}",
            f"{r.nx_s * 1e3:.1f}",
            f"{r.nx_s / r.ours_s:.1f}x",
            "yes" if r.same_costs else "NO",
        )
    return t


if __name__ == "__main__":
    raise SystemExit(main())
