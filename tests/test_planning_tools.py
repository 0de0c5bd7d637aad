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



def test_bench_missions_draws_the_epochs_of_every_run_with_their_p90(tmp_path):
    """``epochs.png``: every run's member-epochs of a kind in one histogram, its p90 named."""
    import matplotlib.image

    load_tool("tools/random_mission.py")
    bench = load_tool("tools/bench_missions.py")
    runs = [bench.Outcome("team20", "a", 0, 10.0, epoch_walls_s=[0.4, 0.6, 0.7]),
            bench.Outcome("team20", "b", 0, 12.0, epoch_walls_s=[0.5, 1.6])]
    p90 = bench._histogram(runs, tmp_path / "epochs.png", "epoch_walls_s", "s", "epochs")
    assert p90 == {"team20": pytest.approx(1.24)}  # of all five, not of either run alone
    image = matplotlib.image.imread(tmp_path / "epochs.png")
    assert image.shape[0] > 100 and image.shape[1] > 100


def _flown(path, status, walls, spreads, outcome=None, leads=(0.001, 0.01)):
    """A run directory as ``companion run --out`` leaves it (the parts the bench reads)."""
    import json

    path.mkdir(parents=True)
    vehicles = {"uav1": {"clock_lead_p50_s": leads[0], "clock_lead_p90_s": leads[1]},
                "uav2": {"clock_lead_p50_s": None, "clock_lead_p90_s": None}}
    targets = {f"T{i}": {"spread_s": s, "tot_error_s": {"uav1": s / 2}, "visited": True}
               for i, s in enumerate(spreads)}
    events = [{"kind": "plan", "agreed": True, "wall_s": w, "phase_s": {"table": w / 4},
               "cpu_s": {"table": w / 10}} for w in walls]
    (path / "report.json").write_text(json.dumps(
        {"status": status, "reason": None, "mission_file": "m/team20_3.toml",
         "targets": targets, "events": events, "vehicles": vehicles,
         "sitl": {"min_window_speedup": 3.9}}))
    if outcome is not None:
        (path / "outcome.json").write_text(json.dumps(outcome))


def test_bench_missions_summarises_runs_flown_by_separate_benches(tmp_path, capsys):
    """``--summarise``: runs flown in pieces (``--first-run K``, or an older bench without
    ``outcome.json``) pooled into one summary, its PNGs beside it; nothing is flown."""
    import json

    load_tool("tools/random_mission.py")
    bench = load_tool("tools/bench_missions.py")
    _flown(tmp_path / "a" / "run_000_team20", "complete", [0.5, 0.7], [0.01, 0.02],
           {"kind": "team20", "mission": "team20_0.toml", "code": 0, "wall_s": 900.0})
    _flown(tmp_path / "b" / "run_000_team20", "complete", [0.9, 1.5], [0.03],  # no outcome
           leads=(0.004, 0.2))
    out = tmp_path / "sum"
    assert bench.main(["--summarise", str(tmp_path / "a"), str(tmp_path / "b"),
                       "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())["kinds"]["team20"]
    assert (s["runs"], s["ok"], s["spread_max_s"]) == (2, 2, 0.03)
    assert s["epoch_wall_p50_s"] == pytest.approx(0.8)  # of the four member-epochs
    assert s["wall_median_s"] == 900.0  # the run with no wall time on record counts for none
    # the worst vehicle's clock lead over both runs (a vehicle without one counts for none)
    assert (s["clock_lead_p50_max_s"], s["clock_lead_p90_max_s"]) == (0.004, 0.2)
    assert (out / "epochs.png").stat().st_size > 0 and (out / "spreads.png").exists()
    _flown(tmp_path / "c" / "run_000_team20", "failed", [0.5], [0.02])
    assert bench.main(["--summarise", str(tmp_path / "c"), "--out", str(out)]) == 1
    assert bench.main(["--summarise", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "no flown run" in capsys.readouterr().out
