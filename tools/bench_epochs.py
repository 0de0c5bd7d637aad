"""Replay the epochs of flown runs: every epoch's assignment search, this tree vs a baseline.

Stage 2 (the assignment every member computes on the whole team's tables) is the one stage
that all members of a team repeat on the same input, so its slowest epochs are the team's:
on a 20 x 30 mission flown on two cores, one search of 300 ms on each of 20 members was an
epoch of 9 s. This finds those epochs in real flights.

From a run's output (``companion run --out DIR``, or a run of ``tools/bench_missions.py``),
every epoch agreed is rebuilt from its members' epoch logs (``vehicles/<uav>.json``): each
member's cost table is computed again by this tree's stage 1, from the start the log holds
(the reference's pose at the epoch's start; the member planned from its own proposal's, a few
seconds earlier, so a near tie can go the other way), with the targets it knew as visited, the
threats it knew (the mission's pop-ups among them, once reported) and its commitment (the
target of its last flown leg, when it proposed a committed epoch). The assignment is then
timed on those tables with the ``companion`` package of ``--baseline`` (taken from git, as
``tools/bench_planning.py`` does) and with this tree, in turn, best of ``--reps``, in CPU
time; both must find the same G*.

Prints, per run and over all: the epochs replayed, the assignment's p50 / p90 / max per
implementation and their ratio, how many epochs have the same G* with both, and how many have
the G* that was flown; ``--png`` draws each epoch's time with both (log scale).

With ``--stages``, each member's own stages are replayed too, on the same inputs: its table
(stage 1, from its start, its threat graph built beforehand as a flying member's is) and,
for a member the flown G* put on a team, its team message (stage 3: the boundary candidates
built and checked as flown, and the coordination function) from the same start. Printed: per
stage, the calls, p50 / p90 CPU ms with each implementation, the ratio of their totals, and
how many outputs are the same with both (medians, boundary lengths and threats to a relative
1e-9).

Usage::

    python tools/bench_epochs.py OUT/run_000_team20 [more runs] --baseline 2ed2f40 --png e.png
    python tools/bench_epochs.py OUT/run_000_team20 --baseline 4e3074a --stages
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from bench_planning import Impl, current, load_baseline
from rich.console import Console
from rich.progress import track
from rich.table import Table

from companion.epoch.pipeline import CostTable, EpochPlanner, Threats
from companion.epoch.plan import VehicleStart
from companion.mission import Mission, load_mission


@dataclass(frozen=True)
class Member:
    """One member's inputs to an epoch, as plain values (every implementation builds its own
    start and threats from them)."""

    position_m: tuple[float, float]
    heading_rad: float
    speed_mps: float
    threats: dict[str, tuple[tuple[float, float], float]]
    targets: list[str]
    visited: list[str]
    t_propose_s: float
    committed_to: str | None


@dataclass(frozen=True)
class Epoch:
    """One agreed epoch of a run, rebuilt: the members' inputs and tables, and the G* flown."""

    run: str
    epoch: int
    tables: dict[str, CostTable]
    flown: dict[str, str | None]
    members: dict[str, Member]


def _known_threats(mission: Mission) -> dict[str, tuple[tuple[float, float], float]]:
    """Every threat a member can know: the mission's, and its pop-ups by their ids."""
    known = Threats.known_of(mission)
    for pid, p in zip(mission.popup_ids(), mission.popup_threats, strict=True):
        known[pid] = ((float(p.position_m[0]), float(p.position_m[1])), p.lethal_radius_m)
    return known


def _vehicle_logs(run: Path) -> dict[str, list[dict[str, Any]]]:
    logs = {}
    for path in sorted((run / "vehicles").glob("*.json")):
        if not path.name.endswith(".status.json"):
            doc = json.loads(path.read_text())
            logs[doc["uav"]] = doc.get("epoch_log") or []
    return logs


def _committed_to(
    log: list[dict[str, Any]], uav: str, epoch: int, t_propose_s: float
) -> str | None:
    """The target of the vehicle's last flown leg that started by ``t_propose_s``."""
    legs = [
        e["assignment"].get(uav)
        for e in log
        if e["epoch"] < epoch and e.get("agreed") and e.get("decision") == "fly"
        and e["t_start_s"] <= t_propose_s
    ]
    return legs[-1] if legs else None


