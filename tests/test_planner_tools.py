"""Smoke runs of the planner's tools: tools/plot_mission.py and tools/bench_planner.py."""

from __future__ import annotations

import pytest

from tests.conftest import PNG_MAGIC, ROOT, load_tool


def test_plot_mission_writes_a_png_for_random_threats(tmp_path):
    out = tmp_path / "fig3.png"
    assert (
        load_tool("tools/plot_mission.py").main(
            ["--random-threats", "20", "--seed", "1", "--out", str(out)]
        )
        == 0
    )
    assert out.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.skipif(not (ROOT / "missions/case_study.toml").exists(), reason="no case study")
def test_plot_mission_writes_a_png_for_the_case_study(tmp_path):
    out = tmp_path / "case.png"
    args = [str(ROOT / "missions/case_study.toml"), "--k", "3", "--out", str(out)]
    assert load_tool("tools/plot_mission.py").main(args) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_plot_mission_needs_a_mission_or_random_threats(tmp_path):
    with pytest.raises(SystemExit):
        load_tool("tools/plot_mission.py").main(["--out", str(tmp_path / "x.png")])


def test_bench_planner_quick_run_finds_the_same_costs_as_networkx(capsys):
    assert load_tool("tools/bench_planner.py").main(["--quick"]) == 0
    assert "networkx" in capsys.readouterr().out
