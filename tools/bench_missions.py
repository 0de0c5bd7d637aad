"""Reliability benchmark: whole missions flown again and again, on a quiet or a busy host.

Flies, ``--runs`` times each, the case study, the pop-up mission and random missions with
pop-ups (``tools/random_mission.py``: 4-6 vehicles, 4-8 targets), each with
``companion run MISSION --speedup S --out DIR`` exactly as a user runs it (``--netns``: each
vehicle a host of its own through the Zenoh router, as root), while
``--busy-cores C`` bounded busy-loop processes keep C cores busy beside it (each stops by
itself after ``--busy-limit-s``, and is stopped at the end). Per mission kind it prints:

- the success rate (exit 0, every target visited) and the failures' reasons;
- the arrival spread of every team, p50 / p99 / max (s), and ``|arrival - TOT*|`` p99 / max;
- every flight miss (a spread or arrival error of 1 s or more, a member missing or dropped);
- the largest setpoint gap the autopilots saw (wall and sim seconds), the SITL's effective
  speed-up (lowest), and the wall time of a run;
- the wall time each member took to agree an epoch, planning included (p50 / p90).

``--kinds team20`` (not in the default kinds) is issue 16's team: random missions of 20
vehicles, 30 targets, 30 threats and 2 pop-ups (seeds 2000 + i); ``teamVxT`` (e.g.
``team10x15``) the same with V vehicles and T targets.

The baseline, measured in the same process, is one run of each kind on the quiet host
before the busy loops start (with ``--busy-cores 0`` it is the first run itself): the
table gives each kind's median wall time as a ratio to it. PNG histograms of the spreads
(``spreads.png``) and of the epochs' agreement times (``epochs.png``, each kind's p90
marked) go beside the JSON summary.

    .venv/bin/python tools/bench_missions.py --runs 20 [--busy-cores 1] [--out out/bench]
    .venv/bin/python tools/bench_missions.py --quick        # one run of each kind
    sudo .venv/bin/python tools/bench_missions.py --kinds team20 --runs 5 --speedup 4 --netns
    .venv/bin/python tools/bench_missions.py --summarise OUT1 OUT2 --out OUT  # pooled, no flight

``--summarise`` flies nothing: it pools runs flown before (each run's ``outcome.json`` and
``report.json``; the benches' ``--out`` directories or single run directories) into one
table, ``summary.json`` and the PNGs, as if one bench had flown them all.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

from random_mission import random_mission_toml  # noqa: E402

__all__ = ["main", "run_once", "summarise"]


@dataclass
class Outcome:
    kind: str
    mission: str
    code: int
    wall_s: float
    reason: str = ""
    spreads_s: list[float] = field(default_factory=list)
    errors_s: list[float] = field(default_factory=list)
    misses: list[Any] = field(default_factory=list)
    gap_wall_s: float | None = None
    gap_sim_s: float | None = None
    speedup_min: float | None = None
    epoch_walls_s: list[float] = field(default_factory=list)
    epoch_phases_s: dict[str, list[float]] = field(default_factory=dict)  # per phase_s key
    epoch_cpu_s: dict[str, list[float]] = field(default_factory=dict)  # per cpu_s key, + "all"
    clock_lead_s: dict[str, list[float]] = field(default_factory=dict)  # p50, p90: a vehicle's

    @property
    def ok(self) -> bool:
        return self.code == 0 and not self.misses


def _busy(limit_s: float) -> None:  # a bounded busy loop: stops by itself
    os.nice(0)
    end = time.monotonic() + limit_s
    x = 0
    while time.monotonic() < end:
        x = (x * 1103515245 + 12345) % 2147483648


def _random(out: Path, name: str, seed: int, uavs: int, targets: int) -> Path:
    path = out / "missions" / f"{name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(random_mission_toml(seed=seed, uavs=uavs, targets=targets, threats=30,
                                        popups=2, name=name))  # fmt: skip
    return path


def _missions(runs: int, out: Path, kinds: list[str], first: int = 0) -> list[tuple[str, Path]]:
    out.mkdir(parents=True, exist_ok=True)
    jobs: list[tuple[str, Path]] = []
    for i in range(first, first + runs):
        jobs.append(("case_study", ROOT / "missions" / "case_study.toml"))
        jobs.append(("popup", ROOT / "missions" / "popup.toml"))
        if "random" in kinds:
            rng = np.random.default_rng(1000 + i)
            uavs, targets = int(rng.integers(4, 7)), int(rng.integers(4, 9))
            jobs.append(("random", _random(out, f"random_{i}", 1000 + i, uavs, targets)))
        if "team20" in kinds:
            jobs.append(("team20", _random(out, f"team20_{i}", 2000 + i, 20, 30)))
        for kind in kinds:
            if (size := _team_size(kind)) is not None:
                jobs.append((kind, _random(out, f"{kind}_{i}", 2000 + i, *size)))
    return [j for j in jobs if j[0] in kinds]


def _team_size(kind: str) -> tuple[int, int] | None:
    """``teamVxT`` (e.g. ``team10x15``): V vehicles and T targets; None for other kinds."""
    v, sep, t = kind.removeprefix("team").partition("x")
    if not (kind.startswith("team") and sep and v.isdigit() and t.isdigit()):
        return None
    return int(v), int(t)


def run_once(kind: str, mission: Path, out: Path, speedup: float, timeout_s: float,
             extra: tuple[str, ...] = ()) -> Outcome:
    """One ``companion run`` (``extra``: more of its options); its report read into an
    :class:`Outcome`."""
    t0 = time.monotonic()
    argv = [sys.executable, "-m", "companion.cli", "run", str(mission), "--out", str(out),
            "--speedup", format(speedup, "g"), "--timeout-s", format(timeout_s, "g"),
            *extra]  # fmt: skip
    try:
        proc = subprocess.run(
            argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s + 120
        )
        code, text = proc.returncode, proc.stdout + proc.stderr
    except subprocess.TimeoutExpired:
        code, text = -1, "timed out"
    wall = time.monotonic() - t0
    out.mkdir(parents=True, exist_ok=True)  # what --summarise reads again
    (out / "outcome.json").write_text(json.dumps(
        {"kind": kind, "mission": mission.name, "code": code, "wall_s": wall, "text": text[-300:]}
    ))
    return read_run(out)


def read_run(out: Path) -> Outcome:
    """A flown run's :class:`Outcome` from its directory: ``outcome.json`` (written by
    :func:`run_once`: the kind, the exit code, the wall time) and the run's ``report.json``.
    A run without ``outcome.json`` (flown by hand, or by an older bench) takes its kind from
    its directory's name (``run_000_team20``), its code from the report's status (0:
    complete) and no wall time."""
    path = out / "report.json"
    report = json.loads(path.read_text()) if path.exists() else {}
    kept = out / "outcome.json"
    if kept.exists():
        meta = json.loads(kept.read_text())
    else:
        name = out.name.split("_", 2)[-1] if out.name.startswith("run_") else out.name
        meta = {"kind": name, "mission": Path(report.get("mission_file") or name).name,
                "code": 0 if report.get("status") == "complete" else 1, "wall_s": math.nan,
                "text": ""}
    o = Outcome(meta["kind"], meta["mission"], int(meta["code"]), float(meta["wall_s"]),
                str(report.get("reason") or meta.get("text", "")))
    for tid, t in (report.get("targets") or {}).items():
        if t.get("spread_s") is not None:
            o.spreads_s.append(float(t["spread_s"]))
        o.errors_s += [abs(float(e)) for e in (t.get("tot_error_s") or {}).values()]
        for key in ("missing", "dropped"):
            if t.get(key):
                o.misses.append((tid, key, t[key]))
        if not t.get("visited", False):
            o.misses.append((tid, "not visited"))
        if (t.get("spread_s") or 0.0) >= 1.0:
            o.misses.append((tid, "spread_s", t["spread_s"]))
        o.misses += [(tid, "tot_error_s", u, e) for u, e in t["tot_error_s"].items() if abs(e) >= 1]
    plans = [e for e in report.get("events") or []
             if e.get("kind") == "plan" and e.get("agreed") and "wall_s" in e]
    o.epoch_walls_s = [float(e["wall_s"]) for e in plans]
    for e in plans:
        for phase, s in (e.get("phase_s") or {}).items():
            o.epoch_phases_s.setdefault(phase, []).append(float(s))
        cpu = e.get("cpu_s") or {}
        for part, s in (*cpu.items(), ("all", sum(cpu.values()))):
            if cpu:
                o.epoch_cpu_s.setdefault(part, []).append(float(s))
    for v in (report.get("vehicles") or {}).values():
        for q in ("p50", "p90"):
            if v.get(f"clock_lead_{q}_s") is not None:
                o.clock_lead_s.setdefault(q, []).append(float(v[f"clock_lead_{q}_s"]))
    sitl = report.get("sitl") or {}
    o.gap_wall_s = sitl.get("setpoint_gap_max_wall_s")
    o.gap_sim_s = sitl.get("setpoint_gap_max_sim_s")
    o.speedup_min = sitl.get("min_window_speedup")
    return o


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def _p50_p90(per_run: list[dict[str, list[float]]]) -> dict[str, list[float | None]]:
    """``{key: [p50, p90]}`` over every run's samples of each key (first-seen order)."""
    keys = dict.fromkeys(k for run in per_run for k in run)
    return {k: [_pct(xs, 50), _pct(xs, 90)]
            for k in keys if (xs := [x for run in per_run for x in run.get(k, [])])}


