"""PNG of a flown mission: threats, pop-ups, targets with their radar circles, every vehicle's
flown track and its crossings of the radar boundaries (the paper's Figs. 14-18 in one picture).

    python tools/plot_run.py out/case_study --out docs/case_study_run.png

``DIR`` is the folder a ``companion run`` or ``companion fly --out DIR`` wrote (it reads
``DIR/vehicles/<uav>.json``); the mission file is taken from ``--mission`` or, for
``companion run`` folders, from ``DIR/report.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.mission import load_mission  # noqa: E402

__all__ = ["main", "plot_run"]


def plot_run(run_dir: Path, mission_path: Path, out: Path) -> None:
    mission = load_mission(mission_path)
    reports = [
        json.loads(p.read_text())
        for p in sorted((run_dir / "vehicles").glob("*.json"))
        if not p.name.endswith(".status.json")
    ]
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    r = mission.mission.region_m
    ax.add_patch(
        plt.Rectangle(
            (r.east_min / 1e3, r.north_min / 1e3),
            (r.east_max - r.east_min) / 1e3,
            (r.north_max - r.north_min) / 1e3,
            fill=False,
            lw=0.8,
            color="0.4",
        )
    )
    thr = mission.threats_m() / 1e3
    if len(thr):
        ax.plot(thr[:, 0], thr[:, 1], "k.", ms=5, label="known threats")
    for p in mission.popup_threats:
        e, n = p.position_m
        ax.plot(e / 1e3, n / 1e3, "rx", ms=8, mew=2)
        ax.add_patch(
            plt.Circle(
                (e / 1e3, n / 1e3), p.detect_radius_m / 1e3, fill=False, ls=":", color="r", lw=0.8
            )
        )
    for t in mission.targets:
        e, n = t.position_m
        ax.plot(e / 1e3, n / 1e3, "s", color="tab:green", ms=8)
        ax.add_patch(
            plt.Circle(
                (e / 1e3, n / 1e3), t.radar_radius_m / 1e3, fill=False, color="tab:green", lw=1.0
            )
        )
        ax.annotate(t.id, (e / 1e3, n / 1e3), xytext=(6, 6), textcoords="offset points")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, rep in enumerate(reports):
        tr = rep["track"]
        e, n = np.asarray(tr["east_m"]) / 1e3, np.asarray(tr["north_m"]) / 1e3
        c = colours[i % len(colours)]
        ax.plot(e, n, "-", color=c, lw=1.2, label=rep["uav"])
        if len(e):
            ax.plot(e[0], n[0], "^", color=c, ms=8)
        t = np.asarray(tr["t_s"])
        for _target, t_arr in rep.get("arrivals_s", {}).items():
            if len(t):
                j = int(np.clip(np.searchsorted(t, t_arr), 0, len(t) - 1))
                ax.plot(e[j], n[j], "o", color=c, ms=5, mfc="white")
    ax.set_aspect("equal")
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    ax.set_title(f"{mission.name}: flown tracks, radar-boundary crossings (o)")
    ax.legend(loc="lower right", fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--mission", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    mission = args.mission
    if mission is None:
        report = json.loads((args.run_dir / "report.json").read_text())
        if not report.get("mission_file"):
            ap.error(f"{args.run_dir / 'report.json'}: no mission_file; pass --mission")
        mission = Path(report["mission_file"])
    plot_run(args.run_dir, mission, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
