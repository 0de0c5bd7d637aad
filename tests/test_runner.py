"""companion/run/runner.py: process supervision, report and recording, with real child processes.

The children are ``tests/runner_fake_fly.py`` (through the runner's ``--fly-cmd`` test hook)
and, in one test, the real bundled SITL. Vehicles given by ``--connect`` need no SITL.

The Ctrl-C tests start the runner as a terminal's foreground job has it, SIGINT at Python's
default (``CLI_CTRL_C``): a job a script starts in the background (``.ci/run &``) inherits
SIGINT ignored (POSIX), which Python keeps, so there the runner, like any program, is deaf to it.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from companion.cli import main as cli_main
from companion.log import recording_entities, uav_path, verify_recording
from companion.mission import load_mission
from companion.run.runner import (
    TEAM_TELEMETRY_HOST_HZ,
    RunConfig,
    fly_argv,
    free_tcp_ports,
    free_udp_base_port,
    run_mission,
    sensor_argv,
)

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "missions" / "case_study.toml"
FAKE = (sys.executable, str(ROOT / "tests" / "runner_fake_fly.py"))
UAVS = [u.id for u in load_mission(CASE).uavs]


def _alive(pid: int | None) -> bool:
    """True while ``pid`` runs (a zombie waiting for a reaper counts as gone)."""
    if pid is None:
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _wait_for(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _records(d: Path) -> dict[str, dict[str, Any]]:
    return {p.stem: json.loads(p.read_text()) for p in d.glob("*.json")}


@pytest.fixture
def fake(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Callable[[dict[str, str]], Path]:
    def setup(modes: dict[str, str]) -> Path:
        record = tmp_path / "record"
        record.mkdir(exist_ok=True)
        monkeypatch.setenv("FAKE_FLY_DIR", str(record))
        monkeypatch.setenv("FAKE_FLY_MODES", json.dumps(modes))
        monkeypatch.setenv("PYTHONPATH", str(ROOT))
        return record

    return setup


def _config(tmp_path: Path, **kw: Any) -> RunConfig:
    connect = {u: f"udpout:127.0.0.1:{9 + i}" for i, u in enumerate(UAVS)}
    base: dict[str, Any] = {
        "mission_path": CASE,
        "out_dir": tmp_path / "out",
        "connect": connect,
        "fly_cmd": FAKE,
        "grace_s": 1.0,
        "timeout_s": 120.0,
    }
    base.update(kw)
    return RunConfig(**base)


# the tests that read the module's one completed run share an xdist worker
_COMPLETED = pytest.mark.xdist_group("runner_completed")


@pytest.fixture(scope="module")
def completed(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunConfig, int, Path]:
    """One run where every (fake) fly completes its share of the targets."""
    tmp = tmp_path_factory.mktemp("completed")
    record = tmp / "record"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FAKE_FLY_DIR", str(record))
        mp.setenv("FAKE_FLY_MODES", json.dumps({"*": "complete"}))
        mp.setenv("PYTHONPATH", str(ROOT))
        config = _config(tmp)
        rc = run_mission(config, load_mission(CASE))
    return config, rc, record


@_COMPLETED
def test_every_vehicle_completing_exits_0_with_a_complete_report(completed: tuple) -> None:
    config, rc, _record = completed
    assert rc == 0
    report = json.loads((config.out_dir / "report.json").read_text())
    assert report["status"] == "complete"
    assert all(t["visited"] for t in report["targets"].values())
    assert set(report["vehicles"]) == set(UAVS)


@_COMPLETED
def test_the_merged_recording_has_the_world_and_every_vehicle(completed: tuple) -> None:
    config, _rc, _record = completed
    rrd = config.out_dir / "mission.rrd"
    verify_recording(rrd)
    recordings = recording_entities(rrd)
    assert len(recordings) == 1  # one recording id for every process
    entities = next(iter(recordings.values()))
    assert "/map/graph" in entities and "/map/targets/radar" in entities
    for uav in UAVS:
        assert uav_path(uav, "track") in entities
        assert uav_path(uav, "pose") in entities
    assert "/report" in entities and "/events/runner" in entities
    assert "/plots/arrival_spread_s/T1" in entities


@_COMPLETED
def test_fly_processes_get_a_full_loopback_zenoh_mesh_and_one_recording_id(
    completed: tuple,
) -> None:
    config, _rc, record = completed
    argvs = {u: r["argv"] for u, r in _records(record).items()}
    assert set(argvs) == set(UAVS)

    def opt(argv: list[str], name: str) -> list[str]:
        return [argv[i + 1] for i, a in enumerate(argv) if a == name]

    listens = {u: opt(a, "--zenoh-listen")[0] for u, a in argvs.items()}
    assert len(set(listens.values())) == len(UAVS)
    for u, argv in argvs.items():
        assert all(ep.startswith("tcp/127.0.0.1:") for ep in opt(argv, "--zenoh-connect"))
        assert set(opt(argv, "--zenoh-connect")) == set(listens.values()) - {listens[u]}
        assert opt(argv, "--mavlink") == [config.connect[u]]
    assert len({opt(a, "--recording-id")[0] for a in argvs.values()}) == 1


def test_a_crashing_fly_stops_every_other_process_and_exits_1(
    tmp_path: Path, fake: Callable
) -> None:
    record = fake({"uav2": "crash", "uav4": "stubborn", "*": "hang"})
    config = _config(tmp_path)
    assert run_mission(config, load_mission(CASE)) == 1
    records = _records(record)
    assert set(records) == set(UAVS)
    for uav, r in records.items():
        assert not _alive(r["pid"]), uav
        assert not _alive(r["grandchild"]), f"{uav}'s grandchild"
    report = json.loads((config.out_dir / "report.json").read_text())
    assert report["status"] == "incomplete"
    assert "uav2" in report["reason"] and "code 3" in report["reason"]


def test_the_timeout_stops_every_process_and_says_so(tmp_path: Path, fake: Callable) -> None:
    record = fake({"*": "hang"})
    config = _config(tmp_path, timeout_s=2.0)
    assert run_mission(config, load_mission(CASE)) == 1
    assert not any(_alive(r["pid"]) for r in _records(record).values())
    report = json.loads((config.out_dir / "report.json").read_text())
    assert report["reason"].startswith("timeout")


#: ``python -m companion.cli`` with SIGINT at Python's default handler (KeyboardInterrupt),
#: whatever the test process inherited
CLI_CTRL_C = [
    sys.executable, "-c",
    "import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "runpy.run_module('companion.cli', run_name='__main__', alter_sys=True)",
]  # fmt: skip


def test_sigint_to_the_runner_stops_every_child_and_grandchild(
    tmp_path: Path, fake: Callable
) -> None:
    record = fake({"uav1": "stubborn", "*": "hang"})
    out = tmp_path / "out"
    argv = [*CLI_CTRL_C, "run", str(CASE), "--out", str(out)]
    for i, u in enumerate(UAVS):
        argv += ["--connect", f"{u}=udpout:127.0.0.1:{9 + i}"]
    argv += ["--fly-cmd", " ".join(FAKE), "--grace-s", "1"]
    runner = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: len(_records(record)) == len(UAVS), 60.0, "every fake fly to start")
        runner.send_signal(signal.SIGINT)
        rc = runner.wait(timeout=60.0)
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
    assert rc == 1
    for uav, r in _records(record).items():
        assert not _alive(r["pid"]), uav
        assert not _alive(r["grandchild"]), f"{uav}'s grandchild"
    report = json.loads((out / "report.json").read_text())
    assert report["reason"] == "interrupted (Ctrl-C)"


@pytest.mark.slow
def test_the_bundled_sitl_is_started_for_unconnected_vehicles_and_stopped(
    tmp_path: Path, fake: Callable
) -> None:
    record = fake({"*": "complete"})
    connect = {"uav1": "udpout:127.0.0.1:9"}
    config = _config(tmp_path, connect=connect, speedup=5.0)
    assert run_mission(config, load_mission(CASE)) == 0
    urls = {u: r["argv"][r["argv"].index("--mavlink") + 1] for u, r in _records(record).items()}
    assert urls["uav1"] == "udpout:127.0.0.1:9"
    ports = sorted(int(urls[u].rsplit(":", 1)[1]) for u in UAVS[1:])
    assert all(urls[u].startswith("udpout:127.0.0.1:") for u in UAVS[1:])
    assert [b - a for a, b in zip(ports, ports[1:], strict=False)] == [10] * (len(ports) - 1)
    log = (config.out_dir / "logs" / "sitl.log").read_text()
    assert "SITL stopped at sim time" in log  # it shut down on SIGTERM, cleanly


def test_connect_with_an_unknown_vehicle_exits_2(tmp_path: Path) -> None:
    rc = cli_main(["run", str(CASE), "--out", str(tmp_path), "--connect", "nobody=udp:1.2.3.4:5"])
    assert rc == 2
    assert not (tmp_path / "report.json").exists()


def test_connect_without_a_url_exits_2(tmp_path: Path) -> None:
    assert cli_main(["run", str(CASE), "--out", str(tmp_path), "--connect", "uav1"]) == 2


def test_a_bad_mission_file_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission\n")
    assert cli_main(["run", str(bad), "--out", str(tmp_path / "out")]) == 2


def test_a_non_positive_speedup_exits_2(tmp_path: Path) -> None:
    assert cli_main(["run", str(CASE), "--out", str(tmp_path), "--speedup", "0"]) == 2


def test_fly_argv_carries_the_contracted_options() -> None:
    config = RunConfig(mission_path=CASE, out_dir=Path("o"), speedup=20.0)
    argv = fly_argv(["fly"], config, "uav3", "udpout:127.0.0.1:14570", 7001, [7002, 7003], "R")
    assert argv == [
        "fly",
        str(CASE),
        "--uav",
        "uav3",
        "--mavlink",
        "udpout:127.0.0.1:14570",
        "--zenoh-listen",
        "tcp/127.0.0.1:7001",
        "--zenoh-connect",
        "tcp/127.0.0.1:7002",
        "--zenoh-connect",
        "tcp/127.0.0.1:7003",
        "--out",
        "o",
        "--recording-id",
        "R",
        "--speedup",
        "20",
    ]


def test_a_large_team_on_one_host_shares_its_telemetry_budget() -> None:
    """Up to 8 vehicles keep the link's own cap; 20 share TEAM_TELEMETRY_HOST_HZ (10 each)."""
    config = RunConfig(mission_path=CASE, out_dir=Path("o"), speedup=4.0)
    url = "udpout:127.0.0.1:14570"
    small = fly_argv(["fly"], config, "uav1", url, 7000, list(range(7001, 7008)), "R")
    assert "--telemetry-max-host-hz" not in small
    big = fly_argv(["fly"], config, "uav1", url, 7000, list(range(7001, 7020)), "R",
                   extra=["--sysid", "1"])
    i = big.index("--telemetry-max-host-hz")
    assert float(big[i + 1]) == TEAM_TELEMETRY_HOST_HZ / 20 == 10.0
    assert big[-2:] == ["--sysid", "1"]


