"""Fly missions on real ArduPlane SITLs N times and report the paper's figures (issue 13.4).

    python tools/bench_arduplane.py --arduplane PATH/arduplane --mission small_plane --runs 5
    python tools/bench_arduplane.py --arduplane PATH/arduplane --mission popup --runs 5
    python tools/bench_arduplane.py --arduplane PATH/arduplane --mission random --uavs 3 \\
        --runs 5 --wind-mps 5 --out out/bench_arduplane

Each run is one ``companion run MISSION --arduplane PATH --speedup S`` (one at a time: the
SITLs of a team need the host's cores). ``--mission small_plane`` flies
``missions/small_plane.toml`` (home 412 m from a threat: the take-off heading is turned
clear of its keep-out), ``small_plane_home`` ``missions/small_plane_home.toml``, ``popup``
``missions/small_plane_popup.toml`` (two pop-ups), each with ``--uavs`` 2 or 3 vehicles (a
third added); ``--mission random``
writes a random small world per run (seed = run index + ``--seed``): home at CMAC, one
target 2.8-3.5 km east, six threats between (each at least 680 m from the target,
so its radar boundary lies clear of their keep-outs), ``--uavs`` planes taking off at home.
``--wind-mps W`` adds a defaults overlay (``SIM_WIND_SPD W``, ``SIM_WIND_DIR`` 180 + 40 per
run) after the stock ``plane.parm``. The binary is only a path: nothing here builds it.

Per run (one JSON line, and ``OUT/summary.json``): exit code, targets visited, members
crossed, spread, every ``|arrival - TOT*|``, the clocks' largest disagreement, and the
cross-track error p95 / max per vehicle (distance of each telemetry sample to the polyline
of the reference the companion flew, from the report's tracks), each vehicle's smallest
lethal margin (m from the nearest threat's lethal circle, pop-ups included; < 0: inside),
and which pop-ups the sensor reported.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from companion.geometry import point_polyline_distance

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "missions" / "small_plane_home.toml"
MISSIONS = {"small_plane": ROOT / "missions" / "small_plane.toml", "small_plane_home": SMALL,
            "popup": ROOT / "missions" / "small_plane_popup.toml"}

__all__ = ["cross_track_m", "main", "random_small_mission", "run_figures"]


def random_small_mission(seed: int, uavs: int) -> str:
    """A small_plane_home-like world as TOML: one target, six threats clear of home."""
    rng = np.random.default_rng(seed)
    target = np.array([rng.uniform(2800.0, 3500.0), rng.uniform(-1000.0, 1000.0)])
    threats: list[np.ndarray] = []
    while len(threats) < 6:
        p = np.array([rng.uniform(700.0, 3000.0), rng.uniform(-1600.0, 1600.0)])
        # the radar boundary (250 m) clear of every keep-out (80 m lethal + 300 m margin)
        far = np.hypot(*p) > 600.0 and np.hypot(*(p - target)) > 680.0
        if far and all(np.hypot(*(p - q)) > 300.0 for q in threats):
            threats.append(p)
    raw = tomllib.loads(SMALL.read_text())
    lines = [
        "[mission]",
        f'name = "random_small_{seed}"',
        "home = { lat_deg = -35.363262, lon_deg = 149.165237, alt_m = 584.0 }",
        "region_m = { east_min = -200.0, east_max = 3800.0, north_min = -2000.0, "
        "north_max = 2000.0 }",
        "",
        "[planner]",
        "k = 10",
        "kappa = 0.25",
        "alpha = 1.6e11",
    ]
    base = raw["uav"][0]
    for i in range(uavs):
        lines += [
            "",
            "[[uav]]",
            f'id = "uav{i + 1}"',
            f"start_m = [200.0, {-100.0 + 100.0 * i:.1f}]",
            f"heading_deg = {80.0 + 10.0 * i:.1f}",
            f"altitude_m = {100.0 + 30.0 * i:.1f}",
            *(f"{k} = {base[k]}" for k in ("speed_min_mps", "speed_max_mps",
                                            "turn_rate_max_deg_s", "accel_max_mps2")),
        ]
    lines += ["", "[[target]]", 'id = "T1"',
              f"position_m = [{target[0]:.1f}, {target[1]:.1f}]", "radar_radius_m = 250.0"]
    for p in threats:
        lines += ["", "[[threat]]", f"position_m = [{p[0]:.1f}, {p[1]:.1f}]",
                  "lethal_radius_m = 80.0"]
    return "\n".join(lines) + "\n"


def cross_track_m(track: dict[str, list[float]]) -> np.ndarray:
    """Distance (m) of every telemetry sample with a reference to the reference polyline."""
    ref = np.column_stack([track["ref_east_m"], track["ref_north_m"]]).astype(float)
    pos = np.column_stack([track["east_m"], track["north_m"]]).astype(float)
    ok = np.all(np.isfinite(ref), axis=1)
    if ok.sum() < 2:
        return np.zeros(0)
    poly = ref[ok]
    return np.array([point_polyline_distance(p, poly) for p in pos[ok]])


def run_figures(out: Path, rc: int) -> dict[str, Any]:
    """The figures of one finished run in ``out`` (module docstring)."""
    report = json.loads((out / "report.json").read_text())
    figures: dict[str, Any] = {"rc": rc, "status": report["status"],
                               "reason": report.get("reason"),
                               "clock_max_disagreement_s":
                                   report.get("clock", {}).get("max_disagreement_s"),
                               "targets": {}, "cross_track": {},
                               "lethal_margin_m": {u: v.get("lethal_margin_m")
                                                   for u, v in report["vehicles"].items()},
                               "popups_detected": sorted(p for p, x in
                                                         report.get("popups", {}).items()
                                                         if x.get("detected"))}
    for tid, t in report["targets"].items():
        figures["targets"][tid] = {
            "visited": t.get("visited"),
            "members": t["members"],
            "crossed": sorted(t["arrivals_s"]),
            "missing": t.get("missing"),
            "spread_s": t["spread_s"],
            "abs_tot_error_s": {u: abs(e) for u, e in t["tot_error_s"].items()},
        }
    for path in sorted((out / "vehicles").glob("uav*[0-9].json")):
        xte = cross_track_m(json.loads(path.read_text())["track"])
        figures["cross_track"][path.stem] = (
            {"p95_m": float(np.percentile(xte, 95)), "max_m": float(xte.max())}
            if len(xte) else None
        )
    return figures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arduplane", type=Path, required=True, metavar="PATH")
    ap.add_argument("--mission", choices=(*MISSIONS, "random"), default="small_plane")
    ap.add_argument("--uavs", type=int, default=2)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--wind-mps", type=float, default=0.0)
    ap.add_argument("--defaults", type=Path, default=None, help="default: the stock plane.parm")
    ap.add_argument("--timeout-s", type=float, default=1200.0)
    ap.add_argument("--out", type=Path, default=Path("out/bench_arduplane"))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for run in range(args.runs):
        name = f"{args.mission}{args.uavs}_w{args.wind_mps:g}_{run}"
        mission = args.out / f"{name}.toml"
        if args.mission == "random":
            mission.write_text(random_small_mission(args.seed + run, args.uavs))
        else:
            raw = MISSIONS[args.mission].read_text()
            mission.write_text(raw if args.uavs == 2 else _first_uavs(raw, args.uavs))
        argv_run = [sys.executable, "-m", "companion.cli", "run", str(mission),
                    "--arduplane", str(args.arduplane), "--speedup", format(args.speedup, "g"),
                    "--out", str(args.out / name), "--timeout-s", format(args.timeout_s, "g")]
        defaults = [args.defaults] if args.defaults is not None else []
        if args.wind_mps:
            from companion.run.arduplane import default_defaults

            stock = args.defaults or default_defaults(args.arduplane)
            overlay = args.out / f"{name}.wind.parm"
            overlay.write_text(f"SIM_WIND_SPD {args.wind_mps:g}\n"
                               f"SIM_WIND_DIR {(180 + 40 * run) % 360}\n")
            defaults = [p for p in (stock, overlay) if p is not None]
        for d in defaults:
            argv_run += ["--arduplane-defaults", str(d)]
        done = subprocess.run(argv_run, cwd=ROOT, capture_output=True, text=True, check=False)
        figures = {"run": name, **run_figures(args.out / name, done.returncode)}
        print(json.dumps(figures), flush=True)
        results.append(figures)
    (args.out / "summary.json").write_text(json.dumps(results, indent=1))
    return 0


def _first_uavs(raw: str, n: int) -> str:
    """A two-plane mission with a third vehicle (``n`` 3) taking off at home too."""
    if n != 3:
        raise SystemExit(f"--mission small_plane, small_plane_home and popup fly 2 or 3 "
                         f"vehicles, not {n}")
    uav3 = ('\n[[uav]]\nid = "uav3"\nstart_m = [200.0, 0.0]\nheading_deg = 90.0\n'
            "altitude_m = 160.0\nspeed_min_mps = 18.0\nspeed_max_mps = 28.0\n"
            "turn_rate_max_deg_s = 10.0\naccel_max_mps2 = 2.0\n")
    head, sep, tail = raw.partition("\n[[target]]")
    return head + uav3 + sep + tail


if __name__ == "__main__":
    raise SystemExit(main())
