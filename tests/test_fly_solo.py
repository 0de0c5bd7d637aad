"""``companion fly --solo`` against the bundled SITL over real loopback UDP."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.mission import load_mission
from tests.conftest import MISSIONS, companion, sitl_for_mission, write_mission_variant

pytestmark = pytest.mark.slow


def _fly(mission: Path, out: Path, url: str, *extra: str) -> dict:
    proc = companion(
        "fly",
        str(mission),
        "--uav",
        "uav1",
        "--mavlink",
        url,
        "--solo",
        "--speedup",
        "20",
        "--out",
        str(out),
        *extra,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / "vehicles" / "uav1.json").read_text())


def test_solo_flight_arrives_on_the_radar_boundary_at_the_planned_tot(tmp_path: Path) -> None:
    mission = write_mission_variant(
        MISSIONS / "popup.toml", tmp_path / "m.toml", drop=("popup_threat",)
    )
    with sitl_for_mission(mission, speedup=20.0) as sitl:
        report = _fly(mission, tmp_path / "out", sitl.endpoints[0].udp_url)
    m = load_mission(mission)
    assert report["status"] == "complete"
    assert set(report["arrivals_s"]) == {t.id for t in m.targets}
    planned = {team["target"]: team["tot_s"] for team in report["teams"]}  # last plan per target
    for target, t_arr in report["arrivals_s"].items():
        assert abs(t_arr - planned[target]) < 1.0, (target, t_arr - planned[target])
    assert report["commanded_turn_rate_max_deg_s"] <= m.uavs[0].turn_rate_max_deg_s + 1e-9
    assert report["tracking"]["cross_track_max_m"] >= 0.0
    # the flown track really ends each leg on the target's radar boundary
    track = report["track"]
    e, n = np.asarray(track["east_m"]), np.asarray(track["north_m"])
    for t in m.targets:
        closest = np.min(np.hypot(e - t.position_m[0], n - t.position_m[1]))
        assert closest <= t.radar_radius_m + 50.0


def test_solo_flight_replans_around_both_popups(tmp_path: Path) -> None:
    mission = MISSIONS / "popup.toml"
    with sitl_for_mission(mission, speedup=20.0) as sitl:
        report = _fly(mission, tmp_path / "out", sitl.endpoints[0].udp_url)
    kinds = [e["kind"] for e in report["events"]]
    assert kinds.count("popup_detected") == 2
    assert set(report["popups_known"]) == {"P1", "P2"}
    assert report["replans"] >= 3  # two pop-ups, then the second target
    m = load_mission(mission)
    # after each detection the plan avoids the pop-up's lethal circle
    e, n = np.asarray(report["track"]["east_m"]), np.asarray(report["track"]["north_m"])
    for p in m.popup_threats:
        assert np.min(np.hypot(e - p.position_m[0], n - p.position_m[1])) > p.lethal_radius_m
    assert math.isfinite(report["arrivals_s"]["T2"])
