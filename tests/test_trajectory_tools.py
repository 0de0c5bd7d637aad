"""Smoke runs of the trajectory tools: tools/plot_trajectory.py and tools/bench_trajectory.py."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _tool(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"tools_{name}", ROOT / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_plot_trajectory_writes_a_png_of_the_default_path(tmp_path, capsys):
    out = tmp_path / "fig12.png"
    assert _tool("plot_trajectory").main(["--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert "length matched" in capsys.readouterr().out


def test_plot_trajectory_accepts_waypoints_and_an_initial_heading(tmp_path):
    out = tmp_path / "zig.png"
    args = ["--out", str(out), "--waypoints", "0,0;2000,0;2000,150;4000,150",
            "--initial-heading-deg", "120", "--zoom-corner", "1"]
    assert _tool("plot_trajectory").main(args) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_bench_trajectory_runs_small(capsys):
    args = ["--vehicles", "3", "--seconds", "0.2", "--build-reps", "1",
            "--mission", str(ROOT / "no_such.toml")]
    assert _tool("bench_trajectory").main(args) == 0
    out = capsys.readouterr().out
    assert "setpoints/s" in out and "kappa solve" in out
