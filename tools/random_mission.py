"""Write random missions like the paper's trials (Sec. III-B): a square world, vehicles placed
uniformly in a border band, targets and threats uniform over the world.

    python tools/random_mission.py --seed 7 --out missions/random_7.toml
    python tools/random_mission.py --uavs 6 --targets 10 --threats 30 --size-km 100 --seed 1

Every mission written is validated by :func:`companion.mission.load_mission` before it is
moved into place, so a written file always loads.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from companion.mission import load_mission

__all__ = ["border_band_points", "main", "random_mission_toml"]


def border_band_points(
    rng: np.random.Generator, n: int, half_m: float, band_m: float
) -> np.ndarray:
    """``n`` points uniform over the band of width ``band_m`` inside a square's edge."""
    out = np.empty((0, 2))
    while len(out) < n:
        p = rng.uniform(-half_m, half_m, size=(4 * n, 2))
        inner = np.all(np.abs(p) < half_m - band_m, axis=1)
        out = np.vstack([out, p[~inner]])
    return out[:n]


def random_mission_toml(
    *,
    seed: int,
    uavs: int = 6,
    targets: int = 10,
    threats: int = 30,
    popups: int = 0,
    size_km: float = 100.0,
    border_km: float = 20.0,
    name: str | None = None,
) -> str:
    """A mission as TOML text; vehicles head towards the world's centre."""
    rng = np.random.default_rng(seed)
    half = size_km * 500.0
    starts = border_band_points(rng, uavs, half, border_km * 1000.0)
    tgts = rng.uniform(-half, half, size=(targets, 2))
    thr = rng.uniform(-half, half, size=(threats, 2))
    pops = rng.uniform(-half, half, size=(popups, 2))
    lines = [
        "[mission]",
        f'name = "{name or f"random-{seed}"}"',
        "home = { lat_deg = 40.2338, lon_deg = -111.6585, alt_m = 1400.0 }",
        f"region_m = {{ east_min = {-half}, east_max = {half}, "
        f"north_min = {-half}, north_max = {half} }}",
        "",
        "[planner]",
        "k = 10",
        "kappa = 0.25",
        "alpha = 6.25e14",
        "",
    ]
    for i, (e, n) in enumerate(starts):
        heading = float(np.degrees(np.arctan2(-e, -n)) % 360.0)
        lines += [
            "[[uav]]",
            f'id = "uav{i + 1}"',
            f"start_m = [{e:.1f}, {n:.1f}]",
            f"heading_deg = {heading:.1f}",
            f"altitude_m = {1000.0 + 100.0 * i:.1f}",
            "speed_min_mps = 90.0",
            "speed_max_mps = 150.0",
            "turn_rate_max_deg_s = 12.0",
            "",
        ]
    for j, (e, n) in enumerate(tgts):
        lines += [
            "[[target]]",
            f'id = "T{j + 1}"',
            f"position_m = [{e:.1f}, {n:.1f}]",
            "radar_radius_m = 2000.0",
            "priority = 1.0",
            "",
        ]
    for e, n in thr:
        lines += ["[[threat]]", f"position_m = [{e:.1f}, {n:.1f}]", ""]
    for e, n in pops:
        lines += [
            "[[popup_threat]]",
            f"position_m = [{e:.1f}, {n:.1f}]",
            "detect_radius_m = 5000.0",
            "",
        ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--uavs", type=int, default=6)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--threats", type=int, default=30)
    ap.add_argument("--popups", type=int, default=0)
    ap.add_argument("--size-km", type=float, default=100.0)
    ap.add_argument("--border-km", type=float, default=20.0)
    ap.add_argument("--name", default=None)
    ap.add_argument("--out", type=Path, default=None, help="file to write (default: stdout)")
    args = ap.parse_args(argv)
    text = random_mission_toml(
        seed=args.seed,
        uavs=args.uavs,
        targets=args.targets,
        threats=args.threats,
        popups=args.popups,
        size_km=args.size_km,
        border_km=args.border_km,
        name=args.name,
    )
    if args.out is None:
        sys.stdout.write(text)
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=args.out.parent, suffix=".toml.tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    try:
        load_mission(tmp)
    except Exception:
        os.unlink(tmp)
        raise
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