def test_a_lone_vehicle_flies_solo_without_zenoh_options() -> None:
    config = RunConfig(mission_path=CASE, out_dir=Path("o"))
    argv = fly_argv(["fly"], config, "uav1", "udpout:127.0.0.1:14550", 7001, [], "R")
    assert "--solo" in argv
    assert not any(a.startswith("--zenoh") for a in argv)


def test_free_ports_are_distinct_and_bindable() -> None:
    ports = free_tcp_ports(5)
    assert len(set(ports)) == 5
    base = free_udp_base_port(5)
    assert base > 0 and base + 40 < 65536


def test_children_die_with_the_runner_even_when_it_is_killed(
    tmp_path: Path, fake: Callable
) -> None:
    # SIGKILL leaves the runner no chance to clean up: PR_SET_PDEATHSIG must do it.
    record = fake({"*": "hang"})
    argv = [sys.executable, "-m", "companion.cli", "run", str(CASE), "--out", str(tmp_path / "o")]
    for i, u in enumerate(UAVS):
        argv += ["--connect", f"{u}=udpout:127.0.0.1:{9 + i}"]
    argv += ["--fly-cmd", " ".join(FAKE)]
    runner = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: len(_records(record)) == len(UAVS), 60.0, "every fake fly to start")
    finally:
        runner.kill()
        runner.wait()
    pids = [r["pid"] for r in _records(record).values()]
    _wait_for(lambda: not any(_alive(p) for p in pids), 10.0, "the orphans to exit")
    # their grandchildren are out of reach of the kernel hook (documented); clean them up here
    for r in _records(record).values():
        if _alive(r["grandchild"]):
            os.kill(r["grandchild"], signal.SIGKILL)


