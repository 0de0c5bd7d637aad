"""Fig. 4 of Beard et al. 2002: V' of eq. (7) for every team configuration of six vehicles.

``V'(G) = |Gamma| * prod U(m)``, ``U(m) = 1 / (1 + exp(-3 (m - 2)))``; a configuration is the
multiset of team sizes, e.g. (5, 1) is five vehicles on one target and one on another. The
paper plots the configurations worth at least (5, 1) ("any other, e.g. (4, 1, 1), is worth
less"). No randomness: the table is exact.

Writes ``DIR/assign_fig4.json`` (every configuration, best first) and ``DIR/assign_fig4.png``.
Run: ``.venv/bin/python tools/experiments/assign_fig4.py --out out/assign``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from companion.assign import team_configuration_values


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=6)
    ap.add_argument("--out", type=Path, default=Path("out/assign"))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = team_configuration_values(args.vehicles)
    values = dict(rows)
    ref = values.get((args.vehicles - 1, 1), min(values.values()))
    shown = [(c, v) for c, v in rows if v >= ref]
    doc = {
        "n_vehicles": args.vehicles,
        "configurations": [{"teams": list(c), "value": v, "shown_in_fig4": v >= ref}
                           for c, v in rows],
    }
    (args.out / "assign_fig4.json").write_text(json.dumps(doc, indent=1))
    plot(shown, args.vehicles, args.out / "assign_fig4.png")
    table = Table(title=f"V' of team configurations, {args.vehicles} vehicles (Fig. 4)")
    table.add_column("configuration")
    table.add_column("V'", justify="right")
    table.add_column("in Fig. 4", justify="center")
    for c, v in rows:
        table.add_row(str(c), f"{v:.4f}", "x" if v >= ref else "")
    Console().print(table)
    return 0


def plot(rows: list[tuple[tuple[int, ...], float]], n: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 0.45 * len(rows) + 1.2))
    labels = [str(c) for c, _ in rows]
    ax.barh(labels[::-1], [v for _, v in rows][::-1], color="tab:blue")
    for i, (_, v) in enumerate(rows[::-1]):
        ax.text(v, i, f" {v:.3f}", va="center", fontsize=8)
    ax.set_xlabel("V' = |Gamma| * prod U(m)")
    ax.set_title(f"Value of team configurations of {n} vehicles (paper's Fig. 4)")
    ax.set_xlim(0, max(v for _, v in rows) * 1.15)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
