"""The planning worker: the epoch pipeline in a process of its own, niced, fault-contained."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from companion.epoch.pipeline import EpochPlanner, Threats
from companion.epoch.plan import initial_starts
from companion.mission import Mission, load_mission
from companion.vehicle.worker import PlanningError, PlanningWorker

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


@pytest.fixture(scope="module")
def case() -> Mission:
    return load_mission(MISSIONS / "case_study.toml")


@pytest.fixture(scope="module")
def worker(case: Mission):
    with PlanningWorker(case, nice=5) as w:
        yield w


def _threats(m: Mission) -> Threats:
    return Threats.of(
        {
            tid: ((float(t.position_m[0]), float(t.position_m[1])), t.lethal_radius_m)
            for tid, t in zip(m.threat_ids(), m.threats, strict=True)
        }
    )


def test_worker_stages_give_the_inline_planners_results(case: Mission, worker) -> None:
    inline = EpochPlanner(case)
    starts, threats = initial_starts(case), _threats(case)
    targets = [t.id for t in case.targets]
    tables = {}
    for u, start in starts.items():
        a = worker.table(u, start, targets, threats, t_propose_s=12.5, visited=[])
        b = inline.table(u, start, targets, threats, t_propose_s=12.5, visited=[])
        assert a == b
        tables[u] = a
    assignment = worker.assignment(tables)
    assert assignment.assigned == inline.assignment(tables).assigned
    target = assignment.assigned["uav1"]
    members = [u for u, t in assignment.assigned.items() if t == target]
    msgs, cands = {}, {}
    for u in members:
        got = worker.team_message(u, starts[u], target, threats)
        assert got is not None
        msgs[u], cands[u] = got
        assert got[0] == inline.team_message(u, starts[u], target, threats)[0]
    team = worker.team(target, msgs)
    assert team.tot is not None
    assert team.tot.tot_s == inline.team(target, msgs).tot.tot_s
    traj = worker.trajectory("uav1", cands["uav1"], team)
    ref = inline.trajectory("uav1", cands["uav1"], team)
    assert traj.duration_s == pytest.approx(team.tot.tot_s, abs=1e-6)
    np.testing.assert_allclose(
        traj.sample_array(5.0)["east_m"], ref.sample_array(5.0)["east_m"], atol=1e-9
    )


def test_worker_sums_each_stages_cpu_time_in_the_child(case: Mission) -> None:
    """``cpu_s``: the child's CPU seconds per stage, summed over calls (the caller waits
    in a pipe read meanwhile, so its own CPU does not count them)."""
    starts, threats = initial_starts(case), _threats(case)
    targets = [t.id for t in case.targets]
    with PlanningWorker(case, nice=0) as w:
        assert w.cpu_s == {}
        w.table("uav1", starts["uav1"], targets, threats, t_propose_s=0.0, visited=[])
        once = w.cpu_s["table"]
        assert once > 0.0 and w.cpu_s.keys() == {"table"}
        for _ in range(3):
            w.table("uav1", starts["uav1"], targets, threats, t_propose_s=0.0, visited=[])
        assert w.cpu_s["table"] > once and w.cpu_s.keys() == {"table"}
        with pytest.raises(PlanningError):
            w.team("T1", {})  # a stage that raises costs CPU too, and is counted
        assert w.cpu_s.keys() == {"table", "team"}


def test_worker_runs_at_a_lower_cpu_priority_than_its_caller(worker) -> None:
    worker.start()
    assert worker.pid is not None
    assert os.getpriority(os.PRIO_PROCESS, worker.pid) >= os.getpriority(os.PRIO_PROCESS, 0) + 5


def test_a_stage_that_raises_raises_planning_error_and_the_worker_goes_on(
    case: Mission, worker
) -> None:
    with pytest.raises(PlanningError, match="team_tot needs at least one member") as err:
        worker.team("T1", {})
    assert err.value.stage == "team"
    assert "Traceback" in err.value.remote_traceback
    pid = worker.pid
    # the next call is answered by the same worker
    assert worker.assignment({}).assigned == {}
    assert worker.pid == pid


def test_a_worker_that_died_is_replaced_by_the_next_call(case: Mission) -> None:
    with PlanningWorker(case) as w:
        first = w.pid
        assert first is not None
        os.kill(first, signal.SIGKILL)
        try:
            assert w.assignment({}).assigned == {}  # seen dead before the call: a new one
        except PlanningError:  # seen dead during the call: that call failed, the next works
            assert w.assignment({}).assigned == {}
        assert w.pid != first and w.restarts == 1


def test_a_worker_that_does_not_leave_when_asked_is_killed_and_close_returns(
    case: Mission,
) -> None:
    # a worker starved of CPU does not answer the request to leave in time; closing the
    # planner at the end of a flight must still return (it once raised TimeoutExpired and
    # turned a complete flight's exit code into 1)
    w = PlanningWorker(case).start()
    pid = w.pid
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)
    w.close()
    assert w.pid is None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_closing_never_raises_when_the_killed_worker_is_slow_to_go(
    case: Mission, monkeypatch: pytest.MonkeyPatch
) -> None:
    w = PlanningWorker(case).start()
    proc = w._proc  # noqa: SLF001 - its waits made to time out, as on a starved host
    assert proc is not None
    real_wait = proc.wait

    def timed_out(timeout: float | None = None) -> int:
        raise subprocess.TimeoutExpired(proc.args, timeout or 0.0)

    monkeypatch.setattr(proc, "wait", timed_out)
    w.close()  # asked to leave, killed, and still not reaped: logged, not raised
    assert real_wait(timeout=10.0) == -signal.SIGKILL


def test_an_unknown_stage_is_refused(worker) -> None:
    with pytest.raises(PlanningError, match="no such stage"):
        worker._call("__init__")
