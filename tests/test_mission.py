"""Mission files: the shipped missions load; bad input is refused with file, field and value."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from companion.mission import MissionError, load_mission, mission_from_dict

ROOT = Path(__file__).resolve().parents[1]
CASE_STUDY = ROOT / "missions" / "case_study.toml"


@pytest.mark.parametrize("name", ["case_study", "popup", "small_plane"])
def test_shipped_missions_load(name: str) -> None:
    m = load_mission(ROOT / "missions" / f"{name}.toml")
    assert m.name == name
    assert m.uavs and m.targets


def test_case_study_matches_the_papers_fig1_counts() -> None:
    m = load_mission(CASE_STUDY)
    assert (len(m.uavs), len(m.targets), len(m.threats)) == (5, 6, 36)


def test_popup_mission_has_the_papers_two_popups() -> None:
    m = load_mission(ROOT / "missions" / "popup.toml")
    assert [p.position_m for p in m.popup_threats] == [[-15000.0, -2000.0], [-8000.0, 5000.0]]
    assert len(m.uavs) == 1 and len(m.targets) == 2


def test_defaults_fill_optional_tables() -> None:
    raw = _raw()
    del raw["planner"], raw["assignment"]
    m = mission_from_dict(raw)
    assert (m.planner.k, m.planner.kappa) == (10, 0.25)
    assert m.targets[0].priority == 1.0


def _raw() -> dict:
    return tomllib.loads(CASE_STUDY.read_text())


def _error(raw: dict) -> MissionError:
    with pytest.raises(MissionError) as info:
        mission_from_dict(raw, source="m.toml")
    return info.value


def test_unknown_key_names_its_path() -> None:
    raw = _raw()
    raw["uav"][1]["colour"] = "red"
    err = _error(raw)
    assert err.field == "uav[1].colour" and err.value == "red"
    assert "m.toml" in str(err) and "unknown field" in str(err)


def test_wrong_type_names_field_and_value() -> None:
    raw = _raw()
    raw["uav"][0]["speed_max_mps"] = "fast"
    err = _error(raw)
    assert err.field == "uav[0].speed_max_mps" and err.value == "fast"


def test_unit_out_of_range_is_refused() -> None:
    raw = _raw()
    raw["uav"][2]["turn_rate_max_deg_s"] = -3.0
    err = _error(raw)
    assert err.field == "uav[2].turn_rate_max_deg_s" and err.value == -3.0


def test_max_delay_defaults_to_fifteen_minutes() -> None:
    assert mission_from_dict(_raw()).intercept.max_delay_s == 900.0


@pytest.mark.parametrize("value", [-1.0, 1e6, "long"])
def test_bad_max_delay_names_file_field_and_value(value: object) -> None:
    raw = _raw()
    raw["intercept"]["max_delay_s"] = value
    err = _error(raw)
    assert err.field == "intercept.max_delay_s" and err.value == value
    assert str(err).startswith("m.toml: intercept.max_delay_s = ")


def test_duplicate_uav_id_is_refused() -> None:
    raw = _raw()
    raw["uav"][3]["id"] = raw["uav"][0]["id"]
    err = _error(raw)
    assert err.field == "uav[3].id" and "duplicate" in err.reason


def test_target_outside_region_is_refused() -> None:
    raw = _raw()
    raw["target"][4]["position_m"] = [90000.0, 0.0]
    err = _error(raw)
    assert err.field == "target[4].position_m" and err.value == [90000.0, 0.0]


def test_speed_min_above_speed_max_is_refused() -> None:
    raw = _raw()
    raw["uav"][0]["speed_min_mps"] = 200.0
    err = _error(raw)
    assert err.field == "uav[0].speed_min_mps" and "speed_max_mps" in err.reason


def test_equal_speed_limits_are_refused() -> None:
    raw = _raw()
    raw["uav"][1]["speed_min_mps"] = raw["uav"][1]["speed_max_mps"]
    assert _error(raw).field == "uav[1].speed_min_mps"


def test_missing_required_field_is_named() -> None:
    raw = _raw()
    del raw["target"][0]["radar_radius_m"]
    err = _error(raw)
    assert err.field == "target[0].radar_radius_m"


def test_malformed_toml_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission\nname = 1\n")
    with pytest.raises(MissionError) as info:
        load_mission(bad)
    assert str(bad) in str(info.value) and "malformed TOML" in str(info.value)


def test_cli_exits_2_and_writes_nothing_on_bad_mission(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        CASE_STUDY.read_text().replace("speed_min_mps = 90.0", "speed_min_mps = 190.0", 1)
    )
    out = tmp_path / "plan.json"
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "plan", str(bad), "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert (
        str(bad) in proc.stderr and "uav[0].speed_min_mps" in proc.stderr and "190.0" in proc.stderr
    )
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]


def test_random_mission_tool_writes_a_valid_mission(tmp_path: Path) -> None:
    out = tmp_path / "r.toml"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "random_mission.py"),
            "--seed",
            "3",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    m = load_mission(out)
    assert len(m.uavs) == 6 and len(m.targets) == 10
    half = 50000.0
    for u in m.uavs:  # every vehicle in the 20 km border band
        assert max(abs(u.start_m[0]), abs(u.start_m[1])) >= half - 20000.0
