"""The planning worker: the epoch pipeline in a process of its own, at a lower CPU priority.

Contract
--------
:class:`PlanningWorker` runs an :class:`~companion.epoch.pipeline.EpochPlanner` for one
mission in a child process and offers its stages as blocking calls with the planner's own
names and arguments (``table``, ``assignment``, ``team_message``, ``team``, ``trajectory``,
``late_trajectory``), so the agent takes either (:data:`Planner`). Arguments and results
are plain data (pickled through a pipe); each answer carries the CPU seconds its stage took
in the child, summed per stage in :attr:`PlanningWorker.cpu_s` (the agent logs each epoch's).

Why a process: the flight-critical loop (link, reference, setpoint stream, watchdog) lives
in the companion's main process and must never wait for planning. An epoch takes tens of
milliseconds to seconds, more on a companion computer; run beside the stream it held the
GIL and the CPU the stream needed, and PX4's offboard-loss failsafe (``COM_OF_LOSS_T``,
1 s) fired while the team planned. In its own process and session, at ``nice`` +10 by
default (the process's nice and its session's: ``companion.priority``), planning only gets
the CPU that flying leaves (PX4 keeps its navigator apart from the flight-critical
controllers the same way). It dies with the thread that started it (PR_SET_PDEATHSIG).
The caller's thread waits in a pipe read, which holds no GIL.

Faults: a stage that raises raises :class:`PlanningError` in the caller, with the stage's
name and the worker's traceback; a worker that died or overran ``call_timeout_s`` (host
seconds) is restarted, and that call raises :class:`PlanningError` too. Nothing here ends
a flight: the agent holds and plans again.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import subprocess
import sys
import threading
import time
import traceback
from multiprocessing.connection import Connection
from typing import Any

from companion.epoch.pipeline import (
    Assignment,
    CostTable,
    EpochPlanner,
    MemberCandidates,
    TeamMessage,
)
from companion.epoch.plan import TeamResult
from companion.mission import Mission
from companion.priority import PLANNING_NICE, die_with_parent, prioritise_this_session
from companion.trajectory import Trajectory

__all__ = ["Planner", "PlanningError", "PlanningWorker"]

log = logging.getLogger(__name__)

_STAGES = frozenset(
    {"table", "assignment", "team_message", "team", "trajectory", "late_trajectory"}
)


class PlanningError(RuntimeError):
    """A planning stage failed (raised, timed out, or its worker died)."""

    def __init__(self, stage: str, message: str, remote_traceback: str = "") -> None:
        super().__init__(f"planning stage {stage!r} failed: {message}")
        self.stage = stage
        self.remote_traceback = remote_traceback


class PlanningWorker:
    """An :class:`EpochPlanner` in a child process (see the module docstring).

    Parameters
    ----------
    mission : Mission
        The mission the planner plans (sent to the child once per start).
    nice : int
        Added to the child's niceness (0: the same priority as the flight loop).
    call_timeout_s : float
        Longest a stage may take (host seconds) before the worker is restarted.
    """

    def __init__(self, mission: Mission, *, nice: int = PLANNING_NICE,
                 call_timeout_s: float = 120.0):
        self.mission = mission
        self.nice = nice
        self.call_timeout_s = call_timeout_s
        self._lock = threading.Lock()
        self._proc: Any = None
        self._conn: Connection | None = None
        self._started = False
        self.calls = 0
        self.restarts = 0
        self.busy_s = 0.0  # host seconds spent waiting for stages
        #: CPU seconds the child spent in each stage (its ``time.process_time``), summed
        self.cpu_s: dict[str, float] = {}

    # -- life cycle -----------------------------------------------------------------------
    def start(self) -> PlanningWorker:
        """Start the child (idempotent); the imports it does run beside the caller."""
        with self._lock:
            self._ensure()
        return self

    def close(self) -> None:
        with self._lock:
            self._stop()

    def __enter__(self) -> PlanningWorker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def _ensure(self) -> Connection:
        if self._proc is not None and self._proc.poll() is None and self._conn is not None:
            return self._conn
        if self._proc is not None:
            self._stop()
        if self.calls or self._started:
            self.restarts += 1
        self._started = True
        # a fresh interpreter (never a fork of this threaded process, and no re-import of the
        # caller's __main__ as multiprocessing's spawn does), joined by a socket pair
        ours, theirs = socket.socketpair()
        # in a session of its own: where the kernel shares the CPU among sessions first
        # (autogroups, ``companion.priority``), only a session's nice puts planning below
        # the flight loop; it dies with this process all the same (PR_SET_PDEATHSIG)
        proc = subprocess.Popen(
            [sys.executable, "-m", "companion.vehicle.worker", str(theirs.fileno())],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        theirs.close()
        conn = Connection(ours.detach())
        conn.send((self.mission, self.nice))
        self._proc, self._conn = proc, conn
        # it answers once it runs at its priority with the planner imported: calls then
        # never pay the start-up, and a worker that cannot start fails here
        try:
            ready = conn.poll(self.call_timeout_s) and conn.recv() == "ready"
        except (EOFError, OSError):
            ready = False
        if not ready:
            self._stop()
            raise PlanningError("start", "the worker did not start")
        return conn

    def _stop(self) -> None:
        conn, proc = self._conn, self._proc
        self._conn = self._proc = None
        if conn is not None:
            with contextlib.suppress(OSError, ValueError):
                conn.send(None)  # ask it to leave
            conn.close()
        if proc is not None:
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                try:  # a starved low-priority worker can take seconds even to die
                    proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:  # never a reason to fail a flight's end
                    log.warning("planning worker %d not gone 5 s after SIGKILL", proc.pid)

    # -- calls ----------------------------------------------------------------------------
    def _call(self, stage: str, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            t0 = time.monotonic()
            try:
                return self._roundtrip(stage, args, kwargs)
            finally:
                self.calls += 1
                self.busy_s += time.monotonic() - t0

    def _roundtrip(self, stage: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        conn = self._ensure()
        try:
            conn.send((stage, args, kwargs))
            deadline = time.monotonic() + self.call_timeout_s
            while not conn.poll(0.5):
                code = self._proc.poll()
                if code is not None:
                    self._stop()
                    raise PlanningError(stage, f"the worker died (exit {code})")
                if time.monotonic() > deadline:
                    self._stop()
                    raise PlanningError(stage, f"no answer in {self.call_timeout_s:g} s")
            ok, value, cpu_s = conn.recv()
        except (EOFError, OSError, BrokenPipeError) as exc:
            self._stop()
            raise PlanningError(stage, f"the worker's pipe broke: {exc!r}") from None
        self.cpu_s[stage] = self.cpu_s.get(stage, 0.0) + cpu_s
        if not ok:
            kind, message, tb = value
            raise PlanningError(stage, f"{kind}: {message}", tb)
        return value

    def table(self, *args: Any, **kwargs: Any) -> CostTable:
        return self._call("table", *args, **kwargs)

    def assignment(self, tables: dict[str, CostTable]) -> Assignment:
        return self._call("assignment", tables)

    def team_message(self, *args: Any) -> tuple[TeamMessage, MemberCandidates] | None:
        return self._call("team_message", *args)

    def team(self, target: str, messages: dict[str, TeamMessage]) -> TeamResult:
        return self._call("team", target, messages)

    def trajectory(self, *args: Any) -> Trajectory:
        return self._call("trajectory", *args)

    def late_trajectory(self, *args: Any) -> Trajectory | None:
        return self._call("late_trajectory", *args)


#: what the agent plans with: the stages inline, or in a worker process (same calls)
Planner = EpochPlanner | PlanningWorker


def _serve(conn: Connection) -> None:
    """The child: answer stage calls until the pipe closes or ``None`` arrives."""
    mission, nice = conn.recv()
    if nice:
        with contextlib.suppress(OSError):  # not allowed here: the parent's priority
            os.nice(nice)
        prioritise_this_session(os.getpriority(os.PRIO_PROCESS, 0))
    planner = EpochPlanner(mission)
    conn.send("ready")
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        stage, args, kwargs = request
        t0 = time.process_time()
        try:
            if stage not in _STAGES:
                raise ValueError(f"no such stage {stage!r}")
            ok, value = True, getattr(planner, stage)(*args, **kwargs)
        except Exception as exc:
            ok, value = False, (type(exc).__name__, str(exc), traceback.format_exc())
        try:
            conn.send((ok, value, time.process_time() - t0))
        except (OSError, ValueError):
            return


if __name__ == "__main__":  # python -m companion.vehicle.worker FD (started by PlanningWorker)
    parent = os.getppid()
    die_with_parent()  # the thread that started it, to be exact: PlanningWorker's callers
    if os.getppid() == parent:  # (else it died before the request took effect)
        _serve(Connection(int(sys.argv[1])))