def test_serve_web_hosts_the_viewer_on_loopback_until_ctrl_c(
    tmp_path: Path, fake: Callable
) -> None:
    fake({"*": "complete"})
    out = tmp_path / "out"
    argv = [*CLI_CTRL_C, "run", str(CASE), "--out", str(out)]
    for i, u in enumerate(UAVS):
        argv += ["--connect", f"{u}=udpout:127.0.0.1:{9 + i}"]
    argv += ["--fly-cmd", " ".join(FAKE), "--serve-web"]
    log = tmp_path / "runner.out"
    with open(log, "wb") as f:
        runner = subprocess.Popen(argv, cwd=ROOT, stdout=f, stderr=subprocess.DEVNULL)
    try:
        found: list[str] = []

        def announced() -> bool:
            m = re.search(r"http://127\.0\.0\.1:(\d+)/\?url=", log.read_text())
            found[:] = [m.group(1)] if m else []
            return bool(m)

        _wait_for(announced, 60.0, "the viewer's address")

        def serving() -> bool:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{found[0]}/", timeout=1) as r:
                    return bool(r.status == 200)
            except OSError:
                return False

        _wait_for(serving, 30.0, "the web viewer to answer")
        runner.send_signal(signal.SIGINT)
        assert runner.wait(timeout=30.0) == 0
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
    assert not serving()


