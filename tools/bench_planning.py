"""Benchmark of one member's planning epoch against the code of an earlier commit.

What each vehicle runs for its part of an epoch (``companion.epoch.pipeline.EpochPlanner``):
its table (stage 1: k-best paths to every open target), its team message (stage 3: the
assigned target's candidates cut at the radar boundary, checked as flown, and its
coordination function) and its trajectory (stage 5), per member of
``missions/case_study.toml`` from the mission's starts (the threat graph is cached, as the
agent's planner caches it). The baseline is the whole ``companion`` package of
``--baseline`` (default ``54c4c38``, before the lazy flyable candidates) taken from git
into a temporary folder and imported under another name, so both run in this process, each
timed as the best of ``--reps`` runs, the two in turn on each repeat, in CPU time
(``time.process_time``: on a machine shared with other work, wall time mostly measures the
others; ``--wall`` for ``time.perf_counter``).

With ``--vehicles V --targets T`` the member stages are timed on a random mission of that
size instead (``--seed``, 30 threats, the first epoch from the mission's starts), with a
fourth stage: the assignment search every member runs on the whole team's tables (the same
G* on every member). ``--vehicles 20 --targets 30`` is the team of issue 16.

Then, on the case study, on the random mission of ``--vehicles``/``--targets`` if given, and
on ``--missions`` random missions (``tools/random_mission.py``, 4-6 vehicles, 4-8 targets),
it plans the whole epoch with both (``plan_epoch``) and compares the agreed results: G*,
every team's TOT*, every trajectory's length and every candidate path's length (up to a
relative 1e-9).

Usage::

    python tools/bench_planning.py            # full run
    python tools/bench_planning.py --quick    # smoke run (3 repeats, 2 random missions)
    python tools/bench_planning.py --vehicles 20 --targets 30 --missions 0
"""

from __future__ import annotations

import argparse
import atexit
import importlib.util
import io
import math
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from random_mission import random_mission_toml
from rich.console import Console
from rich.progress import track
from rich.table import Table

import companion.epoch.pipeline as new_pipeline
import companion.epoch.plan as new_plan
import companion.mission as new_mission

__all__ = ["Impl", "current", "load_baseline", "main", "plan_results", "random_text"]

REPO = Path(__file__).resolve().parents[1]
CASE_STUDY = REPO / "missions" / "case_study.toml"


class Impl:
    """One implementation's entry points (the package in use or a baseline's)."""

    def __init__(self, name: str, root: str) -> None:
        self.name = name
        self.pipeline = sys.modules[f"{root}.epoch.pipeline"]
        self.plan = sys.modules[f"{root}.epoch.plan"]
        self.mission = sys.modules[f"{root}.mission"]


