"""End to end: ``companion run`` flies whole missions on the bundled SITL (issue 8's proof).

Each module fixture runs one real mission (SITL + one ``companion fly`` per vehicle + Zenoh on
loopback) at a speed-up that keeps the suite reasonable, then the tests read its
``report.json``, ``mission.rrd`` and compare with ``companion plan``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from companion.log import recording_entities, uav_path, verify_recording
from companion.mission import load_mission
from tests.conftest import (
    PNG_MAGIC,
    assignments_by_epoch,
    flight_misses,
    flown_turn_rate_max_deg_s,
    load_tool,
)

# one xdist worker runs every team flight of the suite, one at a time (each flies five
# companions and the SITL: two at once on two cores measured the host, not the product)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("flights")]

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "missions" / "case_study.toml"
POPUP = ROOT / "missions" / "popup.toml"
SPEEDUP = 20.0
TIMEOUT_S = 420.0


def _run(mission: Path, out: Path, *extra: str) -> tuple[int, dict[str, Any], str]:
    argv = [
        sys.executable,
        "-m",
        "companion.cli",
        "run",
        str(mission),
        "--out",
        str(out),
        "--speedup",
        format(SPEEDUP, "g"),
        "--timeout-s",
        format(TIMEOUT_S, "g"),
        *extra,
    ]
    proc = subprocess.run(
        argv, cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT_S + 120, check=False
    )
    report_path = out / "report.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else {}
    return proc.returncode, report, proc.stdout + proc.stderr


@pytest.fixture(scope="module", params=["px4", "ardupilot"])
def case_run(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp(f"case_{request.param}")
    rc, report, text = _run(CASE, out, "--flavor", request.param)
    return request.param, rc, report, text, out


@pytest.fixture(scope="module")
def popup_run(tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("popup")
    rc, report, text = _run(POPUP, out)
    return rc, report, text, out


def _plan_from(starts: dict[str, Any], tmp: Path) -> dict[str, Any]:
    """``companion plan`` on the case study from the given vehicle states."""
    (tmp / "starts.json").write_text(json.dumps(starts))
    out = tmp / "plan.json"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "plan",
            str(CASE),
            "--json",
            str(out),
            "--starts",
            str(tmp / "starts.json"),
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=120,
    )
    return dict(json.loads(out.read_text()))


def test_case_study_visits_every_target_and_exits_0(case_run: Any) -> None:
    flavor, rc, report, text, _out = case_run
    assert rc == 0, f"{flavor}: {report.get('reason')}\n{text[-3000:]}"
    assert report["status"] == "complete"
    assert all(t["visited"] for t in report["targets"].values())


def test_case_study_every_team_arrives_within_one_second(case_run: Any) -> None:
    # Every team, the first plan's (the paper's Figs. 17-18) and those of the reassignments
    # after each strike, whose members start next to the target just struck, often with a
    # U-turn: each member's trajectory keeps the length its TOT was planned on at any speed.
    # No miss is excused: a spread or an arrival error of 1 s or more, a member missing or
    # dropped fails (flight_misses).
    flavor, _rc, report, _text, out = case_run
    assert flight_misses(report["targets"], _vehicles(out)) == [], (flavor, report["targets"])


def test_case_study_no_companion_clock_ran_ahead_of_its_autopilot(case_run: Any) -> None:
    # at speed-up 20 the SITL holds its time for overdue setpoints, hundreds of times on a
    # busy host: a clock that kept its pre-hold line ran ahead by 0.47 s at p50 (of 0.25 s
    # windows' least leads, one core busy), and a team once arrived 1.6 s early. Each fly
    # measures its clock against its autopilot's stamps (MissionClock.lead): 0.001-0.004 s
    # at p50 now. Its p90 and max are left out: the ArduPilot flavour's messages come
    # ~30 ms (host, 0.6 s of its time) apart at this speed-up, so a hold between two shows
    # as a lead until the next ones confirm it (p90 0.13-0.34 s), and a SITL starved by its
    # host runs slower than any clock can foresee (max 0.6-1.7 s, at the first plan)
    flavor, _rc, report, _text, _out = case_run
    leads = {u: v["clock_lead_p50_s"] for u, v in report["vehicles"].items()}
    assert all(p50 is not None and p50 < 0.1 for p50 in leads.values()), (
        flavor, leads, report["sitl"])


def _vehicles(out: Path) -> dict[str, Any]:
    return {
        p.stem: json.loads(p.read_text())
        for p in (out / "vehicles").glob("*.json")
        if not p.name.endswith(".status.json")
    }


def test_case_study_every_vehicle_agrees_on_every_epoch(case_run: Any) -> None:
    # each companion decided on its own; every member of an agreed epoch holds the same G*
    flavor, _rc, _report, _text, out = case_run
    by_epoch = assignments_by_epoch(_vehicles(out).values())
    assert by_epoch and all(len(g) == 1 for g in by_epoch.values()), (flavor, by_epoch)


def test_case_study_no_turn_rate_above_the_limit_commanded_or_flown(case_run: Any) -> None:
    flavor, _rc, report, _text, out = case_run
    vehicles = _vehicles(out)
    for uav, v in report["vehicles"].items():
        cmd = v["max_commanded_turn_rate_deg_s"]
        assert cmd is not None and cmd <= v["turn_rate_limit_deg_s"] + 1e-9, (flavor, uav, v)
        flown = flown_turn_rate_max_deg_s(vehicles[uav]["track"])
        # the turns were flown (a track that never turns would pass the bound trivially)
        assert 0.5 * v["turn_rate_limit_deg_s"] < flown <= 1.01 * v["turn_rate_limit_deg_s"], (
            flavor, uav, flown)


def test_case_study_no_vehicle_inside_a_lethal_radius(case_run: Any) -> None:
    flavor, _rc, report, _text, _out = case_run
    for uav, v in report["vehicles"].items():
        assert v["inside_lethal"] is False, (flavor, uav, v["lethal_margin_threat_id"])


def test_case_study_planned_values_equal_companion_plan(case_run: Any, tmp_path: Path) -> None:
    # the first plan starts where the vehicles are at its start (they held an orbit while the
    # team gathered): companion plan from those same states must give the same plan
    flavor, _rc, report, _text, _out = case_run
    planned = report["planned"]
    assert set(planned["starts"]) == set(report["vehicles"]), flavor
    plan_json = _plan_from(planned["starts"], tmp_path)
    assert planned["assignment"] == plan_json["assignment"], flavor
    for tid, team in plan_json["teams"].items():
        if team["tot_s"] is None:
            continue
        mine = planned["teams"][tid]
        assert mine["members"] == sorted(team["members"]), (flavor, tid)
        assert mine["tot_from_start_s"] == pytest.approx(team["tot_s"], abs=1e-6), (flavor, tid)


def test_case_study_recording_has_every_vehicle(case_run: Any) -> None:
    _flavor, _rc, _report, _text, out = case_run
    rrd = out / "mission.rrd"
    verify_recording(rrd)
    recordings = recording_entities(rrd)
    assert len(recordings) == 1
    entities = next(iter(recordings.values()))
    for u in load_mission(CASE).uavs:
        for leaf in ("pose", "track", "path", "trajectory"):
            assert uav_path(u.id, leaf) in entities, (u.id, leaf)


def test_plot_run_draws_the_run_from_its_report_alone(case_run: Any, tmp_path: Path) -> None:
    # the README's figure command: the report names the mission file it flew
    flavor, _rc, report, _text, out = case_run
    assert report["mission_file"] == str(CASE.resolve()), flavor
    png = tmp_path / "run.png"
    subprocess.run(
        [sys.executable, "tools/plot_run.py", str(out), "--out", str(png)],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=120,
    )
    assert png.read_bytes().startswith(PNG_MAGIC)


def test_popup_both_threats_detected_replanned_and_second_target_reached(popup_run: Any) -> None:
    rc, report, text, _out = popup_run
    assert rc == 0, f"{report.get('reason')}\n{text[-3000:]}"
    v = report["vehicles"]["uav1"]
    assert v["popups_detected"] == ["P1", "P2"]
    assert v["replans"] >= 2
    assert report["targets"]["T2"]["visited"]
    assert report["targets"]["T1"]["visited"]


def test_popup_sensor_service_detected_both_and_the_vehicle_heard_them(popup_run: Any) -> None:
    """The runner's sensor service (not the companion) saw uav1 enter both detection circles,
    and its reports reached uav1 (the lone vehicle flies --solo with Zenoh to hear them)."""
    _rc, report, text, out = popup_run
    mission = load_mission(POPUP)
    for p, pid in zip(mission.popup_threats, mission.popup_ids(), strict=True):
        got = report["popups"][pid]
        assert got["detected"] and got["detected_by"] == "uav1", f"{pid}\n{text[-2000:]}"
        assert got["reporter"] == "sensor" and got["known_by"] == ["uav1"]
        # reported where the track entered the circle: about detect_radius_m from the pop-up
        assert abs(got["range_m"] - p.detect_radius_m) < 1.0
    assert "companion sensor:" in (out / "logs" / "sensor.log").read_text()


def test_popup_new_path_avoids_the_popups(popup_run: Any) -> None:
    _rc, report, _text, out = popup_run
    mission = load_mission(POPUP)
    v = report["vehicles"]["uav1"]
    assert v["inside_lethal"] is False
    # closest approach to each pop-up, from the flown track, outside its lethal circle
    doc = json.loads((out / "vehicles" / "uav1.json").read_text())
    from companion.run.report import closest_approach

    track = doc["track"]
    for p, pid in zip(mission.popup_threats, mission.popup_ids(), strict=True):
        d = closest_approach(track["east_m"], track["north_m"], [p.position_m])[0]
        assert d > p.lethal_radius_m, pid
    kinds = [e["kind"] for e in report["events"]]
    assert kinds.count("popup_detected") >= 2


def test_bench_epochs_replays_every_epoch_of_the_popup_flight(popup_run: Any, capsys: Any) -> None:
    """tools/bench_epochs.py rebuilds the flight's epochs from the vehicles' logs and times
    their assignment with a baseline commit and this tree: the same G* with both, and the
    G* the team agreed in flight; with ``stages``, every member's table and every team
    member's message too, the same with both."""
    _rc, _report, _text, out = popup_run
    load_tool("tools/random_mission.py")
    load_tool("tools/bench_planning.py")
    rows, stages = load_tool("tools/bench_epochs.py").main(
        [out], baseline="2ed2f40", reps=1, stages=True
    )
    agreed = {
        e["epoch"]
        for path in (out / "vehicles").glob("uav?.json")
        for e in json.loads(path.read_text())["epoch_log"]
        if e.get("agreed")
    }
    assert [r["epoch"] for r in rows] == sorted(agreed) and len(rows) >= 3
    for r in rows:
        base, new = r["baseline 2ed2f40"], r["this tree"]
        assert base["assigned"] == new["assigned"] == r["flown"], r["epoch"]
        assert new["ms"] > 0.0
    member_epochs = sum(
        e["epoch"] in agreed
        for path in (out / "vehicles").glob("uav?.json")
        for e in json.loads(path.read_text())["epoch_log"]
    )
    assert len(stages["table"]["this tree"]) == member_epochs
    assert stages["team_message"]["this tree"], "no member of a team replayed"
    for figures in stages.values():
        calls = len(figures["this tree"])
        assert len(figures["baseline 2ed2f40"]) == calls
        assert figures["same"] == calls
        assert all(ms > 0.0 for ms in figures["this tree"])
    text = capsys.readouterr().out
    assert "same G*" in text and "outputs" in text


