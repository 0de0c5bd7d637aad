"""Smoke runs of the planner's tools: tools/plot_mission.py and tools/bench_planner.py."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _tool(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"tools_{name}", ROOT / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_plot_mission_writes_a_png_for_random_threats(tmp_path):
    out = tmp_path / "fig3.png"
    assert (
        _tool("plot_mission").main(["--random-threats", "20", "--seed", "1", "--out", str(out)])
        == 0
    )
    assert out.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.skipif(not (ROOT / "missions/case_study.toml").exists(), reason="no case study")
def test_plot_mission_writes_a_png_for_the_case_study(tmp_path):
    out = tmp_path / "case.png"
    args = [str(ROOT / "missions/case_study.toml"), "--k", "3", "--out", str(out)]
    assert _tool("plot_mission").main(args) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_plot_mission_needs_a_mission_or_random_threats(tmp_path):
    with pytest.raises(SystemExit):
        _tool("plot_mission").main(["--out", str(tmp_path / "x.png")])


def test_bench_planner_quick_run_finds_the_same_costs_as_networkx(capsys):
    assert _tool("bench_planner").main(["--quick"]) == 0
    assert "networkx" in capsys.readouterr().out
