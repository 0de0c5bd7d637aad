"""``companion plan MISSION.toml [--json OUT] [--samples DT]``: plan a mission offline.

Prints a readable summary (assignment, teams and TOTs, trajectories) and, with ``--json``,
writes the whole plan. The JSON keys are a stable contract::

    {"mission": name,
     "planner": {"k", "kappa", "alpha", "graph": {"nodes", "edges"}, "elapsed_s"},
     "candidates": {UAV: {TARGET: [{"waypoints_m", "length_m", "threat_cost", "cost"}, ...]}},
     "assignment": {UAV: TARGET | null}, "value",
     "search": {"exhaustive_space", "satisficing_space", "nodes_visited", "elapsed_s"},
     "vehicles": {UAV: {"satisficing": [TARGET, ...], "selectivity", "mu_a": {T: x},
                        "mu_r": {T: x}, "trajectory": {"length_m", "path_length_m",
                        "duration_s", "max_turn_rate_deg_s", "max_deviation_m", ...}}},
     "teams": {TARGET: {"members", "tot_s", "k_used", "members_detail": {UAV: {"candidate",
               "speed_mps", "length_m", "extension_m", "orbits"}}, "coordination": {UAV:
               [[tot_lo_s, tot_hi_s, cost_at_lo, cost_at_hi], ...]}, "failure"}},
     "unreachable": {TARGET: [{"uav", "reason", "threat"}, ...]},
     "failed_teams": {TARGET: {"members", "failure", "left_out"}}}

``unreachable`` names the targets no vehicle can reach, each with every vehicle's reason and
the id of the threat whose keep-out blocks it (null when none does); ``failed_teams`` the
teams that found no common TOT within ``intercept.max_delay_s`` (or had no flyable
candidate) and were re-assigned without the members ``left_out``.

Stages 2 and 4 (G*, TOT*) compute on the tables and team messages as the team's radio carries
them (``companion.epoch.wire``), as the vehicles do, so a team's negotiated plan equals this
one (the full-precision numbers give TOT*s within a millisecond of these).

Candidates run from the vehicle's start to the target's centre; TOTs, team lengths and
trajectories are measured to the target's radar boundary. The file is written atomically
(temporary file, then rename): a failed plan leaves no file behind.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from companion.epoch.pipeline import plan_epoch
from companion.epoch.plan import EpochInput, MissionPlan, VehicleStart, initial_starts
from companion.epoch.wire import RadioForms
from companion.files import write_json_atomic
from companion.geometry import compass_deg_to_heading_rad
from companion.mission import Mission, MissionError, load_mission

__all__ = ["plan_to_json", "register", "run"]


def register(sub: Any) -> None:
    p = sub.add_parser("plan", help="plan a mission offline and print / write the plan")
    p.add_argument("mission", type=Path, help="mission TOML file")
    p.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the plan here")
    p.add_argument(
        "--samples",
        type=float,
        default=None,
        metavar="DT",
        help="add each trajectory sampled every DT seconds to the JSON",
    )
    p.add_argument(
        "--starts",
        type=Path,
        default=None,
        metavar="FILE",
        help='plan from these states instead of the mission\'s: JSON {UAV: {"position_m": '
        '[e, n], "heading_deg": compass, "speed_mps": optional}}; vehicles not listed are '
        "left out; with a speed, the trajectory ramps from it to the agreed one",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.samples is not None and not (args.samples > 0 and math.isfinite(args.samples)):
        raise SystemExit(f"companion plan: error: --samples must be > 0 (got {args.samples})")
    mission = load_mission(args.mission)
    starts = initial_starts(mission) if args.starts is None else load_starts(args.starts, mission)
    t = time.perf_counter()
    plan = plan_epoch(
        EpochInput(
            mission,
            mission.threats_m(),
            starts,
            tuple(t.id for t in mission.targets),
            lethal_radius_m=mission.lethal_radii_m(),
            threat_ids=tuple(mission.threat_ids()),
        ),
        radio=RadioForms(mission),  # what a team computes from what its radio carries
    )
    elapsed = time.perf_counter() - t
    doc = plan_to_json(mission, plan, elapsed_s=elapsed, samples_dt_s=args.samples)
    print_summary(Console(), doc)
    if args.json is not None:
        write_json_atomic(args.json, doc, indent=1, allow_nan=False)
    return 0


def load_starts(path: Path, mission: Mission) -> dict[str, VehicleStart]:
    """Vehicle states from a ``--starts`` JSON file (errors name the file, key and value)."""
    source = str(path)
    try:
        raw = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MissionError(source, "", None, f"cannot read starts: {exc}") from None
    if not isinstance(raw, dict):
        raise MissionError(source, "(top level)", raw, "expected an object {UAV: state}")
    ids = {u.id for u in mission.uavs}
    starts: dict[str, VehicleStart] = {}
    for uav, st in raw.items():
        if uav not in ids:
            raise MissionError(source, uav, st, f"no such [[uav]] in {mission.name}")
        try:
            e, n = (float(x) for x in st["position_m"])
            hdg = float(st["heading_deg"])
            speed = None if st.get("speed_mps") is None else float(st["speed_mps"])
            wind = float(st.get("wind_reserve_mps") or 0.0)
            k = float(st.get("tas_per_eas") or 1.0)
            we, wn = (float(x) for x in (st.get("wind_en_mps") or (0.0, 0.0)))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise MissionError(
                source, uav, st, f"needs position_m [e, n] and heading_deg ({exc})"
            ) from None
        if not all(math.isfinite(x)
                   for x in (e, n, hdg, wind, k, we, wn, 1.0 if speed is None else speed)):
            raise MissionError(source, uav, st, "values must be finite")
        if speed is not None and speed <= 0.0:
            raise MissionError(source, f"{uav}.speed_mps", speed, "must be > 0")
        if wind < 0.0:
            raise MissionError(source, f"{uav}.wind_reserve_mps", wind, "must be >= 0")
        if k <= 0.0:
            raise MissionError(source, f"{uav}.tas_per_eas", k, "must be > 0")
        starts[uav] = VehicleStart((e, n), compass_deg_to_heading_rad(hdg), speed, wind, k,
                                    (we, wn))
    return starts


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def plan_to_json(
    mission: Mission,
    plan: MissionPlan,
    *,
    elapsed_s: float,
    samples_dt_s: float | None = None,
) -> dict[str, Any]:
    """The plan as the JSON document described in the module docstring."""
    uav_ids = list(plan.candidates)
    target_ids = [t.id for t in mission.targets if any(t.id in plan.candidates[u] for u in uav_ids)]
    res = plan.assignment
    vehicles: dict[str, Any] = {}
    for i, u in enumerate(uav_ids):
        sat = plan.satisficing
        entry: dict[str, Any] = {
            "satisficing": [target_ids[j] for j in sat.sets[i]],
            "selectivity": float(sat.selectivity_used[i]),
            "mu_a": {t: _f(sat.mu_a[i, j]) for j, t in enumerate(target_ids)},
            "mu_r": {t: _f(sat.mu_r[i, j]) for j, t in enumerate(target_ids)},
        }
        traj = plan.trajectories.get(u)
        if traj is not None:
            entry["trajectory"] = _trajectory_json(traj, samples_dt_s)
        vehicles[u] = entry
    teams: dict[str, Any] = {}
    for tid, team in plan.teams.items():
        detail: dict[str, Any] = {}
        if team.tot is not None:
            for m in team.members:
                c = team.tot.choices[m]
                detail[m] = {
                    "candidate": int(c.candidate),
                    "speed_mps": float(c.speed_mps),
                    "length_m": float(c.length_m),
                    "extension_m": float(c.extension_m),
                    "orbits": int(c.orbits),
                }
        teams[tid] = {
            "members": list(team.members),
            "tot_s": float(team.tot.tot_s) if team.tot is not None else None,
            "k_used": int(team.k_used),
            "members_detail": detail,
            "coordination": {
                m: [[float(v) for v in seg] for seg in cf.segments]
                for m, cf in team.functions.items()
            },
            "failure": team.failure,
        }
    return {
        "mission": mission.name,
        "planner": {
            "k": mission.planner.k,
            "kappa": mission.planner.kappa,
            "alpha": mission.planner.alpha,
            "graph": {"nodes": int(plan.graph.n_nodes), "edges": int(plan.graph.n_edges)},
            "elapsed_s": plan.timings_s.get("graph_s", 0.0) + plan.timings_s.get("k_best_s", 0.0),
        },
        "candidates": {
            u: {
                t: [
                    {
                        "waypoints_m": np.asarray(p.waypoints_m, dtype=float).tolist(),
                        "length_m": float(p.length_m),
                        "threat_cost": float(p.threat_cost),
                        "cost": float(p.cost),
                    }
                    for p in paths
                ]
                for t, paths in per_target.items()
            }
            for u, per_target in plan.candidates.items()
        },
        "assignment": dict(plan.assigned),
        "value": float(res.value),
        "search": {
            "exhaustive_space": int(res.exhaustive_space),
            "satisficing_space": int(res.satisficing_space),
            "nodes_visited": int(res.nodes_visited),
            "elapsed_s": plan.timings_s.get("assign_s", 0.0),
        },
        "vehicles": vehicles,
        "teams": teams,
        "unreachable": {t: [dict(r) for r in rs] for t, rs in plan.unreachable.items()},
        "failed_teams": {
            t: {"members": list(f.members), "failure": f.failure, "left_out": list(f.blocking)}
            for t, f in plan.failed_teams.items()
        },
        "timings_s": {**plan.timings_s, "total_s": elapsed_s},
    }


def _trajectory_json(traj: Any, samples_dt_s: float | None) -> dict[str, Any]:
    out: dict[str, Any] = {
        "length_m": float(traj.length_m),
        "path_length_m": float(traj.path_length_m),
        "duration_s": float(traj.duration_s),
        "speed_mps": float(traj.length_m / traj.duration_s) if traj.duration_s > 0 else 0.0,
        "max_turn_rate_deg_s": math.degrees(float(traj.max_turn_rate_rad_s)),
        "max_deviation_m": float(traj.max_deviation_m),
        "length_error_m": float(traj.length_m - traj.path_length_m),
    }
    if samples_dt_s is not None:
        arrays = traj.sample_array(samples_dt_s)
        out["samples"] = {
            key: np.asarray(arrays[key], dtype=float).tolist()
            for key in ("t_s", "east_m", "north_m", "heading_rad", "speed_mps", "turn_rate_rad_s")
        }
    return out


def print_summary(console: Console, doc: dict[str, Any]) -> None:
    p = doc["planner"]
    console.print(
        f"[bold]{doc['mission']}[/]: graph {p['graph']['nodes']} nodes / "
        f"{p['graph']['edges']} edges, k = {p['k']}, candidates in {p['elapsed_s'] * 1e3:.1f} ms; "
        f"assignment V = {doc['value']:.4f} "
        f"({doc['search']['nodes_visited']} nodes of {doc['search']['satisficing_space']} "
        f"satisficing, {doc['search']['exhaustive_space']} exhaustive)"
    )
    table = Table("target", "team", "TOT (s)", "k", "speeds (m/s)", "orbits", "note")
    for tid, team in doc["teams"].items():
        d = team["members_detail"]
        table.add_row(
            tid,
            ", ".join(team["members"]),
            f"{team['tot_s']:.1f}" if team["tot_s"] is not None else "-",
            str(team["k_used"]),
            ", ".join(f"{d[m]['speed_mps']:.1f}" for m in team["members"] if m in d),
            ", ".join(str(d[m]["orbits"]) for m in team["members"] if m in d),
            team["failure"] or "",
        )
    console.print(table)
    vt = Table(
        "vehicle", "target", "satisficing", "traj length (m)", "path (m)", "max turn (deg/s)"
    )
    for u, v in doc["vehicles"].items():
        tr = v.get("trajectory")
        vt.add_row(
            u,
            str(doc["assignment"].get(u)),
            " ".join(v["satisficing"]),
            f"{tr['length_m']:.1f}" if tr else "-",
            f"{tr['path_length_m']:.1f}" if tr else "-",
            f"{tr['max_turn_rate_deg_s']:.2f}" if tr else "-",
        )
    console.print(vt)
    for tid, f in doc.get("failed_teams", {}).items():
        console.print(
            f"[yellow]team {tid} {f['members']} failed[/] ({f['failure']}); re-assigned "
            f"without {f['left_out']}"
        )
    for tid, reasons in doc.get("unreachable", {}).items():
        console.print(f"[red]{tid} is unreachable[/]:")
        for r in reasons:
            threat = f" [threat {r['threat']}]" if r["threat"] else ""
            console.print(f"  {r['uav']}: {r['reason']}{threat}")