def load_baseline(commit: str, name: str = "companion_base") -> Impl:
    """Import the ``companion`` package of ``commit`` as ``name`` (from ``git archive``)."""
    blob = subprocess.run(
        ["git", "archive", commit, "companion"], cwd=REPO, capture_output=True, check=True
    ).stdout
    root = Path(tempfile.mkdtemp(prefix="bench-baseline-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(root, filter="data")
    pkg = root / name
    (root / "companion").rename(pkg)
    for py in pkg.rglob("*.py"):
        lines = py.read_text().splitlines(keepends=True)
        py.write_text(
            "".join(
                line.replace("companion.", f"{name}.")
                if line.lstrip().startswith(("from companion.", "import companion."))
                else line
                for line in lines
            )
        )
    spec = importlib.util.spec_from_file_location(
        name, pkg / "__init__.py", submodule_search_locations=[str(pkg)]
    )
    assert spec is not None and spec.loader is not None
    module: ModuleType = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    importlib.import_module(f"{name}.epoch.pipeline")
    return Impl(f"baseline {commit}", name)


def current() -> Impl:
    assert new_pipeline and new_plan and new_mission  # imported above
    return Impl("this tree", "companion")


STAGES = ("table", "assignment", "team_message", "trajectory")


def _stage_calls(impl: Impl, mission: Any) -> dict[str, dict[str, Callable[[], object]]]:
    """Per member of the mission's first epoch: its stages as calls (a vehicle left
    unassigned or abstaining has no team message or trajectory)."""
    P, pl = impl.pipeline, impl.plan
    starts = pl.initial_starts(mission)
    targets = [t.id for t in mission.targets]
    threats = P.Threats(mission.threats_m(), mission.lethal_radii_m())
    epoch = pl.EpochInput(
        mission, mission.threats_m(), starts, tuple(targets), mission.lethal_radii_m()
    )
    planner = P.EpochPlanner(mission)
    plan = P.plan_epoch(epoch, planner)  # also warms the graph cache
    tables = {
        u: planner.table(u, starts[u], targets, threats, t_propose_s=0.0, visited=[])
        for u in starts
    }
    calls: dict[str, dict[str, Callable[[], object]]] = {}
    for u in starts:
        calls[u] = {
            "table": lambda u=u: planner.table(
                u, starts[u], targets, threats, t_propose_s=0.0, visited=[]
            ),
            "assignment": lambda: planner.assignment(tables),
        }
        target = plan.assigned[u]
        team = plan.teams.get(target) if target is not None else None
        out = planner.team_message(u, starts[u], target, threats) if team else None
        if out is None:
            continue
        calls[u]["team_message"] = lambda u=u, target=target: planner.team_message(
            u, starts[u], target, threats
        )
        if team.tot is not None and u in team.tot.choices:
            calls[u]["trajectory"] = lambda u=u, cands=out[1], team=team: planner.trajectory(
                u, cands, team
            )
    return calls


def member_stages(
    impls: list[Impl], reps: int, clock: Callable[[], float], text: str | None = None
) -> dict[str, dict[str, dict[str, float]]]:
    """ms per member and stage (the best of ``reps``), every implementation timed in turn
    on each repeat, so that a machine whose load changes treats them alike; on the case
    study, or on the mission ``text``."""
    text = CASE_STUDY.read_text() if text is None else text
    calls = {
        i.name: _stage_calls(i, i.mission.mission_from_dict(_toml(text), source="bench"))
        for i in impls
    }
    first = calls[impls[0].name]
    best = {i.name: {u: dict.fromkeys(first[u], math.inf) for u in first} for i in impls}
    jobs = [(u, stage) for u in first for stage in first[u]]
    for u, stage in track(jobs * reps, description="member stages", transient=True):
        for impl in impls:
            t0 = clock()
            calls[impl.name][u][stage]()
            dt = (clock() - t0) * 1e3
            best[impl.name][u][stage] = min(best[impl.name][u][stage], dt)
    return best


def plan_results(impl: Impl, mission: Any, starts: Any = None) -> dict[str, Any]:
    """G* and TOT* of one epoch planned with ``plan_epoch``."""
    pl = impl.plan
    epoch = pl.EpochInput(
        mission,
        mission.threats_m(),
        starts or pl.initial_starts(mission),
        tuple(t.id for t in mission.targets),
        mission.lethal_radii_m(),
    )
    plan = impl.pipeline.plan_epoch(epoch)
    return {
        "assigned": dict(plan.assigned),
        "tot_s": {t: (r.tot.tot_s if r.tot is not None else None) for t, r in plan.teams.items()},
        "trajectory_m": {u: tr.length_m for u, tr in sorted(plan.trajectories.items())},
        "table_m": {
            u: [p.length_m for t in sorted(c) for p in c[t]]
            for u, c in sorted(plan.candidates.items())
        },
    }


def _close(x: float | None, y: float | None) -> bool:
    if x is None or y is None:
        return x is y
    return x == y or abs(x - y) <= 1e-9 * max(1.0, abs(x))


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Same G*, and TOT*, trajectory lengths and candidate path lengths up to rounding."""
    if a["assigned"] != b["assigned"]:
        return False
    for key in ("tot_s", "trajectory_m"):
        if a[key].keys() != b[key].keys():
            return False
        if not all(_close(x, b[key][t]) for t, x in a[key].items()):
            return False
    if a["table_m"].keys() != b["table_m"].keys():
        return False
    return all(
        len(x) == len(b["table_m"][u])
        and all(_close(p, q) for p, q in zip(x, b["table_m"][u], strict=True))
        for u, x in a["table_m"].items()
    )


def random_text(seed: int, *, name: str = "bench", draw_seed: int | None = None) -> str:
    """Random mission ``seed`` (``tools/random_mission.py``: 100 km, 30 threats) with 4-6
    vehicles and 4-8 targets, their numbers drawn with ``draw_seed`` (default ``seed``)."""
    rng = np.random.default_rng(seed if draw_seed is None else draw_seed)
    return random_mission_toml(
        seed=seed,
        uavs=int(rng.integers(4, 7)),
        targets=int(rng.integers(4, 9)),
        threats=30,
        name=f"{name}-{seed}",
    )


def main(
    reps: int,
    missions: int,
    baseline: str,
    wall: bool = False,
    vehicles: int | None = None,
    targets: int | None = None,
    seed: int = 0,
) -> None:
    console = Console()
    base = load_baseline(baseline)
    new = current()
    clock = time.perf_counter if wall else time.process_time
    text, where = None, "the case study"
    if vehicles is not None or targets is not None:
        v, t = vehicles or 5, targets or 6
        text = random_mission_toml(seed=seed, uavs=v, targets=t, threats=30, name=f"bench-{seed}")
        where = f"a random mission of {v} vehicles and {t} targets (seed {seed})"
    figures = member_stages([base, new], reps, clock, text)
    what = "wall" if wall else "CPU"
    table = Table(title=f"one member's epoch on {where} ({what} ms, best of {reps})")
    for col in ("member", "stage", base.name, new.name, "ratio"):
        table.add_column(col, justify="right")
    totals = {base.name: [], new.name: []}
    for u in figures[new.name]:
        for impl in (base, new):
            totals[impl.name].append(sum(figures[impl.name][u].values()))
        for stage in (x for x in STAGES if x in figures[new.name][u]):
            b, n = figures[base.name][u][stage], figures[new.name][u][stage]
            table.add_row(u, stage, f"{b:.1f}", f"{n:.1f}", f"{b / n:.1f}x")
        b, n = totals[base.name][-1], totals[new.name][-1]
        table.add_row(u, "[bold]epoch[/]", f"{b:.1f}", f"[bold]{n:.1f}[/]", f"{b / n:.1f}x")
    console.print(table)
    b_mean, n_mean = statistics.mean(totals[base.name]), statistics.mean(totals[new.name])
    console.print(
        f"member epoch, mean over members: {b_mean:.1f} ms -> {n_mean:.1f} ms "
        f"({b_mean / n_mean:.1f}x); slowest member {max(totals[new.name]):.1f} ms"
    )
    for stage in STAGES:
        per = {
            i.name: [f[stage] for f in figures[i.name].values() if stage in f] for i in (base, new)
        }
        if per[new.name]:
            b, n = statistics.mean(per[base.name]), statistics.mean(per[new.name])
            console.print(f"  {stage:>12}: mean {b:.1f} ms -> {n:.1f} ms ({b / n:.1f}x)")
    texts = [("case_study", CASE_STUDY.read_text())]
    if text is not None:
        texts.append((where, text))
    texts += [(f"random seed {s}", random_text(s)) for s in range(missions)]
    same = 0
    diffs = []
    for label, text in track(texts, description="agreed results", transient=True):
        res = {}
        for impl in (base, new):
            m = impl.mission.mission_from_dict(_toml(text), source=label)
            res[impl.name] = plan_results(impl, m)
        if _same(res[base.name], res[new.name]):
            same += 1
        else:
            diffs.append((label, res[base.name], res[new.name]))
    console.print(f"same G* and TOT* as the baseline: {same} of {len(texts)} missions")
    for label, b, n in diffs:
        b = {k: v for k, v in b.items() if k != "table_m"}
        n = {k: v for k, v in n.items() if k != "table_m"}
        console.print(f"  {label}: baseline {b}\n  {' ' * len(label)}  now      {n}")


def _toml(text: str) -> dict[str, Any]:
    import tomllib

    return tomllib.loads(text)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--missions", type=int, default=10, help="random missions to compare")
    ap.add_argument("--baseline", default="54c4c38", help="git commit of the baseline")
    ap.add_argument("--wall", action="store_true", help="wall-clock time (default: CPU time)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 3 repeats, 2 missions")
    ap.add_argument("--vehicles", type=int, help="member stages on a random mission this big")
    ap.add_argument("--targets", type=int, help="... with this many targets")
    ap.add_argument("--seed", type=int, default=0, help="seed of that random mission")
    a = ap.parse_args()
    if a.quick:
        a.reps, a.missions = 3, 2
    main(a.reps, a.missions, a.baseline, a.wall, a.vehicles, a.targets, a.seed)