def rebuild(run: Path, planner: EpochPlanner | None = None) -> tuple[Path, list[Epoch]]:
    """The run's mission file (its ``report.json`` names it) and its agreed epochs."""
    report = json.loads((run / "report.json").read_text())
    mission_file = Path(report["mission_file"])
    mission = load_mission(mission_file)
    planner = planner or EpochPlanner(mission)
    known = _known_threats(mission)
    committed = {
        (e["uav"], e["epoch"]): bool(e.get("committed"))
        for e in report.get("events") or []
        if e.get("kind") == "epoch"
    }
    logs = _vehicle_logs(run)
    numbers = sorted({e["epoch"] for log in logs.values() for e in log if e.get("agreed")})
    epochs = []
    for n in track(numbers, description=f"tables of {run}", transient=True):
        entries = {u: e for u, log in logs.items() for e in log if e["epoch"] == n}
        tables, flown, members = {}, {}, {}
        for u, e in sorted(entries.items()):
            s = e["start"]
            t_propose = e["tables_t_propose_s"][u]
            m = members[u] = Member(
                (float(s["position_m"][0]), float(s["position_m"][1])),
                math.radians(s["heading_deg"]),
                float(s["speed_mps"]),
                {k: known[k] for k in e["threats"] if k in known},
                [t.id for t in mission.targets if t.id not in e["visited"]],
                list(e["visited"]),
                t_propose,
                _committed_to(logs[u], u, n, t_propose) if committed.get((u, n)) else None,
            )
            tables[u] = planner.table(
                u, VehicleStart(m.position_m, m.heading_rad, m.speed_mps), m.targets,
                Threats.of(m.threats), t_propose_s=m.t_propose_s, visited=m.visited,
                committed_to=m.committed_to,
            )
            flown[u] = e["assignment"].get(u)
        epochs.append(Epoch(f"{run.parent.name}/{run.name}", n, tables, flown, members))
    return mission_file, epochs


def _best_ms(call: Callable[[], Any], reps: int) -> tuple[float, Any]:
    best, out = math.inf, None
    for _ in range(reps):
        t0 = time.process_time()
        out = call()
        best = min(best, time.process_time() - t0)
    return best * 1e3, out


def time_assignments(
    impls: list[Impl], mission_file: Path, epochs: list[Epoch], reps: int
) -> list[dict[str, Any]]:
    """Per epoch: each implementation's assignment ms and G*."""
    missions = {i.name: i.mission.load_mission(mission_file) for i in impls}
    rows = []
    for ep in track(epochs, description="assignments", transient=True):
        row: dict[str, Any] = {"run": ep.run, "epoch": ep.epoch, "flown": ep.flown}
        for impl in impls:
            ms, out = _best_ms(
                lambda impl=impl, tables=ep.tables: impl.pipeline.compute_assignment(
                    missions[impl.name], tables
                ),
                reps,
            )
            row[impl.name] = {"ms": ms, "assigned": dict(out.assigned)}
        rows.append(row)
    return rows


def _same_numbers(a: list[float], b: list[float]) -> bool:
    return len(a) == len(b) and all(
        x == y or math.isclose(x, y, rel_tol=1e-9) for x, y in zip(a, b, strict=True)
    )


def time_member_stages(
    impls: list[Impl], mission_file: Path, epochs: list[Epoch], reps: int
) -> dict[str, dict[str, Any]]:
    """Per stage (``table``, ``team_message``): each implementation's CPU ms per call and
    how many calls gave the same output with every implementation."""
    planners = {
        i.name: i.pipeline.EpochPlanner(i.mission.load_mission(mission_file)) for i in impls
    }
    out: dict[str, dict[str, Any]] = {
        s: {"same": 0, **{i.name: [] for i in impls}} for s in ("table", "team_message")
    }
    jobs = [(ep, u) for ep in epochs for u in ep.members]
    for ep, u in track(jobs, description="member stages", transient=True):
        m = ep.members[u]
        target = None if m.committed_to is not None else ep.flown.get(u)
        got: dict[str, list[Any]] = {"table": [], "team_message": []}
        for impl in impls:
            planner = planners[impl.name]
            start = impl.plan.VehicleStart(m.position_m, m.heading_rad, m.speed_mps)
            threats = impl.pipeline.Threats.of(m.threats)
            planner.graph(threats)  # a flying member's graph is built by its first epoch
            ms, table = _best_ms(partial(
                planner.table, u, start, m.targets, threats, t_propose_s=m.t_propose_s,
                visited=m.visited, committed_to=m.committed_to), reps)
            out["table"][impl.name].append(ms)
            got["table"].append(table.median_length_m + table.median_threat)
            if target is not None:
                ms, msg = _best_ms(
                    partial(planner.team_message, u, start, target, threats), reps
                )
                out["team_message"][impl.name].append(ms)
                got["team_message"].append(None if msg is None else (
                    msg[0].boundary_lengths_m, msg[0].boundary_threats,
                    getattr(msg[0], "more", False)))  # fmt: skip
        for stage, values in got.items():
            same = _same_numbers if stage == "table" else _same_candidates
            if values and all(
                v is None and values[0] is None
                or v is not None and values[0] is not None and same(v, values[0])
                for v in values
            ):
                out[stage]["same"] += 1
    return out


