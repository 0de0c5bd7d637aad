"""CPU priorities (companion.priority): threads, sessions' autogroups, a child dying with its
parent; and the planning worker in a session of its own below its caller."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from companion.mission import load_mission
from companion.priority import (
    FLIGHT_CRITICAL_NICE,
    prioritise_this_thread,
    session_nice,
)
from companion.vehicle.worker import PlanningWorker

ROOT = Path(__file__).resolve().parents[1]
AUTOGROUPS = session_nice() is not None  # the kernel shares the CPU among sessions first


def _python(code: str, **kwargs: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, **kwargs)  # type: ignore[call-overload]


def test_a_flight_critical_thread_asks_for_a_higher_priority_where_allowed() -> None:
    got: dict[str, object] = {}

    def thread() -> None:
        got["ok"] = prioritise_this_thread()
        got["nice"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    t = threading.Thread(target=thread)
    t.start()
    t.join()
    if got["ok"]:
        assert got["nice"] == FLIGHT_CRITICAL_NICE
    else:  # no privilege: it keeps the process's own
        assert got["nice"] == os.getpriority(os.PRIO_PROCESS, 0)
    assert os.getpriority(os.PRIO_PROCESS, 0) != FLIGHT_CRITICAL_NICE  # the caller's unchanged


_SESSION = (
    "from companion.priority import prioritise_this_session, session_nice\n"
    "print(prioritise_this_session(7), session_nice())\n"
)


@pytest.mark.skipif(not AUTOGROUPS, reason="no autogroups (/proc/self/autogroup)")
def test_a_session_leader_sets_its_sessions_nice_and_a_member_leaves_it_alone() -> None:
    lead = _python(_SESSION, start_new_session=True)
    assert lead.communicate(timeout=30)[0].split() == ["True", "7"]
    before = session_nice()
    member = _python(_SESSION)  # in the test's session: not its to change
    assert member.communicate(timeout=30)[0].split() == ["False", str(before)]
    assert session_nice() == before


def test_the_planning_worker_runs_in_a_session_of_its_own_below_its_caller() -> None:
    mission = load_mission(ROOT / "missions" / "small_plane.toml")
    with PlanningWorker(mission, nice=10) as w:
        w.start()
        assert w.pid is not None
        assert os.getsid(w.pid) == w.pid != os.getsid(0)
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        assert os.getpriority(os.PRIO_PROCESS, w.pid) == min(mine + 10, 19)
        if AUTOGROUPS:
            assert session_nice(w.pid) == min(mine + 10, 19)


def _running(pid: int) -> bool:
    """Alive and not a zombie (an orphan's reaper may be slow, or absent in a container)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


_PARENT = (
    "import subprocess, sys, time\n"
    "child = subprocess.Popen([sys.executable, '-c', 'from companion.priority import "
    "die_with_parent; import time; die_with_parent(); time.sleep(60)'], "
    "start_new_session=True)\n"
    "print(child.pid, flush=True)\n"
    "time.sleep(60)\n"
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_child_that_asked_to_die_with_its_parent_does_when_the_parent_is_killed() -> None:
    parent = _python(_PARENT)
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    time.sleep(1.0)  # the child has made its request
    assert _running(child)  # in a session of its own: a group kill would not reach it
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=10)
    parent.stdout.close()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        if not _running(child):
            return
        time.sleep(0.05)
    os.kill(child, signal.SIGKILL)
    pytest.fail("the child outlived its parent")
