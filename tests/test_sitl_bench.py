"""Smoke run of tools/bench_sitl.py (tiny sizes; no timing is asserted)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_bench_sitl_runs_and_reports_its_tables():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "bench_sitl.py"), "--vehicles", "2",
         "--speedups", "1", "--sweep", "", "--seconds", "1.5", "--physics-steps", "20"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "vehicle-step" in proc.stdout
    assert "setpoint jitter at real time" in proc.stdout
