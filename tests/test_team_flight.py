"""Five ``companion fly`` processes, started by hand as on five computers (no runner), fly the
case study on the SITL over a full mesh of Zenoh peers on loopback, and one of them dies.

``companion run`` flies the whole case study in ``tests/test_mission_e2e.py`` (every target,
every team together, the same G* on every member, equal to ``companion plan``); this flight is
the deployment path without the runner: each vehicle's own command line, its peers named by
``--zenoh-connect``. Its survivors must still agree on every epoch and visit every target.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest

from companion.mission import load_mission
from tests.conftest import (
    MISSIONS,
    ROOT,
    assignments_by_epoch,
    fly_team_commands,
    sitl_for_mission,
)

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("flights")]
SPEEDUP = 20.0


def _wait_all(procs: list[subprocess.Popen], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=max(0.1, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise
    return codes


@contextmanager
def _team(cmds: list[list[str]], out: Path) -> Iterator[list[subprocess.Popen]]:
    """Start every command, its output to ``out/fly<i>.log``; kill leftovers on the way out."""
    with ExitStack() as stack:
        logs = [stack.enter_context(open(out / f"fly{i}.log", "w")) for i in range(len(cmds))]
        procs = [
            subprocess.Popen(c, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
            for c, f in zip(cmds, logs, strict=True)
        ]
        try:
            yield procs
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                p.wait(timeout=10)


def _reports(out: Path) -> dict[str, dict]:
    return {
        p.stem: json.loads(p.read_text())
        for p in (out / "vehicles").glob("*.json")
        if not p.name.endswith(".status.json")
    }


def test_a_lost_vehicle_is_planned_without(tmp_path: Path) -> None:
    mission = MISSIONS / "case_study.toml"
    with sitl_for_mission(mission, speedup=SPEEDUP) as sitl:
        cmds = fly_team_commands(mission, sitl, tmp_path, speedup=SPEEDUP)
        with _team(cmds, tmp_path) as procs:
            status = tmp_path / "vehicles" / "uav1.status.json"
            deadline = time.monotonic() + 60  # until the team is negotiating its first plan
            while time.monotonic() < deadline and not (
                status.exists() and json.loads(status.read_text()).get("epoch", 0) >= 1
            ):
                time.sleep(0.2)
            procs[4].send_signal(signal.SIGKILL)  # uav5 dies without a word
            codes = _wait_all(procs[:4], timeout_s=240)
    assert codes == [0] * 4, [
        (tmp_path / f"fly{i}.log").read_text()[-2000:] for i, c in enumerate(codes) if c
    ]
    reports = _reports(tmp_path)
    survivors = [r for u, r in reports.items() if u != "uav5"]
    assert all(r["status"] == "complete" for r in survivors), [r["uav"] for r in survivors]
    by_epoch = assignments_by_epoch(survivors)
    assert by_epoch and all(len(g) == 1 for g in by_epoch.values()), by_epoch
    r1 = reports["uav1"]
    lost = [e for e in r1["events"] if e["kind"] == "member_lost" and e["uav"] == "uav5"]
    assert lost
    later = [e for e in r1["epoch_log"] if "uav5" not in e["members"]]
    assert later and all("uav5" not in e["assignment"] for e in later)
    assert set(r1["visited_s"]) == {t.id for t in load_mission(mission).targets}
    # the team planned again without it after it had been in a plan: the loss itself, or a
    # retry that the loss made (a member dying mid-epoch leaves that epoch unagreed or
    # agreed without it), started that epoch; which one labels it depends on the timing
    epochs = r1["epoch_log"]
    first_with = next(i for i, e in enumerate(epochs) if "uav5" in e["members"])
    assert any("uav5" not in e["members"] for e in epochs[first_with + 1 :])
