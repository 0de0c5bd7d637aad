"""Fig. 10 of Beard et al. 2002: how often the intercept manager fails as threats get denser.

Three UAVs and one target fixed (:data:`LAYOUT`, a 50 km world; speeds 100-150 m/s, so TOTs
of 3.5-20 minutes), N = 10, 20, ..., 100 random threats. For each N, random threat layouts are
drawn until ten instantiations of the intercept manager succeed, in three modes run on the
same layouts:

- ``fixed``: the paper's set-up, k = 10 candidates per vehicle, no fallback;
- ``orbits``: k = 10, then loiter orbits (up to ``--max-orbits`` circles at the start);
- ``adaptive``: k doubled for the members whose feasible TOT sets miss the others (up to
  ``--k-max``), then loiter orbits (up to ``--max-orbits`` circles at the start).

Per N and mode: instantiations needed for the successes, failures, and the means over the
successes of the team's total cost J = kappa J_length + (1 - kappa) J_threat at TOT*, of its
length (orbits included) and of its threat part. Writes ``--out`` (PNG) and the same name with
``.json``. Run: ``.venv/bin/python tools/experiments/intercept_fig10.py --out out/fig10.png``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import Progress

sys.path.insert(0, str(Path(__file__).resolve().parent))

from intercept_common import (  # noqa: E402
    KAPPA,
    ORBIT_TIME_S,
    PLANNER,
    SPEED_MAX_MPS,
    SPEED_MIN_MPS,
    Candidates,
    Layout,
    limits,
)

from companion.intercept import NoCommonTOT, plan_team  # noqa: E402

LAYOUT = Layout(
    region_m=(-25000.0, 25000.0, -25000.0, 25000.0),
    starts_m={"uav1": (-20000.0, -20000.0), "uav2": (-20000.0, 10000.0), "uav3": (0.0, -10000.0)},
    target_m=(12000.0, 8000.0),
    radar_radius_m=2000.0,
)


def instantiate(cands: Candidates, *, k: int, k_max: int, max_orbits: int) -> dict[str, Any] | None:
    """One run of the intercept manager on one threat layout; None if it fails."""
    try:
        tot, k_used, functions = plan_team(
            list(LAYOUT.starts_m), cands, limits, kappa=KAPPA, k=k, k_max=k_max,
            max_orbits=max_orbits,
        )  # fmt: skip
    except NoCommonTOT:
        return None
    length = sum(c.length_m + c.extension_m for c in tot.choices.values())
    return {
        "tot_s": tot.tot_s,
        "total_cost": tot.total_cost,
        "length_m": length,
        "threat_cost": (tot.total_cost - KAPPA * length) / (1.0 - KAPPA),
        "k_used": k_used,
        "orbits": sum(c.orbits for c in tot.choices.values()),
        "k_members": {m: len(f.lengths_m) for m, f in functions.items()},
    }


def _summary(runs: list[dict[str, Any] | None], successes: int) -> dict[str, Any]:
    ok = [r for r in runs if r is not None][:successes]
    hit = np.flatnonzero(np.cumsum([r is not None for r in runs]) >= successes)
    needed = int(hit[0]) + 1 if hit.size else None

    def mean(key: str) -> float | None:
        return statistics.fmean(r[key] for r in ok) if ok else None

    return {
        "instantiations": needed if needed is not None else len(runs),
        "reached": needed is not None,
        "failures": sum(r is None for r in runs[: needed or len(runs)]),
        "mean_total_cost": mean("total_cost"),
        "mean_length_m": mean("length_m"),
        "mean_threat_cost": mean("threat_cost"),
        "mean_tot_s": mean("tot_s"),
        "max_k_used": max((r["k_used"] for r in ok), default=None),
        "with_orbits": sum(r["orbits"] > 0 for r in ok),
        "runs": runs[: needed or len(runs)],
    }


def run_study(
    counts: list[int],
    *,
    successes: int,
    seed: int,
    k: int,
    k_max: int,
    max_orbits: int,
    max_instantiations: int,
) -> dict[str, Any]:
    """Every mode on the same random layouts, per threat count."""
    modes = {
        "fixed": {"k": k, "k_max": k, "max_orbits": 0},
        "orbits": {"k": k, "k_max": k, "max_orbits": max_orbits},
        "adaptive": {"k": k, "k_max": k_max, "max_orbits": max_orbits},
    }
    per_count: dict[str, Any] = {}
    with Progress(transient=True) as progress:
        task = progress.add_task("fig 10", total=len(counts))
        for n in counts:
            rng = np.random.default_rng([seed, n])
            runs: dict[str, list[dict[str, Any] | None]] = {m: [] for m in modes}
            layouts = 0
            while layouts < max_instantiations and any(
                _count(r) < successes for r in runs.values()
            ):
                cands = Candidates(LAYOUT, LAYOUT.random_threats(rng, n))
                layouts += 1
                for mode, kw in modes.items():
                    if _count(runs[mode]) < successes:
                        runs[mode].append(instantiate(cands, **kw))
                progress.update(
                    task, description=f"N={n}: {layouts} layouts, k={k} ok {_count(runs['fixed'])}"
                )
            per_count[str(n)] = {m: _summary(r, successes) for m, r in runs.items()}
            progress.advance(task)
    return {
        "figure": "Beard et al. 2002, Fig. 10",
        "planner": PLANNER,
        "layout": {
            "region_m": LAYOUT.region_m,
            "starts_m": LAYOUT.starts_m,
            "target_m": LAYOUT.target_m,
            "radar_radius_m": LAYOUT.radar_radius_m,
        },
        "speed_range_mps": [SPEED_MIN_MPS, SPEED_MAX_MPS],
        "orbit_time_s": ORBIT_TIME_S,
        "kappa": KAPPA,
        "seed": seed,
        "k": k,
        "k_max": k_max,
        "max_orbits": max_orbits,
        "successes": successes,
        "counts": per_count,
    }


def _count(runs: list[dict[str, Any] | None]) -> int:
    return sum(r is not None for r in runs)


def plot(result: dict[str, Any], out_png: Path) -> None:
    """Instantiations needed and mean costs versus the number of threats, both modes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = [int(n) for n in result["counts"]]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    labels = {
        "fixed": f"k = {result['k']}",
        "orbits": f"k = {result['k']} + orbits <= {result['max_orbits']}",
        "adaptive": f"adaptive k <= {result['k_max']} + orbits <= {result['max_orbits']}",
    }
    styles = {
        "fixed": ("o-", "tab:blue"),
        "orbits": ("^:", "tab:orange"),
        "adaptive": ("s--", "tab:green"),
    }
    for mode, (style, color) in styles.items():
        rows = [result["counts"][str(n)][mode] for n in ns]
        kw = {"color": color, "label": labels[mode]}
        axes[0].plot(ns, [r["instantiations"] for r in rows], style, **kw)
        axes[1].plot(ns, [r["mean_total_cost"] or np.nan for r in rows], style, **kw)
        axes[2].plot(ns, [r["mean_threat_cost"] or np.nan for r in rows], style, color=color,
                     label=f"threat, {mode}")  # fmt: skip
        axes[2].plot(ns, [r["mean_length_m"] or np.nan for r in rows], style, color=color,
                     alpha=0.4, label=f"length (m), {mode}")  # fmt: skip
    axes[0].axhline(result["successes"], color="grey", lw=0.8)
    axes[0].set(xlabel="threats N", ylabel=f"instantiations for {result['successes']} successes")
    axes[1].set(xlabel="threats N", ylabel="mean team cost J at TOT*")
    axes[2].set(xlabel="threats N", ylabel="mean team length / threat cost", yscale="log")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Intercept manager: 3 UAVs, 1 target, random threats (Fig. 10)")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def _line(r: dict[str, Any]) -> str:
    cost = r["mean_total_cost"] or float("nan")
    return (
        f"{r['instantiations']:>3} inst. ({r['failures']} fail), J {cost:.3g}, "
        f"k<={r['max_k_used']}, {r['with_orbits']} orbiting"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/intercept_fig10.png"))
    p.add_argument("--seed", type=int, default=10)
    p.add_argument("--counts", type=int, nargs="+", default=list(range(10, 101, 10)))
    p.add_argument("--successes", type=int, default=10)
    p.add_argument("--k", type=int, default=10)
    p.add_argument("--k-max", type=int, default=80)
    p.add_argument("--max-orbits", type=int, default=6)
    p.add_argument("--max-instantiations", type=int, default=200)
    a = p.parse_args(argv)
    result = run_study(
        a.counts, successes=a.successes, seed=a.seed, k=a.k, k_max=a.k_max,
        max_orbits=a.max_orbits, max_instantiations=a.max_instantiations,
    )  # fmt: skip
    out_json = a.out.with_suffix(".json")
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(result, indent=1))
    plot(result, a.out)
    for n, row in result["counts"].items():
        print(f"N={n:>3}: " + " | ".join(f"{m}: {_line(r)}" for m, r in row.items()))
    print(f"wrote {a.out} and {out_json} (planner: {result['planner']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
