"""Complexity study of the satisficing target assignment (Beard et al. 2002, Sec. III-B-1).

The paper: 2000 random trials, 10 targets, 6 vehicles, a 100 km world, vehicles uniform in a
20 km border band; the satisficing space prod |S_Vi| had median 2400, mean 4437, std 7214,
max 122 472, 9.3 % above 10 000, and N^M / mean = 417 (10^6 / 2400 in its text). It does not
state the threat count nor b, so both are swept here (threats 10, 30, 60, 100; b 1, 1.5, 2,
2.5); the same trial keeps its vehicles and targets at every threat count. For each setting we
report those statistics and the exact search's nodes visited on the same trials.

Writes ``DIR/assign_complexity.json``, ``DIR/assign_complexity.png`` (histograms of
log10 prod |S_Vi| per setting) and ``DIR/assign_complexity_medians.npz`` (per threat count
``P<n>``: (trials, 2, M, N) median length and threat, so the assignment can be re-studied
without re-planning).
Run: ``.venv/bin/python tools/experiments/assign_complexity.py --trials 2000 --out out/assign``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from assign_common import (  # noqa: E402
    ALPHA_M4,
    K_PATHS,
    KAPPA,
    jsonable,
    parallel_map,
    random_world,
    summary,
    trial_rngs,
    world_medians,
)

from companion.assign import DEFAULT_EPSILON, satisficing, solve_assignment  # noqa: E402

PAPER = {"median": 2400.0, "mean": 4437.0, "std": 7214.0, "max": 122472.0,
         "share_above_10000": 0.093, "exhaustive_over_mean": 417.0}
BIG = 10_000


def run_trial(
    seq: np.random.SeedSequence, *, threat_counts: list[int], selectivities: list[float],
    n_vehicles: int, n_targets: int, epsilon: float, k: int,
) -> dict[str, Any]:
    """One trial: every threat count, every b. Pure function of ``seq``."""
    rng = np.random.default_rng(seq)
    world = random_world(rng, n_vehicles, n_targets)
    out: dict[str, Any] = {}
    for p in threat_counts:
        threats = rng.uniform(0.0, world.size_m, size=(p, 2))
        t0 = time.perf_counter()
        med_len, med_thr = world_medians(world, threats, k=k)
        plan_s = time.perf_counter() - t0
        per_b = {}
        for b in selectivities:
            sat = satisficing(med_len, med_thr, selectivity=b)
            t1 = time.perf_counter()
            res = solve_assignment(sat, epsilon=epsilon)
            per_b[str(b)] = {
                "space": res.satisficing_space,
                "nodes": res.nodes_visited,
                "search_s": time.perf_counter() - t1,
                "sizes": [len(s) for s in sat.sets],
                "lowered": int(np.sum(sat.selectivity_used < b)),
            }
        out[str(p)] = {"plan_s": plan_s, "per_b": per_b, "medians": np.stack([med_len, med_thr])}
    return out


def rerun_assignment(
    medians: dict[str, np.ndarray], *, threat_counts: list[int], selectivities: list[float],
    epsilon: float, plan_s: float = float("nan"),
) -> list[dict[str, Any]]:
    """The per-trial records of :func:`run_trial` from saved medians (no re-planning)."""
    n_trials = len(next(iter(medians.values())))
    trials: list[dict[str, Any]] = []
    for i in range(n_trials):
        out: dict[str, Any] = {}
        for p in threat_counts:
            med_len, med_thr = medians[f"P{p}"][i]
            per_b = {}
            for b in selectivities:
                sat = satisficing(med_len, med_thr, selectivity=b)
                t1 = time.perf_counter()
                res = solve_assignment(sat, epsilon=epsilon)
                per_b[str(b)] = {"space": res.satisficing_space, "nodes": res.nodes_visited,
                                 "search_s": time.perf_counter() - t1,
                                 "sizes": [len(s) for s in sat.sets],
                                 "lowered": int(np.sum(sat.selectivity_used < b))}
            out[str(p)] = {"plan_s": plan_s, "per_b": per_b}
        trials.append(out)
    return trials


def aggregate(trials: list[dict[str, Any]], threat_counts: list[int], selectivities: list[float],
              n_vehicles: int, n_targets: int) -> dict[str, Any]:
    exhaustive = float(n_targets**n_vehicles)
    settings = {}
    for p in threat_counts:
        for b in selectivities:
            rows = [t[str(p)]["per_b"][str(b)] for t in trials]
            space = np.array([r["space"] for r in rows], dtype=float)
            nodes = np.array([r["nodes"] for r in rows], dtype=float)
            stats = summary(space)
            median_idx = int(np.argsort(space)[len(space) // 2])
            entry = {
                "threats": p,
                "selectivity": b,
                "space": stats,
                "share_above_10000": float(np.mean(space > BIG)),
                "exhaustive_over_mean": exhaustive / stats["mean"],
                "nodes": summary(nodes),
                "space_over_nodes": summary(space / nodes),
                "space_over_nodes_at_median_trial": float(space[median_idx] / nodes[median_idx]),
                "search_s": summary(r["search_s"] for r in rows),
                "set_size_mean": float(np.mean([np.mean(r["sizes"]) for r in rows])),
                "lowered_share": float(np.mean([r["lowered"] for r in rows]) / n_vehicles),
            }
            entry["distance_to_paper"] = distance_to_paper(entry)
            settings[f"P={p},b={b}"] = entry
    ranking = sorted(settings, key=lambda s: settings[s]["distance_to_paper"])
    return {"settings": settings, "closest_to_paper": ranking,
            "plan_s": summary(t[str(p)]["plan_s"] for t in trials for p in threat_counts)}


def distance_to_paper(entry: dict[str, Any]) -> float:
    """Mean |log(ours / paper)| over median, mean, std, max and the share above 10 000."""
    ours = [entry["space"]["median"], entry["space"]["mean"], entry["space"]["std"],
            entry["space"]["max"], entry["share_above_10000"]]
    paper = [PAPER["median"], PAPER["mean"], PAPER["std"], PAPER["max"],
             PAPER["share_above_10000"]]
    return float(np.mean([abs(math.log(max(o, 1e-6 * q) / q))
                          for o, q in zip(ours, paper, strict=True)]))


def plot(result: dict[str, Any], trials: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result["config"]
    ps, bs = cfg["threat_counts"], cfg["selectivities"]
    fig, axes = plt.subplots(len(ps), len(bs), figsize=(3.2 * len(bs), 2.4 * len(ps)),
                             sharex=True, squeeze=False)
    edges = np.linspace(0, math.log10(cfg["n_targets"] ** cfg["n_vehicles"]), 31)
    for r, p in enumerate(ps):
        for c, b in enumerate(bs):
            ax = axes[r][c]
            space = [t[str(p)]["per_b"][str(b)]["space"] for t in trials]
            ax.hist(np.log10(space), bins=edges, color="tab:blue", alpha=0.8)
            ent = result["settings"][f"P={p},b={b}"]
            ax.axvline(math.log10(PAPER["median"]), color="k", ls="--", lw=1)
            ax.axvline(math.log10(ent["space"]["median"]), color="tab:red", lw=1)
            ax.set_title(f"P={p}, b={b}: med {ent['space']['median']:.0f}, "
                         f">1e4 {100 * ent['share_above_10000']:.1f}%", fontsize=8)
            if r == len(ps) - 1:
                ax.set_xlabel("log10 prod |S_Vi|")
    fig.suptitle(f"Satisficing space over {cfg['trials']} trials ({cfg['n_vehicles']} vehicles, "
                 f"{cfg['n_targets']} targets); red: our median, dashed: paper's 2400", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("out/assign"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--threats", type=int, nargs="+", default=[10, 30, 60, 100])
    ap.add_argument("--selectivity", type=float, nargs="+", default=[1.0, 1.5, 2.0, 2.5])
    ap.add_argument("--vehicles", type=int, default=6)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--epsilon", type=float, default=DEFAULT_EPSILON)
    ap.add_argument("--k", type=int, default=K_PATHS)
    ap.add_argument("--from-medians", type=Path,
                    help="re-run only the assignment on a saved assign_complexity_medians.npz")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.from_medians:
        return main_from_medians(args)
    fn = partial(run_trial, threat_counts=args.threats, selectivities=args.selectivity,
                 n_vehicles=args.vehicles, n_targets=args.targets, epsilon=args.epsilon,
                 k=args.k)
    t0 = time.perf_counter()
    trials = parallel_map(fn, trial_rngs(args.seed, args.trials), jobs=args.jobs,
                          label="complexity trials")
    medians = {f"P{p}": np.stack([t[str(p)].pop("medians") for t in trials])
               for p in args.threats}
    np.savez_compressed(args.out / "assign_complexity_medians.npz", **medians)
    result = aggregate(trials, args.threats, args.selectivity, args.vehicles, args.targets)
    result["config"] = {"trials": args.trials, "seed": args.seed, "threat_counts": args.threats,
                        "selectivities": args.selectivity, "n_vehicles": args.vehicles,
                        "n_targets": args.targets, "epsilon": args.epsilon, "k": args.k,
                        "alpha_m4": ALPHA_M4, "kappa": KAPPA, "world_m": 100_000.0,
                        "border_band_m": 20_000.0, "elapsed_s": time.perf_counter() - t0}
    result["paper"] = PAPER
    (args.out / "assign_complexity.json").write_text(json.dumps(jsonable(result), indent=1))
    plot(result, trials, args.out / "assign_complexity.png")
    print_table(result)
    return 0


def main_from_medians(args: argparse.Namespace) -> int:
    with np.load(args.from_medians) as f:
        medians = {key: f[key] for key in f.files}
    args.threats = [p for p in args.threats if f"P{p}" in medians]
    t0 = time.perf_counter()
    trials = rerun_assignment(medians, threat_counts=args.threats,
                              selectivities=args.selectivity, epsilon=args.epsilon)
    n_vehicles, n_targets = medians[f"P{args.threats[0]}"].shape[2:]
    result = aggregate(trials, args.threats, args.selectivity, n_vehicles, n_targets)
    result["config"] = {"trials": len(trials), "from_medians": str(args.from_medians),
                        "threat_counts": args.threats, "selectivities": args.selectivity,
                        "n_vehicles": n_vehicles, "n_targets": n_targets,
                        "epsilon": args.epsilon, "elapsed_s": time.perf_counter() - t0}
    result["paper"] = PAPER
    (args.out / "assign_complexity.json").write_text(json.dumps(jsonable(result), indent=1))
    plot(result, trials, args.out / "assign_complexity.png")
    print_table(result)
    return 0


def print_table(result: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="prod |S_Vi| (paper: median 2400, mean 4437, std 7214, max 122472, "
                        "9.3 % > 1e4, ratio 417)")
    for col in ("setting", "median", "mean", "std", "max", "> 1e4", "N^M/mean", "nodes med",
                "nodes max", "space/nodes @med", "dist"):
        table.add_column(col, justify="right")
    for name in result["closest_to_paper"]:
        e = result["settings"][name]
        table.add_row(name, f"{e['space']['median']:.0f}", f"{e['space']['mean']:.0f}",
                      f"{e['space']['std']:.0f}", f"{e['space']['max']:.0f}",
                      f"{100 * e['share_above_10000']:.1f}%", f"{e['exhaustive_over_mean']:.0f}",
                      f"{e['nodes']['median']:.0f}", f"{e['nodes']['max']:.0f}",
                      f"{e['space_over_nodes_at_median_trial']:.0f}",
                      f"{e['distance_to_paper']:.2f}")
    Console(width=160).print(table)


if __name__ == "__main__":
    raise SystemExit(main())