def _same_candidates(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    """Two team messages' candidates agree: the same, or one is a first message (``more``)
    whose candidates are the first of the other's (the rest are sent when a team needs
    them)."""
    (la, ta, more_a), (lb, tb, more_b) = sorted((a, b), key=lambda x: len(x[0]))
    n = len(la)
    return (n == len(lb) or more_a) and _same_numbers(la + ta, lb[:n] + tb[:n])


def _stage_table(stages: dict[str, dict[str, Any]], impls: list[Impl], reps: int) -> Table:
    base, new = (i.name for i in impls)
    table = Table(title=f"each member's stages on the replayed epochs, CPU ms, best of {reps}: "
                        f"{base} -> {new}")
    for col in ("stage", "calls", "p50", "p90", "total", "same outputs"):
        table.add_column(col, justify="right")
    for stage, got in stages.items():
        b, n = np.array(got[base]), np.array(got[new])
        if not len(n):
            continue
        cells = []
        for q in (50, 90):
            bq, nq = float(np.percentile(b, q)), float(np.percentile(n, q))
            cells.append(f"{bq:.1f} -> {nq:.1f} ({bq / nq:.2f}x)")
        cells.append(f"{b.sum():.0f} -> {n.sum():.0f} ({b.sum() / n.sum():.2f}x)")
        table.add_row(stage, str(len(n)), *cells, f"{got['same']} of {len(n)}")
    return table


def _summary(table: Table, label: str, rows: list[dict[str, Any]], impls: list[Impl]) -> None:
    base, new = (i.name for i in impls)
    b = np.array([r[base]["ms"] for r in rows])
    n = np.array([r[new]["ms"] for r in rows])
    same = sum(r[base]["assigned"] == r[new]["assigned"] for r in rows)
    flown = sum(r[new]["assigned"] == r["flown"] for r in rows)
    cells = []
    for q in (50, 90, 100):
        bq, nq = float(np.percentile(b, q)), float(np.percentile(n, q))
        cells.append(f"{bq:.1f} -> {nq:.1f} ({bq / nq:.1f}x)")
    table.add_row(label, str(len(rows)), *cells, f"{same} of {len(rows)}", f"{flown}")


def _png(path: Path, rows: list[dict[str, Any]], impls: list[Impl]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    bins = np.logspace(0, math.log10(max(r[i.name]["ms"] for r in rows for i in impls)) + 0.1, 40)
    for impl in impls:
        ax.hist([r[impl.name]["ms"] for r in rows], bins=bins, alpha=0.6, label=impl.name)
    ax.set_xscale("log")
    ax.set_xlabel("assignment search of one epoch, CPU ms (every member computes it)")
    ax.set_ylabel("epochs")
    ax.set_title(f"{len(rows)} epochs of flown runs, replayed")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(
    runs: list[Path],
    baseline: str,
    reps: int = 2,
    png: Path | None = None,
    stages: bool = False,
) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]:
    """Replay ``runs``: the assignment's rows (one per epoch) and, with ``stages``, the
    member stages' figures (:func:`time_member_stages`, over every run)."""
    console = Console()
    impls = [load_baseline(baseline), current()]
    rows: list[dict[str, Any]] = []
    per_run = []
    member: dict[str, dict[str, Any]] = {}
    for run in runs:
        mission_file, epochs = rebuild(run)
        got = time_assignments(impls, mission_file, epochs, reps)
        per_run.append((f"{run.parent.name}/{run.name}", got))
        rows += got
        if stages:
            for stage, figures in time_member_stages(impls, mission_file, epochs, reps).items():
                acc = member.setdefault(stage, {"same": 0, **{i.name: [] for i in impls}})
                acc["same"] += figures["same"]
                for impl in impls:
                    acc[impl.name] += figures[impl.name]
    table = Table(title=f"assignment of every epoch, CPU ms, best of {reps}: "
                        f"{impls[0].name} -> {impls[1].name}")
    for col in ("run", "epochs", "p50", "p90", "max", "same G*", "G* as flown"):
        table.add_column(col, justify="right")
    for name, got in per_run:
        _summary(table, name, got, impls)
    if len(per_run) > 1:
        _summary(table, "all", rows, impls)
    console.print(table)
    if member:
        console.print(_stage_table(member, impls, reps))
    slow = sorted(rows, key=lambda r: -r[impls[0].name]["ms"])[:5]
    console.print("slowest epochs with the baseline: " + ", ".join(
        f"{r['run']} epoch {r['epoch']} {r[impls[0].name]['ms']:.0f} -> "
        f"{r[impls[1].name]['ms']:.0f} ms" for r in slow))
    if png is not None:
        _png(png, rows, impls)
        console.print(f"wrote {png}")
    return rows, member


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (report.json, vehicles/)")
    ap.add_argument("--baseline", default="2ed2f40", help="git commit of the baseline")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--png", type=Path, help="histogram of the epochs' times")
    ap.add_argument("--stages", action="store_true",
                    help="each member's table and team message replayed too")
    a = ap.parse_args()
    for r in a.runs:
        if not (r / "report.json").is_file():
            print(f"bench_epochs: {r}: no report.json (not a run's output directory)",
                  file=sys.stderr)
            sys.exit(2)
    main(a.runs, a.baseline, a.reps, a.png, a.stages)
