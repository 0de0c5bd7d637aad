"""Smoke runs of the planning benchmarks: tools/bench_planning.py and tools/bench_livelock.py
(each imports the baseline commit from git and plans with it and with this tree)."""

from __future__ import annotations

import pytest

from tests.conftest import load_tool


def test_bench_planning_runs_and_finds_the_baseline_results_again(capsys):
    load_tool("tools/random_mission.py")
    load_tool("tools/bench_planning.py").main(reps=1, missions=0, baseline="54c4c38")
    out = capsys.readouterr().out
    assert "member epoch, mean over members" in out
    assert "same G* and TOT* as the baseline: 1 of 1 missions" in out


def test_bench_livelock_runs(capsys):
    load_tool("tools/random_mission.py")
    load_tool("tools/bench_planning.py")
    load_tool("tools/bench_livelock.py").main(missions=1, baseline="54c4c38")
    assert "this tree: missions with a team without a common TOT: []" in capsys.readouterr().out


def test_bench_missions_first_run_picks_the_seeds_of_later_runs(tmp_path):
    """``--first-run K`` flies the missions a longer bench would have flown as runs K..."""
    from companion.mission import load_mission

    load_tool("tools/random_mission.py")
    bench = load_tool("tools/bench_missions.py")
    jobs = bench._missions(2, tmp_path / "a", ["team10x15"], first=3)
    assert [p.name for _, p in jobs] == ["team10x15_3.toml", "team10x15_4.toml"]
    whole = bench._missions(5, tmp_path / "b", ["team10x15"])
    assert jobs[0][1].read_text() == whole[3][1].read_text()
    assert len(load_mission(jobs[1][1]).uavs) == 10


def test_bench_missions_summarises_where_the_epochs_went():
    load_tool("tools/random_mission.py")
    bench = load_tool("tools/bench_missions.py")
    runs = [
        bench.Outcome("team20", "a", 0, 10.0, epoch_walls_s=[1.0, 3.0],
                      epoch_phases_s={"table": [0.1, 0.3], "tables": [0.5, 1.5]}),
        bench.Outcome("team20", "b", 0, 12.0, epoch_walls_s=[2.0],
                      epoch_phases_s={"table": [0.2]}),
    ]
    s = bench.summarise(runs, {})["team20"]
    assert s["epoch_wall_p50_s"] == 2.0
    assert s["epoch_phase_p50_p90_s"]["table"] == [0.2, pytest.approx(0.28)]
    assert s["epoch_phase_p50_p90_s"]["tables"] == [1.0, pytest.approx(1.4)]
