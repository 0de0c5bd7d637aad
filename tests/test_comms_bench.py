"""Smoke run of tools/bench_comms.py (a real, tiny loopback team)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

TOOL = Path(__file__).resolve().parents[1] / "tools" / "bench_comms.py"


def test_the_comms_benchmark_runs_a_short_negotiation(capsys):
    spec = importlib.util.spec_from_file_location("bench_comms", TOOL)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--vehicles", "3", "--epochs", "2", "--skip-membership"])
    out = capsys.readouterr().out
    assert "msgs/epoch" in out and "baseline" in out
