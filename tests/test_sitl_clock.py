"""The SITL's sim clock against the wall clock: speed-up is a ceiling, stalls slow it down.

The server runs on a wall clock the test moves by hand (``SitlServer(clock=...)``), so a
host stall is one jump of that clock; real sockets, no sleep as synchronisation.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from sim.server import SitlConfig, SitlServer
from tests.conftest import wait_until

SPEEDUP = 10.0


class ManualClock:
    """A wall clock (s) that moves only when the test says so."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def _wait_for(predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    return wait_until(predicate, timeout_s, poll_s=0.002)


def _advance(server: SitlServer, clock: ManualClock, wall_s: float) -> None:
    """Move the wall clock by ``wall_s`` in 40 ms ticks, each flown before the next."""
    start_wall, start_sim = clock.now_s, server.sim_time_s
    ticks = round(wall_s / 0.04)
    for i in range(1, ticks + 1):
        clock.now_s = start_wall + i * 0.04
        due = start_sim + i * 0.04 * SPEEDUP - server.dt_s  # one step of rounding slack
        assert _wait_for(lambda due=due: server.sim_time_s >= due - 1e-9), (
            f"sim time {server.sim_time_s} never reached {due}"
        )


def _server(clock: ManualClock) -> SitlServer:
    config = SitlConfig(
        base_port=0,
        tcp_base_port=None,
        speedup=SPEEDUP,
        speedup_window_wall_s=1.0,
        progress_interval_wall_s=0.0,
    )
    return SitlServer(config, clock=clock)


def _stall(server: SitlServer, clock: ManualClock, stall_s: float) -> float:
    """Jump the clock by ``stall_s``, wait for the loop to fly its burst; the sim time before.

    The clock then stands still, so sim time cannot move on past the burst.
    """
    before_s = server.sim_time_s
    clock.now_s += stall_s
    burst_s = server.config.max_burst_wall_s * SPEEDUP  # what one iteration may still fly
    assert _wait_for(lambda: server.stats.lag_events == 1)
    assert _wait_for(lambda: server.sim_time_s >= before_s + burst_s - 1e-9)
    return before_s


def test_sim_time_follows_the_wall_clock_at_the_speedup_when_the_host_keeps_up():
    clock = ManualClock()
    with _server(clock).running() as server:
        _advance(server, clock, 1.0)
        assert server.sim_time_s == _approx(SPEEDUP * 1.0)
        assert server.stats.lag_events == 0
        # the window closes in the loop iteration after the last step (a race to read it)
        assert _wait_for(lambda: server.stats.window_speedup is not None)
        assert server.stats.window_speedup == _approx(SPEEDUP)


def test_after_a_host_stall_sim_time_advances_by_at_most_the_bounded_burst():
    clock = ManualClock()
    with _server(clock).running() as server:
        _advance(server, clock, 1.0)
        before_s = _stall(server, clock, 2.0)
        bound_s = server.config.max_burst_wall_s * SPEEDUP
        assert 0.0 < server.sim_time_s - before_s <= bound_s + 1e-9
        assert server.stats.max_burst_steps * server.dt_s <= bound_s + 1e-9
        assert server.stats.lag_dropped_wall_s == _approx(2.0 - 0.05, abs_=0.01)


def test_after_a_host_stall_the_sitl_runs_on_at_the_speedup_behind_the_wall_clock():
    clock = ManualClock()
    with _server(clock).running() as server:
        _advance(server, clock, 1.0)
        _stall(server, clock, 2.0)
        lagging_s = server.sim_time_s
        _advance(server, clock, 1.0)
        assert server.sim_time_s == _approx(lagging_s + SPEEDUP * 1.0)
        assert server.stats.lag_events == 1


def test_the_effective_speedup_reflects_the_slowdown_of_a_stall():
    clock = ManualClock()
    server = _server(clock)
    with server.running():
        _advance(server, clock, 1.0)
        _stall(server, clock, 2.0)
        _advance(server, clock, 1.0)
    st = server.stats
    # 10 s + a 0.5 s burst + 10 s of sim time in 4 s of wall time
    assert st.effective_speedup == _approx(server.sim_time_s / 4.0)
    assert st.effective_speedup < 0.6 * SPEEDUP
    assert st.min_window_speedup is not None and st.min_window_speedup < 0.3
    assert st.window_speedup == _approx(SPEEDUP, abs_=0.5)


def _approx(x: float, abs_: float = 0.021) -> object:
    return pytest.approx(x, abs=abs_)
