"""Smoke run of tools/bench_comms.py (the case study's real epoch, baseline and now, on a real
loopback team)."""

from __future__ import annotations

from tests.conftest import load_tool


def test_the_comms_benchmark_counts_a_real_epoch_of_the_case_study(capsys):
    load_tool("tools/random_mission.py")
    load_tool("tools/bench_planning.py")
    bench = load_tool("tools/bench_comms.py")
    bench.main(["--quick"])
    out = capsys.readouterr().out
    assert "case study: one epoch's publications (5 vehicles)" in out
    assert "baseline:" in out and "now:" in out and "B on the wire per epoch" in out
    assert "all agreed: True, one G*: True" in out
    assert "now vs full precision: G* identical" in out