FAKE_SITL = (sys.executable, str(ROOT / "tests" / "runner_fake_sitl.py"))


def test_a_sitl_that_dies_before_it_is_ready_stops_the_run_with_exit_1(
    tmp_path: Path, fake: Callable, monkeypatch: pytest.MonkeyPatch
) -> None:
    record = fake({"*": "hang"})
    monkeypatch.setenv("FAKE_SITL_MODE", "die-early")
    config = _config(tmp_path, connect={}, sitl_cmd=FAKE_SITL)
    assert run_mission(config, load_mission(CASE)) == 1
    assert _records(record) == {}  # no fly was started
    report = json.loads((config.out_dir / "report.json").read_text())
    assert "SITL exited with code 5 before it was ready" in report["reason"]


def test_a_sitl_crash_mid_flight_stops_every_fly(
    tmp_path: Path, fake: Callable, monkeypatch: pytest.MonkeyPatch
) -> None:
    record = fake({"uav3": "stubborn", "*": "hang"})
    monkeypatch.setenv("FAKE_SITL_MODE", "die-later")
    config = _config(tmp_path, connect={}, sitl_cmd=FAKE_SITL)
    assert run_mission(config, load_mission(CASE)) == 1
    records = _records(record)
    assert set(records) == set(UAVS)
    assert not any(_alive(r["pid"]) or _alive(r["grandchild"]) for r in records.values())
    report = json.loads((config.out_dir / "report.json").read_text())
    assert report["reason"].startswith("the SITL exited with code 6")


@pytest.mark.parametrize(("extra", "airborne"), [((), True), (("--takeoff",), False)])
def test_the_bundled_sitl_starts_airborne_unless_takeoff_is_asked(
    tmp_path: Path,
    fake: Callable,
    monkeypatch: pytest.MonkeyPatch,
    extra: tuple[str, ...],
    airborne: bool,
) -> None:
    fake({"*": "complete"})
    argv_file = tmp_path / "sitl.argv"
    monkeypatch.setenv("FAKE_SITL_ARGV", str(argv_file))
    rc = cli_main(
        [
            "run",
            str(CASE),
            "--out",
            str(tmp_path / "out"),
            "--fly-cmd",
            " ".join(FAKE),
            "--sitl-cmd",
            " ".join(FAKE_SITL),
            *extra,
        ]
    )
    assert rc == 0
    args = argv_file.read_text().split()
    assert ("--airborne" in args) is airborne
    assert args[args.index("--vehicles") + 1] == str(len(UAVS))


