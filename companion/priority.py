"""CPU priorities: the flight-critical work above everything else, planning below it (Linux).

Contract
--------
- :func:`prioritise_this_thread` sets the calling thread's nice (``FLIGHT_CRITICAL_NICE``
  by default: the setpoint stream and the telemetry reader of ``companion.link``).
- :func:`prioritise_this_session` sets the nice of the *autogroup* of the calling process's
  session, but only when the process leads that session (one started into a session of its
  own: ``companion run`` starts every child so; a companion started from a shell leaves
  the shell's session alone).
- :func:`die_with_parent` asks the kernel to kill the calling process when its parent dies.

Every function returns False where the OS refuses or lacks the feature (no privilege to
raise a priority, not Linux, no autogroups); the caller then runs as it was.

Why autogroups: with ``CONFIG_SCHED_AUTOGROUP`` (most distributions' kernels;
``/proc/sys/kernel/sched_autogroup_enabled``) the scheduler first shares the CPU fairly
among sessions, and a thread's nice only orders it against the threads of its own session.
A planning worker niced +10 in a session of its own competed with a companion's setpoint
stream (nice -5, in another session) as an equal: six companions planning at once on two
cores kept the stream threads 30-54 ms waiting on the run queue, and setpoints reached the
autopilot up to 0.14 s apart. The session's autogroup nice is what orders sessions.
"""

from __future__ import annotations

__all__ = [
    "FLIGHT_CRITICAL_NICE",
    "PLANNING_NICE",
    "die_with_parent",
    "prioritise_this_session",
    "prioritise_this_thread",
    "session_nice",
]

import contextlib
import ctypes
import os
import signal
import sys
import threading
from pathlib import Path

#: niceness of the flight-critical work (setpoint stream, telemetry I/O, a companion's
#: session, the SITL's): above the planning worker and an ordinary process (0), as PX4 runs
#: its controllers above its navigator
FLIGHT_CRITICAL_NICE = -5
#: niceness added to the planning worker (its process and its session)
PLANNING_NICE = 10

_AUTOGROUP = Path("/proc/self/autogroup")
_PR_SET_PDEATHSIG = 1


def prioritise_this_thread(nice: int = FLIGHT_CRITICAL_NICE) -> bool:
    """Run the calling thread at ``nice`` (Linux: per thread; threads it starts inherit it)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (OSError, AttributeError):
        return False
    return True


def prioritise_this_session(nice: int) -> bool:
    """Set the autogroup nice of this process's session, if this process leads it."""
    try:
        if os.getsid(0) != os.getpid():
            return False
        _AUTOGROUP.write_text(f"{int(nice)}\n")
    except (OSError, AttributeError):
        return False
    return True


def session_nice(pid: int | str = "self") -> int | None:
    """The autogroup nice of ``pid``'s session (``/proc/PID/autogroup``), None if unknown."""
    try:
        text = Path(f"/proc/{pid}/autogroup").read_text()  # "/autogroup-123 nice 10"
        return int(text.split()[-1])
    except (OSError, ValueError, IndexError):
        return None


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """Have the kernel send ``sig`` to this process when its parent exits (PR_SET_PDEATHSIG)."""
    if not sys.platform.startswith("linux"):
        return False
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    return False
