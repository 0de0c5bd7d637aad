"""Plot a mission's threat Voronoi graph and k-best paths (the paper's Fig. 3) to a PNG.

Threats (dots), the region, the Voronoi graph clipped to it, every UAV start and target (with
its radar circle), and the k best paths from one UAV to one target, best drawn boldest, with
their length, threat cost and cost in the legend.

Usage::

    python tools/plot_mission.py missions/case_study.toml --out fig3.png [--uav uav1]
        [--target t1] [--k 5]
    python tools/plot_mission.py --random-threats 36 --seed 3 --out fig3.png

Plotting lives here, outside the pure planner package.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from companion.planner import CandidatePath, build_threat_graph, k_best_paths  # noqa: E402

__all__ = ["Scene", "main", "plot_scene", "random_scene", "scene_from_mission"]


@dataclass(frozen=True)
class Scene:
    """What to draw: ENU metres; ``start``/``target`` index the chosen pair."""

    title: str
    region_m: tuple[float, float, float, float]
    threats_m: np.ndarray
    starts_m: dict[str, np.ndarray]
    targets_m: dict[str, tuple[np.ndarray, float]]  # id -> (position, radar radius)
    start: str
    target: str
    k: int
    alpha: float
    kappa: float


def scene_from_mission(path: Path, uav: str | None, target: str | None, k: int | None) -> Scene:
    """A scene from a mission TOML (the lead's ``companion.mission.load_mission``)."""
    from companion.mission import load_mission

    m = load_mission(path)
    starts = {u.id: np.asarray(u.start_m, dtype=float) for u in m.uavs}
    targets = {
        t.id: (np.asarray(t.position_m, dtype=float), float(t.radar_radius_m)) for t in m.targets
    }
    threats = np.array([t.position_m for t in m.threats], dtype=float).reshape(-1, 2)
    return Scene(
        title=m.mission.name,
        region_m=m.mission.region_m.as_tuple(),
        threats_m=threats,
        starts_m=starts,
        targets_m=targets,
        start=uav or next(iter(starts)),
        target=target or next(iter(targets)),
        k=k or m.planner.k,
        alpha=m.planner.alpha,
        kappa=m.planner.kappa,
    )


def random_scene(n_threats: int, seed: int, k: int | None) -> Scene:
    """A Fig. 3-like scene: random threats in a 60 km square, start SW, target NE."""
    rng = np.random.default_rng(seed)
    side = 60_000.0
    threats = rng.uniform(3_000.0, side - 3_000.0, (n_threats, 2))
    return Scene(
        title=f"{n_threats} random threats (seed {seed})",
        region_m=(0.0, side, 0.0, side),
        threats_m=threats,
        starts_m={"uav": np.array([2_000.0, 4_000.0])},
        targets_m={"target": (np.array([56_000.0, 54_000.0]), 3_000.0)},
        start="uav",
        target="target",
        k=k or 5,
        alpha=6.25e14,
        kappa=0.25,
    )


def plot_scene(scene: Scene, out: Path) -> list[CandidatePath]:
    """Draw the scene to ``out`` (PNG) and return the paths drawn."""
    graph = build_threat_graph(
        scene.threats_m, scene.region_m, alpha=scene.alpha, kappa=scene.kappa
    )
    start = scene.starts_m[scene.start]
    goal = scene.targets_m[scene.target][0]
    paths = k_best_paths(graph, start, goal, scene.k)
    e0, e1, n0, n1 = scene.region_m
    km = 1e-3
    fig, ax = plt.subplots(figsize=(9, 9 * (n1 - n0) / (e1 - e0) + 1.4), dpi=110)
    ax.add_patch(Rectangle((e0 * km, n0 * km), (e1 - e0) * km, (n1 - n0) * km, fill=False, lw=1.2))
    segs = list(graph.nodes_m[graph.edges] * km)
    ax.add_collection(LineCollection(segs, colors="0.6", linewidths=0.7, label="Voronoi graph"))
    if scene.threats_m.size:
        ax.plot(*(scene.threats_m * km).T, "o", color="crimson", ms=4, label="threats")
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(len(paths), 1)))
    for i, p in reversed(list(enumerate(paths))):
        ax.plot(
            *(p.waypoints_m * km).T,
            color=colours[i],
            lw=3.0 if i == 0 else 1.6,
            zorder=3 + i,
            label=f"#{i + 1}: L {p.length_m * km:.1f} km, threat {p.threat_cost * km:.1f} km, "
            f"J {p.cost * km:.1f}",
        )
    for uid, s in scene.starts_m.items():
        _mark(ax, uid, s * km, "^", "tab:blue", 9 if uid == scene.start else 6)
    for tid, (pos, radius) in scene.targets_m.items():
        ax.add_patch(Circle(tuple(pos * km), radius * km, fill=False, ls="--", color="tab:green"))
        _mark(ax, tid, pos * km, "*", "tab:green", 12 if tid == scene.target else 8)
    ax.set_xlim(e0 * km - 1, e1 * km + 1)
    ax.set_ylim(n0 * km - 1, n1 * km + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    ax.set_title(
        f"{scene.title}: {len(paths)} best paths {scene.start} -> {scene.target} "
        f"(kappa {scene.kappa}, {graph.n_nodes} nodes, {graph.n_edges} edges)",
        fontsize=10,
    )
    handles, labels = ax.get_legend_handles_labels()

    def rank(i: int) -> tuple[int, str]:  # candidates "#n: ..." first, by n
        head = labels[i].split(":")[0]
        return (int(head[1:]), "") if head.startswith("#") else (10**9, labels[i])

    order = sorted(range(len(labels)), key=rank)
    ax.legend(
        [handles[i] for i in order],
        [labels[i] for i in order],
        loc="upper center",
        bbox_to_anchor=(0.5, -0.07),
        ncol=2,
        fontsize=7,
        frameon=False,
    )
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return paths


def _mark(ax: Axes, label: str, xy: np.ndarray, marker: str, colour: str, size: float) -> None:
    x, y = float(xy[0]), float(xy[1])
    ax.plot([x], [y], marker, color=colour, ms=size, zorder=20)
    ax.annotate(label, (x, y), textcoords="offset points", xytext=(5, 5), fontsize=8)


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", nargs="?", type=Path, help="mission TOML")
    ap.add_argument("--random-threats", type=int, metavar="N", help="instead of a mission")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--uav", help="UAV id (default: the first)")
    ap.add_argument("--target", help="target id (default: the first)")
    ap.add_argument("--k", type=int, help="paths to draw (default: the mission's k, or 5)")
    ap.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = ap.parse_args(argv)
    if (args.mission is None) == (args.random_threats is None):
        ap.error("give a mission TOML or --random-threats N (one of them)")
    if args.mission is not None:
        scene = scene_from_mission(args.mission, args.uav, args.target, args.k)
    else:
        scene = random_scene(args.random_threats, args.seed, args.k)
    paths = plot_scene(scene, args.out)
    print(f"wrote {args.out}: {len(paths)} paths {scene.start} -> {scene.target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
