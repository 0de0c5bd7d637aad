"""Fig. 8 of Beard et al. 2002: the coordination functions of a two-vehicle team, TOT* marked.

A fixed layout (:data:`LAYOUT`: a 50 km world, two UAVs about 20 km from one target with a
2 km radar radius, 36 threats drawn once from ``--seed``; speeds 100-150 m/s, kappa 0.25).
The candidates are ``companion.planner``'s k-best paths, cut at the radar boundary. Each
candidate is a segment in (TOT, cost); the coordination function is their lower envelope;
TOT* minimises the sum over the intersection of the feasible sets.

Writes ``--out`` (PNG: the map with the candidates and the chosen paths, and the functions) and
the same name with ``.json`` (segments, envelopes, TOT*, choices).
Run: ``.venv/bin/python tools/experiments/intercept_fig8.py --out out/fig8.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from intercept_common import (  # noqa: E402
    KAPPA,
    PLANNER,
    SPEED_MAX_MPS,
    SPEED_MIN_MPS,
    SPEED_NOM_MPS,
    Candidates,
    Layout,
)

from companion.intercept import coordination_function, team_tot  # noqa: E402

LAYOUT = Layout(
    region_m=(-25000.0, 25000.0, -25000.0, 25000.0),
    starts_m={"uav1": (-12000.0, -4000.0), "uav2": (2000.0, -14000.0)},
    target_m=(10000.0, 6000.0),
    radar_radius_m=2000.0,
)
N_THREATS = 36


def compute(seed: int, k: int) -> dict[str, Any]:
    """Candidates, coordination functions and TOT* of the fixed two-vehicle team."""
    threats = LAYOUT.random_threats(np.random.default_rng(seed), N_THREATS)
    cands = Candidates(LAYOUT, threats)
    functions = {}
    members: dict[str, Any] = {}
    for uav in LAYOUT.starts_m:
        lengths, threat_costs = cands(uav, k)
        functions[uav] = coordination_function(
            lengths,
            threat_costs,
            speed_min_mps=SPEED_MIN_MPS,
            speed_max_mps=SPEED_MAX_MPS,
            speed_nom_mps=SPEED_NOM_MPS,
            kappa=KAPPA,
        )
        members[uav] = {
            "lengths_m": lengths.tolist(),
            "threat_costs": threat_costs.tolist(),
            "waypoints_m": [w.tolist() for w in cands.waypoints(uav, k)],
        }
    tot = team_tot(functions)
    for uav, f in functions.items():
        members[uav]["function"] = f.to_plain()
        members[uav]["choice"] = {
            "candidate": tot.choices[uav].candidate,
            "speed_mps": tot.choices[uav].speed_mps,
            "cost": tot.choices[uav].cost,
        }
    return {
        "figure": "Beard et al. 2002, Fig. 8",
        "planner": PLANNER,
        "seed": seed,
        "k": k,
        "kappa": KAPPA,
        "speed_range_mps": [SPEED_MIN_MPS, SPEED_MAX_MPS],
        "speed_nom_mps": SPEED_NOM_MPS,
        "threats_m": threats.tolist(),
        "target_m": LAYOUT.target_m,
        "radar_radius_m": LAYOUT.radar_radius_m,
        "starts_m": LAYOUT.starts_m,
        "tot_s": tot.tot_s,
        "total_cost": tot.total_cost,
        "members": members,
    }


def plot(result: dict[str, Any], out_png: Path) -> None:
    """Map (left) and coordination functions with their sum and TOT* (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from companion.intercept import CoordinationFunction

    fig, (ax_map, ax_cf) = plt.subplots(1, 2, figsize=(13, 5.5))
    thr = np.asarray(result["threats_m"]) / 1e3
    ax_map.plot(thr[:, 0], thr[:, 1], "k.", ms=5, label="threats")
    tgt = np.asarray(result["target_m"]) / 1e3
    ax_map.add_patch(plt.Circle(tuple(tgt), result["radar_radius_m"] / 1e3, fill=False, ls=":"))
    ax_map.plot(*tgt, "ks", label="target")
    fs = {}
    tot = result["tot_s"]
    lo_all, hi_all = [], []
    for (uav, m), color in zip(result["members"].items(), ("tab:blue", "tab:red"), strict=False):
        chosen = m["choice"]["candidate"]
        for i, w in enumerate(m["waypoints_m"]):
            w = np.asarray(w) / 1e3
            ax_map.plot(w[:, 0], w[:, 1], color=color, lw=2.2 if i == chosen else 0.5,
                        alpha=1.0 if i == chosen else 0.35)  # fmt: skip
        ax_map.plot(*np.asarray(result["starts_m"][uav]) / 1e3, "^", color=color, ms=9, label=uav)
        for L, J in zip(m["lengths_m"], m["threat_costs"], strict=True):
            t = np.array([L / result["speed_range_mps"][1], L / result["speed_range_mps"][0]])
            c = KAPPA * L + (1 - KAPPA) * J * result["speed_nom_mps"] * t / L
            ax_cf.plot(t, c / 1e3, color=color, lw=0.7, alpha=0.45)
        f = CoordinationFunction.from_plain(m["function"])
        fs[uav] = f
        for lo, hi, c_lo, c_hi in f.segments:
            ax_cf.plot([lo, hi], [c_lo / 1e3, c_hi / 1e3], color=color, lw=2.5)
        ax_cf.plot([], [], color=color, lw=2.5, label=f"{uav} coordination function")
        lo_all.append(min(s[0] for s in f.segments))
        hi_all.append(max(s[1] for s in f.segments))
    grid = np.linspace(max(lo_all), min(hi_all), 2000)
    total = sum((f.evaluate(grid) for f in fs.values()), np.zeros(grid.size))
    ax_cf.plot(grid, total / 1e3, "k-", lw=1.5, label="team sum")
    ax_cf.axvline(tot, color="k", ls="--", lw=1)
    ax_cf.annotate(f"TOT* = {tot:.1f} s", (tot, result["total_cost"] / 1e3),
                   xytext=(8, 8), textcoords="offset points")  # fmt: skip
    ax_cf.set(
        xlabel="TOT to the radar boundary (s)", ylabel="cost J / 1000 (eq. (3), unit of a length)"
    )
    ax_map.set(xlabel="east (km)", ylabel="north (km)", aspect="equal")
    ax_map.set_title(f"{len(thr)} threats, k = {result['k']} candidates per UAV")
    ax_cf.set_title("candidate segments (thin), envelopes (thick), sum (black)")
    for ax in (ax_map, ax_cf):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/intercept_fig8.png"))
    p.add_argument("--seed", type=int, default=8)
    p.add_argument("--k", type=int, default=10)
    a = p.parse_args(argv)
    result = compute(a.seed, a.k)
    out_json = a.out.with_suffix(".json")
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(result, indent=1))
    plot(result, a.out)
    choices = {u: m["choice"] for u, m in result["members"].items()}
    print(f"TOT* = {result['tot_s']:.1f} s, total cost {result['total_cost']:.0f}, {choices}")
    print(f"wrote {a.out} and {out_json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