def _popup_team(tmp_path: Path) -> Path:
    """missions/popup.toml flown by two vehicles (the fake fly needs a Zenoh team)."""
    import tomllib

    from tests.conftest import write_mission_variant

    src = ROOT / "missions" / "popup.toml"
    raw = tomllib.loads(src.read_text())
    uav2 = dict(raw["uav"][0], id="uav2", start_m=[-23000.0, -12000.0])
    return write_mission_variant(src, tmp_path / "popup2.toml", uav=[raw["uav"][0], uav2])


def test_a_popup_mission_runs_the_sensor_service_and_reports_its_detections(
    tmp_path: Path, fake: Callable
) -> None:
    record = fake({"*": "popups"})
    mission_path = _popup_team(tmp_path)
    connect = {"uav1": "udpout:127.0.0.1:9", "uav2": "udpout:127.0.0.1:10"}
    config = _config(tmp_path, mission_path=mission_path, connect=connect)
    assert run_mission(config, load_mission(mission_path)) == 0
    out = config.out_dir
    sensor_log = (out / "logs" / "sensor.log").read_text()
    assert "companion sensor: stopped" in sensor_log  # it ended cleanly on the runner's SIGTERM
    argvs = {u: r["argv"] for u, r in _records(record).items()}
    listens = {u: a[a.index("--zenoh-listen") + 1] for u, a in argvs.items()}
    sensor_ends = {
        a[i + 1] for a in argvs.values() for i, x in enumerate(a) if x == "--zenoh-connect"
    } - set(listens.values())
    assert len(sensor_ends) == 1  # every fly also connects to one more peer: the sensor
    report = json.loads((out / "report.json").read_text())
    assert set(report["popups"]) == {"P1", "P2"}
    for pid, p in report["popups"].items():
        assert p["detected"] and p["detected_by"] == "uav1" and p["reporter"] == "sensor", pid
        assert p["known_by"] == ["uav1"]
    assert json.loads((out / "sensor.json").read_text())["ended"] == "stopped"


def test_a_mission_without_popups_starts_no_sensor(completed: tuple) -> None:
    config, _rc, _record = completed
    assert not (config.out_dir / "logs" / "sensor.log").exists()
    report = json.loads((config.out_dir / "report.json").read_text())
    assert report["popups"] == {}


def test_a_lone_vehicle_with_a_sensor_flies_solo_and_connects_only_to_it() -> None:
    config = RunConfig(mission_path=CASE, out_dir=Path("o"))
    argv = fly_argv(
        ["fly"], config, "uav1", "udpout:127.0.0.1:14550", 7001, [], "R", sensor_port=7009
    )
    assert "--solo" in argv
    i = argv.index("--zenoh-listen")
    assert argv[i : i + 4] == [
        "--zenoh-listen",
        "tcp/127.0.0.1:7001",
        "--zenoh-connect",
        "tcp/127.0.0.1:7009",
    ]
    assert argv.count("--zenoh-connect") == 1


def test_sensor_argv_listens_on_loopback_and_writes_in_the_runs_folder() -> None:
    config = RunConfig(mission_path=CASE, out_dir=Path("o"), sensor_cmd=("sensor",))
    assert sensor_argv(config, 7009) == [
        "sensor",
        str(CASE),
        "--out",
        "o",
        "--zenoh-listen",
        "tcp/127.0.0.1:7009",
    ]


def test_a_crashing_sensor_stops_the_run_and_says_so(tmp_path: Path, fake: Callable) -> None:
    record = fake({"*": "hang"})
    mission_path = _popup_team(tmp_path)
    connect = {"uav1": "udpout:127.0.0.1:9", "uav2": "udpout:127.0.0.1:10"}
    crash = (sys.executable, "-c", "import sys; sys.exit(3)")
    config = _config(tmp_path, mission_path=mission_path, connect=connect, sensor_cmd=crash)
    assert run_mission(config, load_mission(mission_path)) == 1
    report = json.loads((config.out_dir / "report.json").read_text())
    assert "pop-up sensor" in report["reason"] and "code 3" in report["reason"]
    assert not any(_alive(r["pid"]) for r in _records(record).values())
