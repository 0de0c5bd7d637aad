"""Teams without a common TOT over random missions planned from hold-orbit starts.

A team whose members' feasible TOT sets do not meet used to hold, plan the same epoch again
and fail the same way (a livelock). This plans ``--missions`` random missions
(``tools/random_mission.py``: 100 km world, 30 threats, 4-6 vehicles, 4-8 targets) with
``plan_epoch`` from starts like after a hold: every vehicle anywhere in the region, any
heading, flying at a speed of its range. It counts, with the code of ``--baseline``
(default ``54c4c38``, imported from git in this process, see ``tools/bench_planning.py``)
and with this tree, the teams left without a common TOT in the final plan (this tree
re-assigns a team that fails within ``intercept.max_delay_s``; those failures are counted
apart), and the loiter the plans needed.

Usage::

    python tools/bench_livelock.py --missions 200
    python tools/bench_livelock.py --quick        # 3 missions
"""

from __future__ import annotations

import argparse
import math
import statistics
import tomllib
from typing import Any

import numpy as np
from bench_planning import Impl, current, load_baseline, random_text
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

__all__ = ["hold_starts", "main", "mission_text"]


def mission_text(seed: int) -> str:
    """Random mission ``seed``: 4-6 vehicles, 4-8 targets, 30 threats, 100 km."""
    return random_text(seed, name="livelock", draw_seed=10_000 + seed)


def hold_starts(impl: Impl, mission: Any, seed: int) -> dict[str, Any]:
    """Every vehicle anywhere in the region, any heading, at a speed of its range."""
    rng = np.random.default_rng(20_000 + seed)
    reg = mission.mission.region_m
    return {
        u.id: impl.plan.VehicleStart(
            (
                float(rng.uniform(reg.east_min, reg.east_max)),
                float(rng.uniform(reg.north_min, reg.north_max)),
            ),
            float(rng.uniform(-math.pi, math.pi)),
            float(rng.uniform(u.speed_min_mps, u.speed_max_mps)),
        )
        for u in mission.uavs
    }


def _plan(impl: Impl, seed: int) -> dict[str, Any]:
    mission = impl.mission.mission_from_dict(tomllib.loads(mission_text(seed)))
    epoch = impl.plan.EpochInput(
        mission,
        mission.threats_m(),
        hold_starts(impl, mission, seed),
        tuple(t.id for t in mission.targets),
        mission.lethal_radii_m(),
    )
    plan = impl.pipeline.plan_epoch(epoch)
    no_tot = [t for t, r in plan.teams.items() if r.tot is None and "no common TOT" in r.failure]
    loiter = [
        c.orbits
        for r in plan.teams.values()
        if r.tot is not None
        for c in r.tot.choices.values()
    ]
    failed = getattr(plan, "failed_teams", {})
    return {
        "teams": len(plan.teams),
        "no_tot": len(no_tot),
        "other_failures": sum(1 for r in plan.teams.values() if r.tot is None) - len(no_tot),
        "reassigned": len(failed),
        "max_orbits": max(loiter, default=0),
        "intercept_s": plan.timings_s.get("intercept_s", 0.0),
        "examples": [plan.teams[t].failure for t in no_tot][:1],
    }


def main(missions: int, baseline: str) -> None:
    console = Console()
    impls = [load_baseline(baseline), current()]
    rows: dict[str, list[dict[str, Any]]] = {impl.name: [] for impl in impls}
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("planning", total=missions * len(impls))
        for seed in range(missions):
            for impl in impls:
                rows[impl.name].append(_plan(impl, seed))
                progress.advance(task)
    table = Table(title=f"{missions} random missions from hold-orbit starts")
    for col in ("code", "teams", "no common TOT", "other failures", "re-assigned",
                "most orbits", "intercept ms (median)"):
        table.add_column(col, justify="right")
    for impl in impls:
        r = rows[impl.name]
        table.add_row(
            impl.name,
            str(sum(x["teams"] for x in r)),
            str(sum(x["no_tot"] for x in r)),
            str(sum(x["other_failures"] for x in r)),
            str(sum(x["reassigned"] for x in r)),
            str(max(x["max_orbits"] for x in r)),
            f"{statistics.median(x['intercept_s'] for x in r) * 1e3:.0f}",
        )
    console.print(table)
    for impl in impls:
        bad = [(i, x["examples"]) for i, x in enumerate(rows[impl.name]) if x["no_tot"]]
        console.print(f"{impl.name}: missions with a team without a common TOT: "
                      f"{[i for i, _ in bad]}")
        if bad:
            console.print(f"  e.g. seed {bad[0][0]}: {bad[0][1][0]}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=200)
    ap.add_argument("--baseline", default="54c4c38", help="git commit of the baseline")
    ap.add_argument("--quick", action="store_true", help="smoke run: 3 missions")
    a = ap.parse_args()
    main(3 if a.quick else a.missions, a.baseline)
