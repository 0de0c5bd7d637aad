"""Plot a waypoint path and its trajectories like the paper's Fig. 12/13 (PNG, matplotlib Agg).

Draws the waypoint path, the kappa = 0 trajectory (Algorithm 2, through the waypoints), the
kappa = 1 trajectory (Algorithm 1, minimum time) and the length-matched one, with each
trajectory's length against the path's, and a zoom on one corner.

Usage::

    python tools/plot_trajectory.py --out trajectory.png [--waypoints "0,0;4000,0;..."]
        [--speed-mps 100] [--turn-rate-deg-s 10] [--initial-heading-deg H] [--zoom-corner 2]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from companion.trajectory import Trajectory, build_trajectory  # noqa: E402

__all__ = ["DEFAULT_WAYPOINTS_M", "main", "plot"]

# A made-up Voronoi-like path: gentle, right-angle and sharp (about 150 deg) corners.
DEFAULT_WAYPOINTS_M = "0,0;4000,600;5600,3800;2200,4600;3000,6800;7500,7200"


def _parse_waypoints(text: str) -> NDArray[np.float64]:
    return np.array([[float(v) for v in p.split(",")] for p in text.split(";")], dtype=float)


def plot(waypoints_m: NDArray[np.float64], *, speed_mps: float, turn_rate_rad_s: float,
         initial_heading_rad: float | None, zoom_corner: int, out: Path) -> dict[str, float]:
    """Write the figure to ``out``; return the lengths drawn (m)."""
    kw = {"speed_mps": speed_mps, "turn_rate_rad_s": turn_rate_rad_s,
          "initial_heading_rad": initial_heading_rad}
    trajs: dict[str, Trajectory] = {
        "kappa = 0 (Alg. 2, through)": build_trajectory(waypoints_m, mode="through", **kw),
        "kappa = 1 (Alg. 1, min time)": build_trajectory(waypoints_m, mode="min_time", **kw),
        "length matched": build_trajectory(waypoints_m, **kw),
    }
    styles = {"kappa = 0 (Alg. 2, through)": ("tab:orange", "-"),
              "kappa = 1 (Alg. 1, min time)": ("tab:green", "--"),
              "length matched": ("tab:blue", "-")}
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    path_len = next(iter(trajs.values())).path_length_m
    for ax in axes:
        ax.plot(waypoints_m[:, 0], waypoints_m[:, 1], "k:o", ms=4, lw=1,
                label=f"waypoint path ({path_len:.1f} m)")
        for name, tr in trajs.items():
            s = tr.sample_array(0.05 * tr.radius_m / speed_mps)
            color, ls = styles[name]
            ax.plot(s["east_m"], s["north_m"], color=color, ls=ls, lw=1.5,
                    label=f"{name}: {tr.length_m:.1f} m ({tr.length_error_m:+.2f})")
        ax.set_aspect("equal")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.grid(alpha=0.3)
    tr = trajs["length matched"]
    axes[0].set_title(f"V = {speed_mps:g} m/s, c = {math.degrees(turn_rate_rad_s):g} deg/s, "
                      f"R = {tr.radius_m:.0f} m")
    axes[0].legend(loc="best", fontsize=8)
    k = min(max(zoom_corner, 1), len(waypoints_m) - 2)
    cx, cy = waypoints_m[k]
    half = 3.5 * tr.radius_m
    axes[1].set_xlim(cx - half, cx + half)
    axes[1].set_ylim(cy - half, cy + half)
    corner = tr.corners[k - 1]
    axes[1].set_title(f"corner {k}: turn {math.degrees(corner.turn_angle_rad):.0f} deg, "
                      f"matched kappa = {corner.kappa:.3f}")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return {name: t.length_m for name, t in trajs.items()} | {"path": path_len}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="PNG to write")
    ap.add_argument("--waypoints", default=DEFAULT_WAYPOINTS_M,
                    help="'e,n;e,n;...' ENU metres (default: a made-up path)")
    ap.add_argument("--speed-mps", type=float, default=100.0)
    ap.add_argument("--turn-rate-deg-s", type=float, default=15.0)
    ap.add_argument("--initial-heading-deg", type=float, default=None,
                    help="initial heading, ENU math degrees (0 = east, CCW)")
    ap.add_argument("--zoom-corner", type=int, default=3, help="waypoint index to zoom on")
    args = ap.parse_args(argv)
    h0 = None if args.initial_heading_deg is None else math.radians(args.initial_heading_deg)
    lengths = plot(_parse_waypoints(args.waypoints), speed_mps=args.speed_mps,
                   turn_rate_rad_s=math.radians(args.turn_rate_deg_s), initial_heading_rad=h0,
                   zoom_corner=args.zoom_corner, out=args.out)
    for name, length in lengths.items():
        print(f"{name:32s} {length:10.2f} m")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
