"""Smoke run of tools/bench_companion.py's two flight-free parts (``make bench``'s --quick):
the link's receive path on a recorded SITL stream, and the host's cost of a thread wake-up."""

from __future__ import annotations

import re

from tests.conftest import load_tool


def test_the_companion_benchmark_parses_a_real_stream_and_measures_the_wake_up_floor(capsys):
    assert load_tool("tools/bench_companion.py").main(["--quick"]) == 0
    out = capsys.readouterr().out
    # both receive paths handled the same recorded messages
    counts = re.findall(r"(\d+) messages \((\d+) of unused types\)", out)
    assert len(counts) == 2 and counts[0] == counts[1] and int(counts[0][0]) > 0, out
    # each wake-up case ran at its rate and cost some CPU (a thread's CPU clock, not zero)
    wakes = re.findall(r"(\d+) wake-ups, +([\d.]+) ms CPU a second, +(\d+) us each", out)
    assert len(wakes) == 2 and all(int(n) > 0 and float(ms) > 0.0 for n, ms, _ in wakes), out
    assert "a fly's floor at speed-up 4" in out
