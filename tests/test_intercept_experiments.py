"""Smoke runs of the intercept studies (tools/experiments/intercept_fig*.py) on tiny settings."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parents[1] / "tools" / "experiments"


def _main(name: str):
    return runpy.run_path(str(EXPERIMENTS / name))["main"]


def test_fig10_study_writes_png_and_json_and_adaptive_mode_never_fails(tmp_path):
    out = tmp_path / "fig10.png"
    args = ["--out", str(out), "--counts", "20", "60", "--successes", "2", "--k-max", "20"]
    assert _main("intercept_fig10.py")(args) == 0
    result = json.loads(out.with_suffix(".json").read_text())
    assert out.stat().st_size > 10_000
    for row in result["counts"].values():
        assert row["fixed"]["instantiations"] == 2 + row["fixed"]["failures"]
        assert row["adaptive"]["reached"] and row["adaptive"]["failures"] == 0
        assert row["adaptive"]["mean_total_cost"] > 0.0


def test_fig8_marks_a_tot_inside_both_feasible_sets(tmp_path):
    out = tmp_path / "fig8.png"
    assert _main("intercept_fig8.py")(["--out", str(out), "--k", "5"]) == 0
    result = json.loads(out.with_suffix(".json").read_text())
    assert out.stat().st_size > 10_000
    for member in result["members"].values():
        feasible = member["function"]["feasible_s"]
        assert any(lo <= result["tot_s"] <= hi for lo, hi in feasible)
        assert 100.0 <= member["choice"]["speed_mps"] <= 150.0
