"""Smoke run of tools/bench_comms.py (a real, tiny loopback team)."""

from __future__ import annotations

from tests.conftest import load_tool


def test_the_comms_benchmark_runs_a_short_negotiation(capsys):
    bench = load_tool("tools/bench_comms.py")
    bench.main(["--vehicles", "3", "--epochs", "2", "--skip-membership"])
    out = capsys.readouterr().out
    assert "msgs/epoch" in out and "baseline" in out
