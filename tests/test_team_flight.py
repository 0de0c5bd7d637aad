"""Five companion processes on real Zenoh peers (loopback) fly the case study on the SITL.

Each vehicle runs its own planners; the test checks that they agree with each other and with
``companion plan`` on the same inputs, and that every team arrives together.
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
from companion.run.report import build_report
from sim.cli import sitl_stats
from tests.conftest import (
    MISSIONS,
    ROOT,
    companion,
    flight_misses,
    flown_turn_rate_max_deg_s,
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


@pytest.fixture(scope="module")
def case_study_flight(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, dict[str, dict], list[int]]:
    out = tmp_path_factory.mktemp("team")
    mission = MISSIONS / "case_study.toml"
    with sitl_for_mission(mission, speedup=SPEEDUP) as sitl:
        cmds = fly_team_commands(mission, sitl, out, speedup=SPEEDUP)
        with _team(cmds, out) as procs:
            codes = _wait_all(procs, timeout_s=240)
        # what the SITL saw, for a failure's diagnosis: effective speed-up and lag dropped
        # on host stalls, setpoint gaps, unstamped setpoints
        (out / "sitl.json").write_text(json.dumps(sitl_stats(sitl)))
    return out, _reports(out), codes


def test_every_vehicle_completes_the_case_study(case_study_flight) -> None:
    out, reports, codes = case_study_flight
    assert codes == [0] * 5, [
        (out / f"fly{i}.log").read_text()[-2000:] for i, c in enumerate(codes) if c
    ]
    m = load_mission(MISSIONS / "case_study.toml")
    for r in reports.values():
        assert r["status"] == "complete"
        assert set(r["visited_s"]) == {t.id for t in m.targets}


def test_all_vehicles_agree_on_every_epoch(case_study_flight) -> None:
    _, reports, _ = case_study_flight
    by_epoch: dict[int, set[str]] = {}
    for r in reports.values():
        for e in r["epoch_log"]:
            if e["agreed"]:
                by_epoch.setdefault(e["epoch"], set()).add(
                    json.dumps(e["assignment"], sort_keys=True)
                )
    assert by_epoch and all(len(v) == 1 for v in by_epoch.values()), by_epoch


def test_first_epoch_equals_companion_plan_from_the_same_states(
    case_study_flight, tmp_path: Path
) -> None:
    _, reports, _ = case_study_flight
    first = {u: r["epoch_log"][0] for u, r in reports.items()}
    t_props = {t for e in first.values() for t in e["tables_t_propose_s"].values()}
    assert len(t_props) == 1, "members proposed different epoch starts"
    starts = {u: e["start"] for u, e in first.items()}
    (tmp_path / "starts.json").write_text(json.dumps(starts))
    proc = companion(
        "plan",
        str(MISSIONS / "case_study.toml"),
        "--starts",
        str(tmp_path / "starts.json"),
        "--json",
        str(tmp_path / "plan.json"),
    )
    assert proc.returncode == 0, proc.stderr
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["assignment"] == first["uav1"]["assignment"]
    t0 = first["uav1"]["t_start_s"]
    for u, r in reports.items():
        team = next(t for t in r["teams"] if t["epoch"] == first[u]["epoch"])
        assert team["tot_s"] - t0 == pytest.approx(plan["teams"][team["target"]]["tot_s"], abs=1e-6)


def test_every_team_arrives_together_on_the_radar_boundary(case_study_flight) -> None:
    # every team, the first plan's and each reassignment's after a strike; every member of the
    # team that flew a target crossed its boundary (the report's team: companion/run/report.py);
    # no miss is excused (flight_misses): a late, early, missing or dropped member fails
    _, reports, _ = case_study_flight
    mission = load_mission(MISSIONS / "case_study.toml")
    targets = build_report(mission, reports)["targets"]
    assert all(t["visited"] and t["members"] for t in targets.values()), targets
    assert flight_misses(targets, reports) == [], targets


def test_no_turn_rate_above_the_vehicles_limit_commanded_or_flown(case_study_flight) -> None:
    _, reports, _ = case_study_flight
    for u, r in reports.items():
        assert r["commanded_turn_rate_max_deg_s"] <= r["turn_rate_limit_deg_s"] + 1e-9
        flown = flown_turn_rate_max_deg_s(r["track"])
        assert 0.5 * r["turn_rate_limit_deg_s"] < flown <= 1.01 * r["turn_rate_limit_deg_s"], u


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
    assert codes == [0] * 4
    reports = _reports(tmp_path)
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