def test_every_agreed_epoch_reports_where_its_wall_time_went(case_run: Any) -> None:
    """The ``plan`` event's ``phase_s``: the own table, then each phase of the team's
    negotiation (planning included); together no more than the epoch's wall time."""
    _flavor, _rc, report, _text, _out = case_run
    plans = [e for e in report["events"] if e.get("kind") == "plan" and e.get("agreed")]
    assert plans
    for e in plans:
        phases = e["phase_s"]
        assert {"table", "tables", "assignment"} <= phases.keys(), e
        assert all(v >= 0.0 for v in phases.values()), e
        assert sum(phases.values()) <= e["wall_s"] + 1e-3, e


def test_every_agreed_epoch_reports_what_it_cost_in_cpu(case_run: Any) -> None:
    """The ``plan`` event's ``cpu_s``: the epoch thread's CPU (no more than the epoch's
    wall time) and the planning worker's per stage the epoch called (its table at least)."""
    _flavor, _rc, report, _text, _out = case_run
    plans = [e for e in report["events"] if e.get("kind") == "plan" and e.get("agreed")]
    assert plans
    for e in plans:
        cpu = e["cpu_s"]
        assert 0.0 < cpu["epoch_thread"] <= e["wall_s"], e
        assert cpu["table"] > 0.0, e
        assert set(cpu) <= {"epoch_thread", "table", "assignment", "team_message", "team"}, e
    assert any(e["cpu_s"].get("assignment", 0.0) > 0.0 for e in plans)


def test_a_target_too_close_to_plan_for_after_a_strike_is_flown_out_of_then_struck(
    tmp_path: Path,
) -> None:
    """missions/close_targets.toml: T2 is 820 m from T1; after T1 the vehicle is within
    T2's radar radius plus two turn diameters, where no attack can be planned. It flies out
    (an ``egress`` event), plans again and strikes T2 (the mission ended with T2 open
    before the egress)."""
    rc, report, text = _run(ROOT / "missions" / "close_targets.toml", tmp_path)
    assert rc == 0, text[-3000:]
    assert report["status"] == "complete"
    t1, t2 = report["targets"]["T1"], report["targets"]["T2"]
    assert t1["visited"] and t2["visited"]
    egress = [e for e in report["events"] if e.get("kind") == "egress"]
    assert egress and egress[0]["away_from"] == "T2"
    assert t1["visited_s"] < egress[0]["t_s"] < t2["visited_s"]
    assert max(abs(e) for e in t2["tot_error_s"].values()) < 1.0