def summarise(outcomes: list[Outcome], baseline: dict[str, float]) -> dict[str, Any]:
    """Per mission kind: the figures the table prints (JSON-ready)."""
    out: dict[str, Any] = {}
    for kind in sorted({o.kind for o in outcomes}):
        os_ = [o for o in outcomes if o.kind == kind]
        spreads = [s for o in os_ for s in o.spreads_s]
        errors = [e for o in os_ for e in o.errors_s]
        gaps_w = [o.gap_wall_s for o in os_ if o.gap_wall_s is not None]
        gaps_s = [o.gap_sim_s for o in os_ if o.gap_sim_s is not None]
        speed = [o.speedup_min for o in os_ if o.speedup_min is not None]
        walls = [w for o in os_ for w in o.epoch_walls_s]
        timed = [o.wall_s for o in os_ if math.isfinite(o.wall_s)]
        wall = float(np.median(timed)) if timed else None
        out[kind] = {
            "runs": len(os_),
            "ok": sum(o.ok for o in os_),
            "spread_p50_s": _pct(spreads, 50),
            "spread_p99_s": _pct(spreads, 99),
            "spread_max_s": max(spreads, default=None),
            "tot_error_p99_s": _pct(errors, 99),
            "tot_error_max_s": max(errors, default=None),
            "setpoint_gap_max_wall_s": max(gaps_w, default=None),
            "setpoint_gap_max_sim_s": max(gaps_s, default=None),
            "effective_speedup_min": min(speed, default=None),
            # the most a vehicle's clock ran ahead of its autopilot, at its p50 and its p90
            **{f"clock_lead_{q}_max_s": max((x for o in os_ for x in o.clock_lead_s.get(q, [])),
                                            default=None) for q in ("p50", "p90")},
            "epoch_wall_p50_s": _pct(walls, 50),
            "epoch_wall_p90_s": _pct(walls, 90),
            # where the epochs' wall time went: the own table, then the negotiation's phases
            "epoch_phase_p50_p90_s": _p50_p90([o.epoch_phases_s for o in os_]),
            # what a member's epoch cost in CPU: its epoch thread, its worker's stages, all
            "epoch_cpu_p50_p90_s": _p50_p90([o.epoch_cpu_s for o in os_]),
            "wall_median_s": wall,
            "wall_ratio_to_baseline": (
                wall / baseline[kind] if wall is not None and baseline.get(kind) else None
            ),
            "failures": [
                {"mission": o.mission, "code": o.code, "reason": o.reason, "misses": o.misses}
                for o in os_
                if not o.ok
            ],
        }
    return out


