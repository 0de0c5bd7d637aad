"""companion/run/report.py: the mission report from hand-made per-vehicle reports."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rich.console import Console

from companion.mission import Mission, mission_from_dict
from companion.run.report import (
    build_report,
    closest_approach,
    json_safe,
    print_tables,
    report_markdown,
    track_distance_m,
    track_turn_rate_max_rad_s,
)


def _mission() -> Mission:
    uav = {
        "heading_deg": 90.0,
        "altitude_m": 1000.0,
        "speed_min_mps": 20.0,
        "speed_max_mps": 40.0,
        "turn_rate_max_deg_s": 10.0,
    }
    return mission_from_dict(
        {
            "mission": {
                "name": "hand",
                "home": {"lat_deg": 40.0, "lon_deg": -111.0},
                "region_m": {
                    "east_min": -10e3,
                    "east_max": 10e3,
                    "north_min": -10e3,
                    "north_max": 10e3,
                },
            },
            "uav": [
                {"id": "a", "start_m": [-5e3, 0.0], **uav},
                {"id": "b", "start_m": [-5e3, 1e3], **uav},
                {"id": "c", "start_m": [-5e3, 2e3], **uav},
            ],
            "target": [
                {"id": "T1", "position_m": [5e3, 0.0], "radar_radius_m": 1e3},
                {"id": "T2", "position_m": [5e3, 5e3], "radar_radius_m": 1e3},
            ],
            "threat": [
                {"id": "R1", "position_m": [0.0, 300.0], "lethal_radius_m": 200.0},
                {"id": "R2", "position_m": [0.0, -3e3], "lethal_radius_m": 2000.0},
            ],
            "popup_threat": [
                {"id": "P1", "position_m": [0.0, 1e3 + 150.0], "detect_radius_m": 3e3},
            ],
        }
    )


def _straight(y_m: float, t_end_s: float = 100.0, n: int = 101) -> dict[str, list[float]]:
    t = np.linspace(0.0, t_end_s, n)
    return {
        "t_s": t.tolist(),
        "east_m": (-5e3 + 100.0 * t).tolist(),
        "north_m": np.full(n, y_m).tolist(),
        "heading_rad": np.zeros(n).tolist(),
    }


def _vehicle(uav: str, y_m: float, **kw: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "uav": uav,
        "status": "complete",
        "events": [{"t_s": 1.0, "kind": "start", "uav": uav}],
        "teams": [
            {"epoch": 1, "target": "T1", "members": ["a", "b"], "t_start_s": 2.0, "tot_s": 92.0},
        ],
        "arrivals_s": {},
        "track": _straight(y_m),
        "commanded_turn_rate_max_deg_s": 9.0,
        "replans": 0,
        "epochs": 1,
        "tracking": {"cross_track_max_m": 4.5, "cross_track_rms_m": 1.25},
        "clock": {"lead": {"p50_s": 0.001, "p90_s": 0.03, "max_s": 0.4, "windows": 400}},
    }
    doc.update(kw)
    return doc


@pytest.fixture
def vehicles() -> dict[str, dict[str, Any]]:
    return {
        "a": _vehicle("a", 0.0, arrivals_s={"T1": 91.8}),
        "b": _vehicle("b", 1e3, arrivals_s={"T1": 92.3}),
        "c": _vehicle(
            "c",
            2e3,
            teams=[
                {"epoch": 1, "target": "T2", "members": ["c"], "t_start_s": 2.0, "tot_s": 80.0},
                {"epoch": 2, "target": "T2", "members": ["c"], "t_start_s": 40.0, "tot_s": 85.0},
            ],
            arrivals_s={"T2": 85.4},
            replans=1,
        ),
    }


def test_spread_is_max_minus_min_of_the_team_members_arrivals(vehicles: dict) -> None:
    report = build_report(_mission(), vehicles)
    t1 = report["targets"]["T1"]
    assert t1["members"] == ["a", "b"]
    assert t1["arrivals_s"] == {"a": 91.8, "b": 92.3}
    assert t1["spread_s"] == pytest.approx(0.5)
    assert t1["tot_error_s"]["a"] == pytest.approx(-0.2)
    assert t1["visited"] is True


def test_a_targets_team_is_its_latest_epochs_plan(vehicles: dict) -> None:
    t2 = build_report(_mission(), vehicles)["targets"]["T2"]
    assert t2["epoch"] == 2
    assert t2["tot_s"] == 85.0
    assert t2["spread_s"] == 0.0


def test_a_plan_made_after_the_target_was_visited_is_not_its_team(vehicles: dict) -> None:
    # a and b crossed T1 at 91.8 / 92.3; c, not yet told, planned T1 in an epoch starting at
    # 95 (then heard of the visit and replanned): a and b are T1's team, not c
    late = {"epoch": 2, "target": "T1", "members": ["c"], "t_start_s": 95.0, "tot_s": 140.0}
    vehicles["c"]["teams"] = [*vehicles["c"]["teams"], late]
    t1 = build_report(_mission(), vehicles)["targets"]["T1"]
    assert t1["members"] == ["a", "b"] and t1["epoch"] == 1
    assert t1["missing"] == [] and t1["spread_s"] == pytest.approx(0.5)


def test_a_member_that_left_on_a_late_plan_is_dropped_not_missing(vehicles: dict) -> None:
    # b's epoch-1 plan came too late to make TOT* from where it was: it held instead (its
    # late_start event says so) and never crossed; a member without that evidence is missing
    vehicles["b"]["arrivals_s"] = {}
    missing = build_report(_mission(), vehicles)["targets"]["T1"]
    assert missing["missing"] == ["b"] and missing["dropped"] == []
    vehicles["b"]["events"] = [
        {"t_s": 10.0, "kind": "late_start", "uav": "b", "epoch": 1, "delay_s": 2.0, "flown": False}
    ]
    t1 = build_report(_mission(), vehicles)["targets"]["T1"]
    assert t1["members"] == ["a"] and t1["dropped"] == ["b"] and t1["missing"] == []
    assert t1["spread_s"] == 0.0
    vehicles["b"]["events"][0]["epoch"] = 2  # another epoch's late start: still missing here
    assert build_report(_mission(), vehicles)["targets"]["T1"]["missing"] == ["b"]


def test_planned_is_the_first_epoch_with_tot_from_its_start(vehicles: dict) -> None:
    planned = build_report(_mission(), vehicles)["planned"]
    assert planned["epoch"] == 1
    assert planned["assignment"] == {"a": "T1", "b": "T1", "c": "T2"}
    assert planned["teams"]["T1"]["tot_from_start_s"] == pytest.approx(90.0)
    assert planned["teams"]["T2"]["tot_s"] == 80.0


def test_planned_assignment_is_the_agreed_one_also_for_a_team_without_a_common_tot(
    vehicles: dict,
) -> None:
    # c was assigned T2 in epoch 1, but its team found no common TOT: it held (no team entry
    # for epoch 1); the first plan's assignment is still G*, as companion plan reports it
    vehicles["c"]["teams"] = vehicles["c"]["teams"][1:]
    assert build_report(_mission(), vehicles)["planned"]["assignment"]["c"] is None
    g = {"a": "T1", "b": "T1", "c": "T2"}
    for u in vehicles:
        vehicles[u]["epoch_log"] = [{"epoch": 1, "agreed": True, "assignment": g}]
    planned = build_report(_mission(), vehicles)["planned"]
    assert planned["assignment"] == g
    assert set(planned["teams"]) == {"T1"}


def test_every_target_visited_and_no_reason_is_complete(vehicles: dict) -> None:
    report = build_report(_mission(), vehicles)
    assert report["status"] == "complete"
    assert report["reason"] is None


def test_an_unvisited_target_makes_the_report_incomplete_with_its_name(vehicles: dict) -> None:
    vehicles["c"]["arrivals_s"] = {}
    report = build_report(_mission(), vehicles)
    assert report["status"] == "incomplete"
    assert "T2" in report["reason"]
    assert report["targets"]["T2"]["missing"] == ["c"]


def test_a_given_reason_makes_the_report_incomplete(vehicles: dict) -> None:
    report = build_report(_mission(), vehicles, reason="uav b's fly exited with code 3")
    assert report["status"] == "incomplete"
    assert report["reason"] == "uav b's fly exited with code 3"


def test_a_vehicle_without_a_report_is_listed_as_missing(vehicles: dict) -> None:
    del vehicles["b"]
    report = build_report(_mission(), vehicles)
    assert report["vehicles"]["b"]["status"] == "missing"
    assert report["targets"]["T1"]["missing"] == ["b"]


def test_closest_approach_and_lethal_margin_against_a_direct_computation(vehicles: dict) -> None:
    report = build_report(_mission(), vehicles)
    a, b = report["vehicles"]["a"], report["vehicles"]["b"]
    # a flies y = 0 from x = -5 km to 5 km: 300 m from R1, 3 km from R2 (lethal 2 km)
    assert a["closest_threat_id"] == "R1"
    assert a["closest_threat_m"] == pytest.approx(300.0)
    assert a["lethal_margin_m"] == pytest.approx(100.0)
    assert a["lethal_margin_t_s"] == pytest.approx(50.0)  # x = 0 at t = 50 s
    assert a["inside_lethal"] is False
    # b flies y = 1 km: 150 m from the pop-up P1 (lethal 500 m by default) -> inside
    assert b["closest_threat_id"] == "P1"
    assert b["closest_threat_m"] == pytest.approx(150.0)
    assert b["inside_lethal"] is True


def test_distance_and_flight_time_from_the_track(vehicles: dict) -> None:
    a = build_report(_mission(), vehicles)["vehicles"]["a"]
    assert a["distance_m"] == pytest.approx(10e3)
    assert a["flight_time_s"] == pytest.approx(100.0)
    assert a["turn_rate_limit_deg_s"] == 10.0
    assert a["max_commanded_turn_rate_deg_s"] == 9.0
    assert (a["cross_track_max_m"], a["cross_track_rms_m"]) == (4.5, 1.25)
    assert (a["clock_lead_p50_s"], a["clock_lead_p90_s"], a["clock_lead_max_s"]) == (
        0.001, 0.03, 0.4)


def test_events_of_every_vehicle_sorted_by_time_with_unknown_times_last(vehicles: dict) -> None:
    vehicles["a"]["events"].append({"t_s": float("nan"), "kind": "failed"})
    vehicles["b"]["events"].append({"t_s": 0.5, "kind": "guided"})
    report = build_report(_mission(), vehicles, extra_events=[{"t_s": 0.7, "kind": "runner"}])
    kinds = [(e["kind"], e.get("uav")) for e in report["events"]]
    assert kinds[:2] == [("guided", "b"), ("runner", None)]
    assert kinds[-1] == ("failed", "a")
    assert report["events"][-1]["t_s"] is None


def test_the_report_is_strict_json(vehicles: dict) -> None:
    vehicles["a"]["commanded_turn_rate_max_deg_s"] = float("nan")
    report = build_report(_mission(), vehicles)
    json.dumps(report, allow_nan=False)
    assert report["vehicles"]["a"]["max_commanded_turn_rate_deg_s"] is None


def test_tables_print_every_target_and_vehicle(vehicles: dict, tmp_path: Path) -> None:
    console = Console(record=True, width=200)
    print_tables(console, build_report(_mission(), vehicles))
    text = console.export_text()
    for word in ("T1", "T2", "a", "b", "c", "0.500", "complete"):
        assert word in text


def test_turn_rate_of_a_constant_rate_circle() -> None:
    t = np.arange(0.0, 60.0, 0.1)
    rate = math.radians(7.5)
    psi = np.angle(np.exp(1j * (0.3 + rate * t)))  # wrapped, as telemetry gives it
    assert track_turn_rate_max_rad_s(t, psi) == pytest.approx(rate, rel=1e-9)


def test_turn_rate_of_a_straight_track_is_zero() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    assert track_turn_rate_max_rad_s(t, np.full_like(t, 3.1)) == 0.0


def test_distance_of_an_empty_or_single_point_track_is_zero() -> None:
    assert track_distance_m(np.zeros(0), np.zeros(0)) == 0.0
    assert track_distance_m(np.ones(1), np.ones(1)) == 0.0


def _direct(track: np.ndarray, threat: np.ndarray) -> float:
    """Closest distance by a dense walk along each segment plus the exact vertex distances."""
    best = float(np.min(np.hypot(*(track - threat).T)))
    for p, q in zip(track[:-1], track[1:], strict=True):
        s = np.linspace(0.0, 1.0, 2001)[:, None]
        best = min(best, float(np.min(np.hypot(*((p + s * (q - p)) - threat).T))))
    return best


coords = st.floats(-1e4, 1e4, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(
    track=st.lists(st.tuples(coords, coords), min_size=1, max_size=8),
    threats=st.lists(st.tuples(coords, coords), min_size=1, max_size=4),
)
def test_closest_approach_matches_a_dense_direct_walk(
    track: list[tuple[float, float]], threats: list[tuple[float, float]]
) -> None:
    pts = np.asarray(track, dtype=float)
    c = np.asarray(threats, dtype=float)
    d = closest_approach(pts[:, 0], pts[:, 1], c)
    for i in range(len(c)):
        direct = _direct(pts, c[i])
        # the exact distance is never above the sampled one, and within one sample step of it
        step = max(float(np.max(np.hypot(*np.diff(pts, axis=0).T))) if len(pts) > 1 else 0, 1)
        assert d[i] <= direct + 1e-6
        assert d[i] >= direct - step / 2000.0 - 1e-6


def test_json_safe_turns_nan_and_numpy_into_plain_values() -> None:
    doc = json_safe({"a": np.float64("nan"), "b": np.arange(2), "c": (np.int64(3), np.bool_(1))})
    assert doc == {"a": None, "b": [0, 1], "c": [3, True]}


def test_report_markdown_has_a_row_per_target_and_vehicle(vehicles: dict) -> None:
    text = report_markdown(build_report(_mission(), vehicles))
    assert text.startswith("# hand: complete")
    for row in ("| T1 | a, b |", "| T2 | c |", "| a | complete |", "| c | complete |"):
        assert row in text


def test_tables_print_times_after_the_first_plans_start(vehicles: dict) -> None:
    report = build_report(_mission(), vehicles)
    assert report["time_origin_s"] == 2.0
    console = Console(record=True, width=200)
    print_tables(console, report)
    text = console.export_text()
    assert "a 89.80 (-0.20)" in text  # arrival 91.8 s, T0 = 2 s
    assert "90.00" in text  # planned TOT 92 s


def test_time_origin_falls_back_to_the_first_telemetry_sample(vehicles: dict) -> None:
    for doc in vehicles.values():
        doc["teams"] = []
        doc["track"]["t_s"] = [t + 5.0 for t in doc["track"]["t_s"]]
    vehicles["b"]["track"] = {"t_s": [], "east_m": [], "north_m": [], "heading_rad": []}
    assert build_report(_mission(), vehicles)["time_origin_s"] == 5.0


def test_popups_list_the_sensors_detection_and_who_knew_of_it(vehicles: dict) -> None:
    vehicles["b"]["popups_known"] = {"P1": [0.0, 1150.0]}
    sensor = {
        "source": "sensor",
        "popups": {
            "P1": {
                "detected": True,
                "observer": "c",
                "t_s": 21.5,
                "vehicle_m": [-2850.0, 2e3],
                "range_m": 3e3,
            }
        },
    }
    p = build_report(_mission(), vehicles, sensor=sensor)["popups"]["P1"]
    assert p == {
        "detected": True,
        "detected_by": "c",
        "t_s": 21.5,
        "vehicle_m": [-2850.0, 2e3],
        "range_m": 3e3,
        "reporter": "sensor",
        "position_m": [0.0, 1150.0],
        "known_by": ["b"],
    }


def test_popups_without_a_sensor_file_are_listed_undetected(vehicles: dict) -> None:
    p = build_report(_mission(), vehicles)["popups"]["P1"]
    assert (p["detected"], p["detected_by"], p["t_s"], p["known_by"]) == (False, None, None, [])


def test_tables_print_the_popups(vehicles: dict, tmp_path: Path) -> None:
    report = build_report(
        _mission(),
        vehicles,
        sensor={"source": "sensor", "popups": {"P1": {"detected": True, "observer": "c"}}},
    )
    console = Console(file=(tmp_path / "t.txt").open("w"), width=160)
    print_tables(console, report)
    console.file.close()
    text = (tmp_path / "t.txt").read_text()
    assert "pop-up threats" in text and "P1" in text


def test_a_target_no_table_reaches_is_named_with_its_reason(vehicles: dict) -> None:
    why = [{"uav": "a", "reason": "every path passes a keep-out", "threat": "S1"}]
    for doc in vehicles.values():
        doc.setdefault("epoch_log", []).append({"epoch": 99, "unreachable": {"T9": why}})
    report = build_report(_mission(), vehicles)
    assert report["unreachable"] == {"T9": why}
