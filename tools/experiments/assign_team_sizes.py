"""Team sizes chosen by the target manager (Beard et al. 2002, Fig. 6).

The paper: over 1000 random trials (10 targets, 6 vehicles, the complexity study's world),
"the algorithm tends to select teams with between two and four agents per team, and tends to
avoid teams of one and teams greater than four". Each trial here: vehicles in the 20 km border
band of a 100 km world, targets and ``--threats`` threats uniform, companion.planner's k-best
paths, eq. (5)-(6) with ``--selectivity``, G* by the exact search; every target with vehicles
is one team.

Writes ``DIR/assign_team_sizes.json`` (teams of each size, share of vehicles in them, the
configurations) and ``DIR/assign_team_sizes.png`` (bar chart of team-size frequency).
Run: ``.venv/bin/python tools/experiments/assign_team_sizes.py --trials 1000 --out out/assign``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from assign_common import (  # noqa: E402
    K_PATHS,
    jsonable,
    parallel_map,
    random_world,
    trial_rngs,
    world_medians,
)

from companion.assign import DEFAULT_EPSILON, satisficing, solve_assignment  # noqa: E402


def run_trial(seq: np.random.SeedSequence, *, n_threats: int, selectivity: float,
              n_vehicles: int, n_targets: int, epsilon: float, k: int) -> list[int]:
    """Team sizes of G* in one trial, largest first."""
    rng = np.random.default_rng(seq)
    world = random_world(rng, n_vehicles, n_targets)
    threats = rng.uniform(0.0, world.size_m, size=(n_threats, 2))
    med_len, med_thr = world_medians(world, threats, k=k)
    sat = satisficing(med_len, med_thr, selectivity=selectivity)
    res = solve_assignment(sat, epsilon=epsilon)
    counts = Counter(t for t in res.assignment if t is not None)
    return sorted(counts.values(), reverse=True)


def aggregate(trials: list[list[int]], n_vehicles: int) -> dict[str, Any]:
    teams = Counter(m for sizes in trials for m in sizes)
    total_teams = sum(teams.values())
    vehicles = {m: m * c for m, c in teams.items()}
    total_vehicles = sum(vehicles.values())
    configs = Counter(tuple(s) for s in trials)
    return {
        "teams_of_size": {m: teams.get(m, 0) for m in range(1, n_vehicles + 1)},
        "team_share": {m: teams.get(m, 0) / total_teams for m in range(1, n_vehicles + 1)},
        "vehicle_share": {m: vehicles.get(m, 0) / total_vehicles
                          for m in range(1, n_vehicles + 1)},
        "share_teams_2_to_4": sum(teams.get(m, 0) for m in (2, 3, 4)) / total_teams,
        "mean_team_size": total_vehicles / total_teams,
        "configurations": {str(c): n for c, n in configs.most_common()},
    }


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result["config"]
    sizes = list(result["teams_of_size"])
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    ax.bar([str(m) for m in sizes], [result["teams_of_size"][m] for m in sizes],
           color="tab:blue")
    ax.set_xlabel("team size (vehicles on one target)")
    ax.set_ylabel("number of teams")
    ax.set_title(f"Chosen team sizes over {cfg['trials']} trials ({cfg['n_vehicles']} vehicles, "
                 f"{cfg['n_targets']} targets, {cfg['threats']} threats, b={cfg['selectivity']})",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=6)
    ap.add_argument("--out", type=Path, default=Path("out/assign"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--threats", type=int, default=30)
    ap.add_argument("--selectivity", type=float, default=1.0)
    ap.add_argument("--vehicles", type=int, default=6)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--epsilon", type=float, default=DEFAULT_EPSILON)
    ap.add_argument("--k", type=int, default=K_PATHS)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    fn = partial(run_trial, n_threats=args.threats, selectivity=args.selectivity,
                 n_vehicles=args.vehicles, n_targets=args.targets, epsilon=args.epsilon,
                 k=args.k)
    t0 = time.perf_counter()
    trials = parallel_map(fn, trial_rngs(args.seed, args.trials), jobs=args.jobs,
                          label="team-size trials")
    result = aggregate(trials, args.vehicles)
    result["config"] = {"trials": args.trials, "seed": args.seed, "threats": args.threats,
                        "selectivity": args.selectivity, "n_vehicles": args.vehicles,
                        "n_targets": args.targets, "epsilon": args.epsilon, "k": args.k,
                        "elapsed_s": time.perf_counter() - t0}
    stem = args.out / "assign_team_sizes"
    stem.with_suffix(".json").write_text(json.dumps(jsonable(result), indent=1))
    plot(result, stem.with_suffix(".png"))
    shares = ", ".join(f"{m}: {100 * s:.1f}%" for m, s in result["team_share"].items())
    print(f"teams by size ({sum(result['teams_of_size'].values())} teams): {shares}; "
          f"2-4: {100 * result['share_teams_2_to_4']:.1f}%, mean {result['mean_team_size']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