def _fmt(x: Any, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def _table(summary: dict[str, Any], title: str) -> Table:
    t = Table(title=title)
    for col in ("mission", "ok", "spread p50/p99/max s", "|arr-TOT*| p99/max s",
                "gap wall/sim s", "speed-up min", "clock lead p50/p90 s",
                "epoch wall p50/p90 s", "wall s (x base)"):  # fmt: skip
        t.add_column(col)
    for kind, s in summary.items():
        t.add_row(
            kind,
            f"{s['ok']}/{s['runs']}",
            f"{_fmt(s['spread_p50_s'])}/{_fmt(s['spread_p99_s'])}/{_fmt(s['spread_max_s'])}",
            f"{_fmt(s['tot_error_p99_s'])}/{_fmt(s['tot_error_max_s'])}",
            f"{_fmt(s['setpoint_gap_max_wall_s'], '.3f')}/{_fmt(s['setpoint_gap_max_sim_s'])}",
            _fmt(s["effective_speedup_min"], ".1f"),
            f"{_fmt(s['clock_lead_p50_max_s'], '.3f')}/{_fmt(s['clock_lead_p90_max_s'], '.3f')}",
            f"{_fmt(s['epoch_wall_p50_s'])}/{_fmt(s['epoch_wall_p90_s'])}",
            f"{_fmt(s['wall_median_s'], '.0f')} ({_fmt(s['wall_ratio_to_baseline'])})",
        )
    return t


def _histogram(outcomes: list[Outcome], path: Path, values: str, xlabel: str,
               ylabel: str) -> dict[str, float]:
    """A histogram per mission kind of every run's ``values`` (an :class:`Outcome` list
    field), with the 1 s line (the spread's bound, the epoch agreement's target) and each
    kind's p90 dotted; returns those p90s (the legend's)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    p90: dict[str, float] = {}
    for kind in sorted({o.kind for o in outcomes}):
        xs = [s for o in outcomes if o.kind == kind for s in getattr(o, values)]
        if xs:
            p90[kind] = float(np.percentile(xs, 90))
            bars = ax.hist(xs, bins=np.linspace(0.0, max(1.0, max(xs)), 41), alpha=0.6,
                           label=f"{kind} (p90 {p90[kind]:.2f} s)")[2]
            ax.axvline(p90[kind], color=bars[0].get_facecolor(), lw=1, ls=":")
    ax.axvline(1.0, color="k", lw=1, ls="--")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return p90


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="runs of each mission kind")
    ap.add_argument("--busy-cores", type=int, default=0, help="busy-loop processes beside")
    ap.add_argument("--busy-limit-s", type=float, default=3600.0, help="each busy loop's life")
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--first-run", type=int, default=0, metavar="K",
                    help="index of the first run: its random missions' seeds (team20: 2000 + K)")
    ap.add_argument("--timeout-s", type=float, default=900.0, help="wall-time limit a run")
    ap.add_argument("--kinds", nargs="+", default=["case_study", "popup", "random"])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_missions")
    ap.add_argument("--quick", action="store_true", help="one run of each kind, quiet host")
    ap.add_argument("--netns", action="store_true",
                    help="companion run --netns: a host per vehicle, through the router (root)")
    ap.add_argument("--summarise", nargs="+", type=Path, metavar="DIR",
                    help="fly nothing: summarise runs flown before (run directories, or the "
                         "--out of benches, e.g. of --first-run pieces) into --out")
    args = ap.parse_args(argv)
    console = Console()
    if args.summarise:
        runs = [d for top in args.summarise
                for d in ([top] if (top / "report.json").exists()
                          else sorted(top.glob("run_*")))]  # fmt: skip
        if not runs:
            console.print(f"[red]no flown run (report.json) in {args.summarise}[/]")
            return 2
        outcomes = [read_run(d) for d in runs]
        title = f"{len(runs)} runs flown before ({', '.join(str(d) for d in args.summarise)})"
        return _report(console, outcomes, {}, title, args.out)
    if args.quick:
        args.runs, args.busy_cores = 1, 0
    jobs = _missions(args.runs, args.out, args.kinds, args.first_run)
    extra = ("--netns",) if args.netns else ()
    outcomes: list[Outcome] = []
    baseline: dict[str, float] = {}
    busy: list[mp.Process] = []
    try:
        with Progress(console=console) as progress:
            task = progress.add_task("missions", total=len(jobs) + len(args.kinds))
            if args.busy_cores:  # the quiet baseline first, one run of each kind
                for kind in args.kinds:
                    mission = next(p for k, p in jobs if k == kind)
                    o = run_once(kind, mission, args.out / f"base_{kind}", args.speedup,
                                 args.timeout_s, extra)  # fmt: skip
                    baseline[kind] = o.wall_s
                    progress.advance(task)
                busy = [mp.Process(target=_busy, args=(args.busy_limit_s,), daemon=True)
                        for _ in range(args.busy_cores)]  # fmt: skip
                for b in busy:
                    b.start()
            else:
                progress.advance(task, len(args.kinds))
            for i, (kind, mission) in enumerate(jobs):
                o = run_once(kind, mission, args.out / f"run_{i:03d}_{kind}", args.speedup,
                             args.timeout_s, extra)  # fmt: skip
                outcomes.append(o)
                baseline.setdefault(kind, o.wall_s)
                bad = f"[red]{o.code} {o.reason[:60]} {o.misses[:2]}[/]"
                mark = "[green]ok[/]" if o.ok else bad
                progress.console.print(f"{kind} {mission.name}: {mark} ({o.wall_s:.0f} s)")
                progress.advance(task)
    finally:
        for b in busy:
            b.terminate()
            b.join(timeout=5)
    title = (f"{args.runs} runs each, speed-up {args.speedup:g}, {args.busy_cores} busy cores"
             + (", a host per vehicle (--netns)" if args.netns else ""))
    return _report(console, outcomes, baseline, title, args.out)


def _report(console: Console, outcomes: list[Outcome], baseline: dict[str, float], title: str,
            out: Path) -> int:
    """Print the table and where the epochs went; write ``summary.json`` and the PNGs."""
    summary = summarise(outcomes, baseline)
    console.print(_table(summary, title))
    for kind, s in summary.items():
        for key, what, spec in (("epoch_phase_p50_p90_s", "epoch phases p50/p90 s", ".2f"),
                                ("epoch_cpu_p50_p90_s", "epoch CPU p50/p90 s", ".3f")):
            parts = ", ".join(f"{p} {_fmt(a, spec)}/{_fmt(b, spec)}"
                              for p, (a, b) in s[key].items())
            if parts:
                console.print(f"{kind}: {what}: {parts}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps({"title": title, "kinds": summary}, indent=1))
    _histogram(outcomes, out / "spreads.png", "spreads_s",
               "arrival spread of a team (s)", "teams")
    _histogram(outcomes, out / "epochs.png", "epoch_walls_s",
               "a member's epoch agreed, planning included (s, wall)", "member-epochs")
    console.print(f"summary: {out / 'summary.json'}, histograms: "
                  f"{out / 'spreads.png'}, {out / 'epochs.png'}")
    return 0 if all(o.ok for o in outcomes) else 1


if __name__ == "__main__":
    raise SystemExit(main())
