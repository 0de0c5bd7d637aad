"""Smoke runs of the trajectory tools: tools/plot_trajectory.py and tools/bench_trajectory.py."""

from __future__ import annotations

from tests.conftest import PNG_MAGIC, ROOT, load_tool


def test_plot_trajectory_writes_a_png_of_the_default_path(tmp_path, capsys):
    out = tmp_path / "fig12.png"
    assert load_tool("tools/plot_trajectory.py").main(["--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert "length matched" in capsys.readouterr().out


def test_plot_trajectory_accepts_waypoints_and_an_initial_heading(tmp_path):
    out = tmp_path / "zig.png"
    args = ["--out", str(out), "--waypoints", "0,0;2000,0;2000,150;4000,150",
            "--initial-heading-deg", "120", "--zoom-corner", "1"]
    assert load_tool("tools/plot_trajectory.py").main(args) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_bench_trajectory_runs_small(capsys):
    args = ["--vehicles", "3", "--seconds", "0.2", "--build-reps", "1",
            "--mission", str(ROOT / "no_such.toml")]
    assert load_tool("tools/bench_trajectory.py").main(args) == 0
    out = capsys.readouterr().out
    assert "setpoints/s" in out and "kappa solve" in out
