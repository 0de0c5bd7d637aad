"""Shared set-up of the target-manager studies (Sec. III-B of Beard et al. 2002).

The paper's random trials: a 100 km x 100 km world, vehicles uniform in a 20 km band along
its border, targets and threats uniform over the whole world. Candidate paths are
``companion.planner``'s k-best Voronoi paths (k = 10, kappa = 0.25, alpha = 6.25e14 m^4) from
each vehicle to each target's position; their medians feed eq. (5)-(6).

Trials are independent: trial ``i`` of seed ``s`` draws from ``SeedSequence(s).spawn(n)[i]``
with the vehicles and targets first and each threat count's threats after, so the same trial
has the same vehicles and targets at every threat count, and results do not depend on the
number of worker processes.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from companion.assign import median_costs
from companion.planner import build_threat_graph, k_best_paths

__all__ = [
    "ALPHA_M4",
    "KAPPA",
    "K_PATHS",
    "World",
    "border_band_points",
    "parallel_map",
    "random_world",
    "summary",
    "world_medians",
]

ALPHA_M4 = 6.25e14
KAPPA = 0.25
K_PATHS = 10
WORLD_M = 100_000.0
BAND_M = 20_000.0

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class World:
    """One trial's geometry, ENU metres, the region ``[0, size] x [0, size]``."""

    size_m: float
    starts_m: np.ndarray  # (M, 2)
    targets_m: np.ndarray  # (N, 2)

    @property
    def region_m(self) -> tuple[float, float, float, float]:
        return (0.0, self.size_m, 0.0, self.size_m)


def border_band_points(
    rng: np.random.Generator, n: int, size_m: float, band_m: float
) -> np.ndarray:
    """``n`` points uniform over the band of width ``band_m`` inside the square's edge."""
    out = np.empty((0, 2))
    while len(out) < n:
        p = rng.uniform(0.0, size_m, size=(4 * n + 4, 2))
        inner = np.all((p > band_m) & (p < size_m - band_m), axis=1)
        out = np.vstack([out, p[~inner]])
    return out[:n]


def random_world(
    rng: np.random.Generator, n_vehicles: int, n_targets: int, *, size_m: float = WORLD_M,
    band_m: float = BAND_M,
) -> World:
    """Vehicles in the border band, targets uniform (the paper's trials)."""
    starts = border_band_points(rng, n_vehicles, size_m, band_m)
    targets = rng.uniform(0.0, size_m, size=(n_targets, 2))
    return World(size_m=size_m, starts_m=starts, targets_m=targets)


def world_medians(
    world: World, threats_m: np.ndarray, *, k: int = K_PATHS, alpha: float = ALPHA_M4,
    kappa: float = KAPPA,
) -> tuple[np.ndarray, np.ndarray]:
    """(median length, median threat) (M, N) over each pair's k-best planner paths."""
    graph = build_threat_graph(threats_m, world.region_m, alpha=alpha, kappa=kappa)
    lengths: list[list[np.ndarray]] = []
    threats: list[list[np.ndarray]] = []
    for start in world.starts_m:
        row_l, row_t = [], []
        for goal in world.targets_m:
            paths = k_best_paths(graph, start, goal, k)
            row_l.append(np.array([p.length_m for p in paths]))
            row_t.append(np.array([p.threat_cost for p in paths]))
        lengths.append(row_l)
        threats.append(row_t)
    return median_costs(lengths, threats)


def summary(values: Iterable[float]) -> dict[str, float]:
    """median, mean, std (population), min, max of a sample."""
    a = np.asarray(list(values), dtype=float)
    return {
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "std": float(a.std()),
        "min": float(a.min()),
        "max": float(a.max()),
    }


def trial_rngs(seed: int, trials: int) -> list[np.random.SeedSequence]:
    """One independent seed sequence per trial."""
    return np.random.SeedSequence(seed).spawn(trials)


def parallel_map(
    fn: Callable[[T], R], items: list[T], *, jobs: int, label: str
) -> list[R]:
    """``[fn(x) for x in items]`` over ``jobs`` processes, in order, with a rich progress bar."""
    jobs = max(1, min(jobs, os.cpu_count() or 1))
    columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, transient=False) as progress:
        task = progress.add_task(label, total=len(items))
        results: list[R] = []
        for r in _imap(fn, items, jobs):
            results.append(r)
            progress.advance(task)
    return results


def _imap(fn: Callable[[T], R], items: list[T], jobs: int) -> Iterator[R]:
    if jobs == 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    ctx = multiprocessing.get_context("spawn" if os.name == "nt" else "fork")
    with ctx.Pool(jobs) as pool:
        yield from pool.imap(fn, items, chunksize=max(1, len(items) // (20 * jobs)))


def jsonable(x: Any) -> Any:
    """numpy scalars/arrays to plain Python for json.dump."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    return x
