"""Smoke runs of the target-manager studies and benchmark (tiny trial counts)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import load_tool


def test_complexity_study_writes_statistics_for_every_setting(tmp_path: Path) -> None:
    study = load_tool("tools/experiments/assign_complexity.py")
    assert study.main(["--trials", "2", "--threats", "10", "--selectivity", "1", "2.5",
                       "--jobs", "1", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "assign_complexity.json").read_text())
    assert set(doc["settings"]) == {"P=10,b=1.0", "P=10,b=2.5"}
    entry = doc["settings"]["P=10,b=1.0"]
    assert entry["space"]["max"] <= 10**6 and entry["nodes"]["median"] >= 1
    assert (tmp_path / "assign_complexity.png").stat().st_size > 0


def test_complexity_study_reruns_from_saved_medians(tmp_path: Path) -> None:
    study = load_tool("tools/experiments/assign_complexity.py")
    study.main(["--trials", "2", "--threats", "10", "--selectivity", "1", "--jobs", "1",
                "--out", str(tmp_path)])
    first = json.loads((tmp_path / "assign_complexity.json").read_text())
    again = tmp_path / "again"
    study.main(["--from-medians", str(tmp_path / "assign_complexity_medians.npz"),
                "--threats", "10", "--selectivity", "1", "--out", str(again)])
    second = json.loads((again / "assign_complexity.json").read_text())
    assert first["settings"]["P=10,b=1.0"]["space"] == second["settings"]["P=10,b=1.0"]["space"]


def test_team_size_study_counts_every_vehicle_once(tmp_path: Path) -> None:
    study = load_tool("tools/experiments/assign_team_sizes.py")
    assert study.main(["--trials", "3", "--threats", "10", "--jobs", "1",
                       "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "assign_team_sizes.json").read_text())
    vehicles = sum(int(m) * c for m, c in doc["teams_of_size"].items())
    assert vehicles == 3 * 6
    assert (tmp_path / "assign_team_sizes.png").stat().st_size > 0


def test_fig4_table_lists_the_papers_configurations_first(tmp_path: Path) -> None:
    fig = load_tool("tools/experiments/assign_fig4.py")
    assert fig.main(["--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "assign_fig4.json").read_text())
    shown = [tuple(c["teams"]) for c in doc["configurations"] if c["shown_in_fig4"]]
    assert shown == [(3, 3), (6,), (4, 2), (2, 2, 2), (5, 1)]


@pytest.mark.slow
def test_bench_quick_run_agrees_with_enumeration(tmp_path: Path) -> None:
    bench = load_tool("tools/bench_assign.py")
    out = tmp_path / "bench.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert rows and all(r.get("agree", True) for r in rows)
