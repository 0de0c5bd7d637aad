"""``companion run --arduplane``: its argument checks, the instance command line, and the
team's one time base (clock readings compared, offsets applied), without ArduPilot.

The flights on a real ArduPlane SITL are in ``tests/test_arduplane_flights.py`` (marker
``arduplane``).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.cli import main as cli_main
from companion.geometry import clear_heading_deg, run_clearance_m
from companion.link.clock import MissionClock
from companion.link.sequences import TAKEOFF_RUN_M
from companion.mission import load_mission
from companion.run import arduplane
from companion.run.runner import parse_offsets
from companion.run.team_clock import ClockWatch, max_disagreement_s
from tests.conftest import companion, flight_misses, write_mission_variant

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "small_plane_home.toml"


def _binary(tmp_path: Path, *, tree: bool = True, executable: bool = True) -> Path:
    """A stand-in ``build/sitl/bin/arduplane`` (writes a marker if it is ever run), with the
    stock ``Tools/autotest/models/plane.parm`` of its tree when ``tree``."""
    root = tmp_path / "ardupilot"
    binary = root / "build" / "sitl" / "bin" / "arduplane"
    binary.parent.mkdir(parents=True)
    binary.write_text(f"#!/bin/sh\ntouch {tmp_path / 'ran'}\n")
    binary.chmod(0o755 if executable else 0o644)
    if tree:
        parm = root / "Tools" / "autotest" / "models" / "plane.parm"
        parm.parent.mkdir(parents=True)
        parm.write_text("SIM_WIND_SPD 0\n")
    return binary


def _run(tmp_path: Path, *extra: str) -> int:
    return cli_main(["run", str(MISSION), "--out", str(tmp_path / "out"), *extra])


# -- argument checks ----------------------------------------------------------------------
def test_a_missing_arduplane_binary_exits_2_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _run(tmp_path, "--arduplane", str(tmp_path / "nope")) == 2
    err = capsys.readouterr().err
    assert "--arduplane" in err and "nope" in err and "no such file" in err


def test_a_binary_that_is_not_executable_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    binary = _binary(tmp_path, executable=False)
    assert _run(tmp_path, "--arduplane", str(binary)) == 2
    assert "not executable" in capsys.readouterr().err


def test_a_missing_defaults_file_exits_2_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    binary = _binary(tmp_path)
    rc = _run(tmp_path, "--arduplane", str(binary), "--arduplane-defaults", str(tmp_path / "x"))
    assert rc == 2
    err = capsys.readouterr().err
    assert "--arduplane-defaults" in err and str(tmp_path / "x") in err


def test_without_a_stock_plane_parm_the_defaults_option_is_required(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    binary = _binary(tmp_path, tree=False)
    assert _run(tmp_path, "--arduplane", str(binary)) == 2
    assert "--arduplane-defaults is required" in capsys.readouterr().err


def test_defaults_without_the_binary_exit_2(tmp_path: Path) -> None:
    assert _run(tmp_path, "--arduplane-defaults", str(MISSION)) == 2


def test_arduplane_and_connect_together_exit_2(tmp_path: Path) -> None:
    binary = _binary(tmp_path)
    assert _run(tmp_path, "--arduplane", str(binary), "--connect", "uav1=tcp:127.0.0.1:9") == 2


def test_the_stock_defaults_are_the_binarys_tree_plane_parm(tmp_path: Path) -> None:
    binary = _binary(tmp_path)
    got_binary, got_defaults = arduplane.check_arduplane(binary, None)
    assert got_binary == binary.resolve()
    assert got_defaults == (tmp_path / "ardupilot/Tools/autotest/models/plane.parm").resolve()


def test_the_binary_is_never_started_without_a_private_network_namespace(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def refuse() -> None:
        raise arduplane.NamespaceError("unshare(CLONE_NEWNET) failed: Operation not permitted")

    monkeypatch.setattr(arduplane, "enter_private_network", refuse)
    binary = _binary(tmp_path)
    assert _run(tmp_path, "--arduplane", str(binary)) == 2
    assert "private network namespace" in capsys.readouterr().err
    assert not (tmp_path / "ran").exists()
    assert not (tmp_path / "out" / "report.json").exists()


@pytest.mark.parametrize("text", ["1,x", "1", "1,2,3", "0,inf"])
def test_per_vehicle_offsets_must_be_one_finite_number_each(text: str) -> None:
    with pytest.raises(ValueError, match="--clock-offsets-s"):
        parse_offsets(text, 2, "--clock-offsets-s")


# -- the instance's command line -----------------------------------------------------------
def test_an_instance_is_started_as_a_multi_vehicle_arduplane_user_does() -> None:
    argv = arduplane.arduplane_argv(
        Path("/ap/arduplane"),
        [Path("/ap/plane.parm"), Path("/w/wind.parm")],
        instance=2,
        sysid=3,
        home=(-35.363262, 149.165237, 584.0),
        heading_deg=100.0,
        speedup=4.0,
        start_time_s=1797534000,
    )

    def value(opt: str) -> str:
        return argv[argv.index(opt) + 1]

    assert argv[0] == "/ap/arduplane"
    assert (value("-I"), value("--sysid"), value("--model"), value("--speedup")) == (
        "2", "3", "plane", "4",
    )
    assert value("--home") == "-35.3632620,149.1652370,584,100"
    assert value("--defaults") == "/ap/plane.parm,/w/wind.parm"
    assert value("--start-time") == "1797534000"
    assert value("--serial0") == "tcp:0"  # no wait: its clock starts with the instance
    assert (arduplane.mavlink_port(2), arduplane.probe_port(2)) == (5780, 5782)


# -- one time base -------------------------------------------------------------------------
def test_a_takeoff_run_into_a_keep_out_is_turned_to_the_nearest_clear_heading() -> None:
    # small_plane.toml: home is 412 m from the threat at (400, 100), whose keep-out is 380 m;
    # uav1 stands on heading 80 and uav2 on 100, both into it
    mission = load_mission(ROOT / "missions" / "small_plane.toml")
    keep_out = mission.keep_out_radii_m()
    for u in mission.uavs:
        before = run_clearance_m((0.0, 0.0), u.heading_deg, TAKEOFF_RUN_M,
                                 mission.threats_m(), keep_out)
        assert before.min() < 0.0, u.id
        heading = arduplane.takeoff_heading_deg(mission, u.id)
        after = run_clearance_m((0.0, 0.0), heading, TAKEOFF_RUN_M, mission.threats_m(),
                                keep_out)
        assert after.min() > 0.0, (u.id, heading)
        # nearest: every heading closer to the vehicle's own (5 deg steps) is blocked
        off = (heading - u.heading_deg + 180.0) % 360.0 - 180.0
        closer = [u.heading_deg + d for d in np.arange(-abs(off) + 5.0, abs(off), 5.0)]
        assert np.all(run_clearance_m((0.0, 0.0), closer, TAKEOFF_RUN_M, mission.threats_m(),
                                      keep_out).min(axis=1) <= 0.0), (u.id, heading)


def test_a_clear_takeoff_run_keeps_the_vehicles_heading(tmp_path: Path) -> None:
    # small_plane_home's nearest threat, at (900, 0), is 1080 m from a run 600 m north
    src = ROOT / "missions" / "small_plane_home.toml"
    raw = tomllib.loads(src.read_text())
    north = [dict(u, heading_deg=0.0) for u in raw["uav"]]
    mission = load_mission(write_mission_variant(src, tmp_path / "north.toml", uav=north))
    for u in mission.uavs:
        assert arduplane.takeoff_heading_deg(mission, u.id) == 0.0


def test_the_run_clearance_is_the_sampled_distance_to_each_circle() -> None:
    rng = np.random.default_rng(3)
    centers, radii = rng.uniform(-1000, 1000, (7, 2)), rng.uniform(50, 400, 7)
    heads = rng.uniform(0, 360, 11)
    got = run_clearance_m((20.0, -30.0), heads, 600.0, centers, radii)
    s = np.linspace(0.0, 600.0, 6001)
    for h, row in zip(heads, got, strict=True):
        pts = np.array([20.0, -30.0]) + s[:, None] * [math.sin(math.radians(h)),
                                                      math.cos(math.radians(h))]
        want = np.hypot(*(pts[:, None, :] - centers[None]).transpose(2, 0, 1)).min(0) - radii
        assert np.allclose(row, want, atol=0.2)


def test_no_clear_heading_from_inside_a_circle() -> None:
    assert clear_heading_deg((0.0, 0.0), 90.0, 600.0, np.array([[10.0, 0.0]]),
                             np.array([100.0])) is None
    assert clear_heading_deg((0.0, 0.0), 370.0, 600.0, np.zeros((0, 2)), np.zeros(0)) == 10.0


def test_clocks_that_agree_have_no_disagreement() -> None:
    same = [(h, 1000.0 + 4.0 * h) for h in (0.0, 1.0, 2.0, 3.0)]
    shifted = [(h + 0.5, 1000.0 + 4.0 * (h + 0.5)) for h in (0.0, 1.0, 2.0)]
    assert max_disagreement_s({"a": same, "b": shifted}) == pytest.approx(0.0, abs=1e-9)


def test_a_constant_offset_between_members_is_their_disagreement() -> None:
    a = [(h, 4.0 * h) for h in (0.0, 1.0, 2.0, 3.0)]
    b = [(h + 0.3, 4.0 * (h + 0.3) + 0.85) for h in (0.0, 1.0, 2.0)]
    assert max_disagreement_s({"a": a, "b": b}) == pytest.approx(0.85)


def test_a_drift_is_measured_at_its_largest() -> None:
    a = [(h, 4.0 * h) for h in range(11)]
    b = [(h + 0.5, 3.9 * (h + 0.5)) for h in range(10)]
    assert max_disagreement_s({"a": a, "b": b}) == pytest.approx(0.1 * 9.5)  # b: to 9.5 s


def test_readings_that_never_overlap_in_host_time_give_none() -> None:
    a = [(0.0, 0.0), (1.0, 4.0)]
    b = [(5.0, 20.0), (6.0, 24.0)]
    assert max_disagreement_s({"a": a, "b": b}) is None
    assert max_disagreement_s({"a": a}) is None


def test_the_watch_keeps_only_new_finite_readings() -> None:
    watch = ClockWatch()
    watch.add("a", {"clock": {"host_s": 1.0, "mission_s": 4.0}})
    watch.add("a", {"clock": {"host_s": 1.0, "mission_s": 4.0}})  # the same file re-read
    watch.add("a", {"clock": {"host_s": 2.0, "mission_s": math.nan}})
    watch.add("a", {"t_s": 3.0})  # a status without a clock reading
    watch.add("a", {"clock": {"host_s": "x", "mission_s": 1.0}})
    assert watch.readings == {"a": [(1.0, 4.0)]}
    assert watch.report({"a": 0.0}, "test")["offsets_s"] == {"a": 0.0}


def test_the_mission_clock_adds_its_offset_to_the_unix_time_only() -> None:
    host = [10.0]
    clock = MissionClock(lambda: host[0], offset_s=-0.85)
    clock.observe_system_time(1_797_534_000_000_000, 20_000, host_s=10.0)
    assert clock.now() == pytest.approx(1_797_534_000.0 - 0.85)
    assert clock.to_unix_s(21_000) == pytest.approx(1_797_534_001.0 - 0.85)
    assert clock.to_boot_s(clock.now()) == pytest.approx(20.0)
    assert clock.boot_s() == pytest.approx(20.0)


# -- one time base, flown on the bundled SITL -------------------------------------------------
def _fly_bundled(tmp_path: Path, *extra: str) -> dict[str, Any]:
    """missions/small_plane.toml on the bundled SITL (PX4 flavour, airborne, speed-up 10),
    unpaced: the disagreement is measured by interpolating each member's clock between
    readings about a second apart, and a paced SITL's holds (sim time still for a moment)
    bend that line by a few tenths of a second at speed-up 10."""
    out = tmp_path / "out"
    done = companion("run", str(ROOT / "missions" / "small_plane.toml"), "--pace-wall-s", "0",
                     "--speedup", "10", "--out", str(out), "--timeout-s", "240", *extra)
    report: dict[str, Any] = json.loads((out / "report.json").read_text())
    assert done.returncode == 0, (report.get("reason"), done.stderr[-2000:])
    return report


@pytest.mark.slow
def test_the_report_measures_clocks_that_disagree(tmp_path: Path) -> None:
    report = _fly_bundled(tmp_path, "--sitl-clock-offsets-s", "0,1.5")
    assert report["clock"]["max_disagreement_s"] == pytest.approx(1.5, abs=0.1)


@pytest.mark.slow
def test_clock_offsets_put_the_team_back_on_one_time_base(tmp_path: Path) -> None:
    report = _fly_bundled(tmp_path, "--sitl-clock-offsets-s", "0,1.5",
                          "--clock-offsets-s", "0,-1.5")
    assert report["clock"]["max_disagreement_s"] < 0.1
    assert report["clock"]["offsets_s"] == {"uav1": 0.0, "uav2": -1.5}
    vehicles = {p.stem: json.loads(p.read_text())
                for p in (tmp_path / "out" / "vehicles").glob("uav*[0-9].json")}
    assert flight_misses(report["targets"], vehicles) == []


def test_latest_is_the_newest_autopilot_sample_not_an_extrapolation() -> None:
    host = [10.0]
    clock = MissionClock(lambda: host[0], offset_s=0.5)
    assert clock.latest() is None
    clock.observe_system_time(1_797_534_000_000_000, 20_000, host_s=10.0)
    host[0] = 13.0  # the autopilot went quiet (a stall): the reading stays where it was
    assert clock.latest() == pytest.approx((10.0, 1_797_534_000.5))


def test_the_clock_reading_the_runner_compares_is_the_least_delayed_sample() -> None:
    """Samples of a 1:1 autopilot clock, the newest received 40 ms late by a busy host: the
    reading is a sample that came on time, on the autopilot's line, not the late one."""
    clock = MissionClock(lambda: 20.0)
    assert clock.least_delayed() is None
    for k in range(10):  # boot 0.1 k s, received at host 10 + 0.1 k s; the last 40 ms late
        clock.observe_boot(100 * k, host_s=10.0 + 0.1 * k + (0.04 if k == 9 else 0.0))
    assert clock.latest() == pytest.approx((10.94, 0.9))  # the newest is the late one
    reading = clock.least_delayed()
    assert reading is not None and reading[0] < 10.9
    assert reading[1] - reading[0] == pytest.approx(-10.0, abs=1e-9)  # on the true line


def test_a_fly_on_the_ground_facing_a_keep_out_warns_with_a_clear_heading(caplog) -> None:
    from types import SimpleNamespace

    from companion.vehicle.agent import Agent

    agent = Agent.__new__(Agent)  # only the check: no link, no team
    agent.mission, agent.me = load_mission(ROOT / "missions" / "small_plane.toml"), "uav1"
    events: list[tuple[str, dict[str, Any]]] = []
    agent._event = lambda kind, **f: events.append((kind, f))  # type: ignore[method-assign]
    facing = SimpleNamespace(heading_rad=math.radians(90.0 - 80.0), east_m=0.0, north_m=0.0)
    with caplog.at_level("WARNING"):
        agent._check_takeoff_run(facing)
    assert events == [("takeoff_run", {"heading_deg": 80.0, "threat": "threat3",
                                       "clear_heading_deg": 145.0})]
    assert "threat3's keep-out" in caplog.text and "clear heading: 145 deg" in caplog.text
    away = SimpleNamespace(heading_rad=math.radians(90.0 - 145.0), east_m=0.0, north_m=0.0)
    agent._check_takeoff_run(away)
    assert len(events) == 1
