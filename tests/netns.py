"""Helpers of the separate-hosts tests: namespaces made and always removed, routers, peers.

Every topology gets a prefix of its own (``t<random>``), so parallel tests and other users
of the machine never meet; the fixtures remove it whatever the test's outcome.
"""

from __future__ import annotations

import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

from companion.run.netns import Topology, exec_argv, namespaces_available

ROOT = Path(__file__).resolve().parents[1]
WHY_NOT = namespaces_available()
needs_netns = pytest.mark.skipif(WHY_NOT is not None, reason=f"network namespaces: {WHY_NOT}")


def unique_prefix() -> str:
    return f"t{uuid.uuid4().hex[:7]}"


@pytest.fixture
def make_topology() -> Iterator[Callable[[Sequence[str]], Topology]]:
    """``make_topology(hosts)``: a new topology, destroyed at the end of the test."""
    made: list[Topology] = []

    def make(hosts: Sequence[str]) -> Topology:
        topo = Topology.create(unique_prefix(), hosts)
        made.append(topo)
        return topo

    yield make
    for topo in made:
        topo.destroy()


def python_in(namespace: str, *args: str) -> list[str]:
    """``python args...`` run in ``namespace`` (this interpreter, the project's root)."""
    return exec_argv(namespace, [sys.executable, *args])


def start_router(topo: Topology, out: Path, *extra: str, timeout_s: float = 60.0
                 ) -> subprocess.Popen[str]:
    """``companion router`` in the ground station with ``extra`` options, once it listens."""
    out.mkdir(parents=True, exist_ok=True)
    log = open(out / "router.log", "w")  # noqa: SIM115 -- the child writes it
    proc = subprocess.Popen(
        python_in(topo.ground, "-m", "companion.cli", "router", "--out", str(out), *extra),
        cwd=ROOT, stdout=subprocess.PIPE, stderr=log, text=True,
    )
    log.close()
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    line = proc.stdout.readline()
    if not line.startswith("router listening") or time.monotonic() > deadline:
        stop(proc)
        raise RuntimeError(f"router did not start: {line!r}; see {out / 'router.log'}")
    return proc


def stop(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> int:
    """SIGTERM, then SIGKILL after ``timeout_s``; the exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()
    return int(proc.returncode)


# A loss test's false alarm rate: a relay's drops are Bernoulli trials, so a fixed band
# around the rate (say 2-9 % of 300 frames) fails by chance in ~1 % of honest flights;
# the binomial test fails an honest radio once in a million and a radio that drops nothing
# (or twice its share, pooled over a flight) every time.
LOSS_ALPHA = 1e-6


def drops_fit_loss(dropped: int, frames: int, loss: float, alpha: float = LOSS_ALPHA) -> bool:
    """Whether ``dropped`` of ``frames`` offered is what a link losing ``loss`` of them gives:
    the two-sided exact binomial test does not reject it at level ``alpha``."""
    from scipy.stats import binomtest

    return frames > 0 and binomtest(dropped, frames, loss).pvalue > alpha
