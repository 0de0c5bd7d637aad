"""companion/log.py: real .rrd files, checked with the rerun CLI (verify, merge, print)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.epoch.plan import threat_graph
from companion.log import (
    MissionLog,
    RecordingError,
    coordination_strips,
    merge_recordings,
    recording_entities,
    recording_rows,
    rerun_cli,
    uav_path,
    verify_recording,
)
from companion.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[1]
RID = "test-recording-1"


@pytest.fixture(scope="module")
def mission() -> Mission:
    return load_mission(ROOT / "missions" / "popup.toml")


def _fly(log: MissionLog, uav: str, n_poses: int = 250) -> None:
    """Every per-vehicle call once, and ``n_poses`` poses/scalars at 10 Hz."""
    paths = [np.array([[0.0, 0.0], [5e3, 5e3]]), np.array([[0.0, 0.0], [1e3, 4e3], [5e3, 5e3]])]
    log.candidates(uav, "T1", paths, 0.0)
    log.chosen_path(uav, "T1", paths[0], 0.0)
    log.trajectory(uav, np.linspace(0, 5e3, 50), np.linspace(0, 5e3, 50), 0.0)
    log.assignment({uav: "T1", "other": None}, 1.5, 0.0)
    log.team("T1", [uav], 60.0, {uav: [[40.0, 70.0, 9e3, 8e3]]}, 0.0)
    log.popup("P1", [-15e3, -2e3], 600.0, 12.5)
    for i in range(n_poses):
        t = 0.1 * i
        log.pose(uav, t, 100.0 * t, 50.0 * t, 0.3)
        log.scalars(uav, t, cross_track_m=np.sin(t), turn_rate_deg_s=2.0)
    log.event(3.0, f"{uav} reached T1")


def _write(path: Path, uav: str, **kw: object) -> Path:
    with MissionLog(path, recording_id=RID, process_name=uav, **kw) as log:  # type: ignore[arg-type]
        _fly(log, uav)
    return path


def test_a_file_with_every_call_passes_rerun_rrd_verify(tmp_path: Path, mission: Mission) -> None:
    path = tmp_path / "all.rrd"
    graph = threat_graph(mission, mission.threats_m())
    with MissionLog(path, recording_id=RID, process_name="uav1") as log:
        log.world(mission, graph.nodes_m[graph.edges])
        _fly(log, "uav1")
    verify_recording(path)


def test_every_vehicle_entity_is_read_back_under_the_given_recording_id(tmp_path: Path) -> None:
    path = _write(tmp_path / "uav1.rrd", "uav1")
    entities = recording_entities(path)
    assert list(entities) == [RID]
    for leaf in ("candidates/T1", "path", "trajectory", "track", "pose"):
        assert uav_path("uav1", leaf) in entities[RID]
    assert "Arrows2D:vectors" in entities[RID][uav_path("uav1", "pose")]
    for entity in ("/plots/cross_track_m/uav1", "/plots/turn_rate_deg_s/uav1", "/events/uav1"):
        assert entity in entities[RID]
    assert {"/assignment", "/teams/T1", "/coordination/T1/uav1", "/coordination/T1/tot"} <= set(
        entities[RID]
    )
    assert "/map/threats/popup/P1" in entities[RID]


def test_world_logs_region_threats_targets_and_graph(tmp_path: Path, mission: Mission) -> None:
    path = tmp_path / "world.rrd"
    graph = threat_graph(mission, mission.threats_m())
    with MissionLog(path, recording_id=RID, process_name="runner") as log:
        log.world(mission, graph.nodes_m[graph.edges])
    entities = recording_entities(path)[RID]
    for entity in (
        "/map/region",
        "/map/threats/known",
        "/map/threats/known/lethal",
        "/map/targets",
        "/map/targets/radar",
        "/map/graph",
    ):
        assert entity in entities, entity
    assert "Ellipses2D:half_sizes" in entities["/map/targets/radar"]


def test_buffered_poses_and_scalars_are_all_written_on_close(tmp_path: Path) -> None:
    # 250 samples with batches of 100: the last 50 only reach the file through close().
    path = _write(tmp_path / "uav1.rrd", "uav1", batch_size=100)
    rows = recording_rows(path)[RID]
    assert rows["/plots/cross_track_m/uav1"] == 250
    # pose: 250 arrows + the static style row
    assert rows[uav_path("uav1", "pose")] == 251


def test_two_process_files_merge_into_one_recording_with_both_vehicles(tmp_path: Path) -> None:
    a = _write(tmp_path / "uav1.rrd", "uav1")
    b = _write(tmp_path / "uav2.rrd", "uav2")
    out = merge_recordings([a, b], tmp_path / "mission.rrd")
    verify_recording(out)
    entities = recording_entities(out)
    assert list(entities) == [RID]
    for uav in ("uav1", "uav2"):
        assert uav_path(uav, "track") in entities[RID]
        assert f"/events/{uav}" in entities[RID]


def test_verify_recording_raises_on_a_corrupt_file(tmp_path: Path) -> None:
    good = _write(tmp_path / "uav1.rrd", "uav1")
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2] + b"\x00garbage" * 16)
    with pytest.raises(RecordingError):
        verify_recording(bad)


def test_verify_recording_raises_on_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such file"):
        verify_recording(tmp_path / "absent.rrd")


def test_merge_of_no_parts_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordingError):
        merge_recordings([], tmp_path / "mission.rrd")


def test_coordination_strips_are_square_and_mark_tot() -> None:
    segs = {"b": [[100.0, 200.0, 3e4, 2e4]], "a": [[150.0, 300.0, 1e4, 1.5e4]]}
    strips, marker, scale = coordination_strips(segs, 180.0)
    assert list(strips) == ["a", "b"]
    pts = np.vstack([s for member in strips.values() for s in member])
    assert np.ptp(pts[:, 1]) == pytest.approx(np.ptp(pts[:, 0]))
    assert marker is not None
    assert marker[:, 0].tolist() == [180.0, 180.0]
    # y = -cost * scale: rerun's 2D views draw y downwards, so higher cost is drawn higher
    assert marker[:, 1].tolist() == pytest.approx([-1e4 * scale, -3e4 * scale])


def test_coordination_strips_without_tot_have_no_marker() -> None:
    _strips, marker, _scale = coordination_strips({"a": [[1.0, 2.0, 3.0, 4.0]]}, None)
    assert marker is None


def test_a_long_flight_logs_its_track_in_pieces_of_bounded_size(tmp_path: Path) -> None:
    path = tmp_path / "long.rrd"
    with MissionLog(
        path, recording_id=RID, process_name="uav1", batch_size=10, track_piece_points=20
    ) as log:
        # 100 s at 10 Hz: 100 track points, 1 s apart. A piece holds 20 points and the next
        # one starts at its last point: 20 + 4 * 19 = 96 points in 5 pieces, 4 left live.
        for i in range(1000):
            log.pose("uav1", 0.1 * i, float(i), 0.0, 0.0)
    rows = recording_rows(path)[RID]
    pieces = sorted(e for e in rows if e.startswith(uav_path("uav1", "track/")))
    assert pieces == [uav_path("uav1", f"track/{k}") for k in range(5)]
    assert all(rows[p] == 1 for p in pieces)  # each finished piece is written once
    assert rows[uav_path("uav1", "track")] == 100  # the live piece, once per batch


_WRITER = """
import sys
from companion.log import MissionLog
log = MissionLog(sys.argv[1], recording_id=sys.argv[2], process_name="uav9", batch_size=10)
i = 0
while True:
    log.pose("uav9", 0.1 * i, float(i), 0.0, 0.0)
    i += 1
    if i % 100 == 0:
        log.flush()
"""


def test_a_part_cut_short_by_sigkill_still_merges_into_a_verified_file(tmp_path: Path) -> None:
    part = tmp_path / "uav9.rrd"
    writer = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(part), RID], cwd=ROOT, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 60.0
        while not (part.exists() and part.stat().st_size > 50_000):
            assert writer.poll() is None, "the writer died"
            assert time.monotonic() < deadline, "the writer wrote nothing"
            time.sleep(0.05)
    finally:
        writer.kill()
        writer.wait()
    with pytest.raises(RecordingError):
        verify_recording(part)  # no footer
    out = merge_recordings([part, _write(tmp_path / "uav1.rrd", "uav1")], tmp_path / "m.rrd")
    verify_recording(out)
    assert recording_rows(out)[RID][uav_path("uav9", "pose")] > 0


def _timeline_types(text: str, timeline: str) -> set[str]:
    """Arrow types of a timeline's column in every table of ``rerun rrd print -vv``."""
    types, names = set(), None
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("│ ").split("┆")]
        if timeline in cells:
            names = cells
        elif names is not None and cells and cells[0].startswith("type:"):
            types.add(cells[names.index(timeline)].removeprefix("type:").strip())
            names = None
    return types


def test_unix_mission_times_log_as_timestamps_and_merge_with_other_parts(tmp_path: Path) -> None:
    t0 = 1_767_225_600.0  # the bundled SITL's epoch: 2026-01-01
    parts = []
    for uav in ("uav1", "uav2"):
        path = tmp_path / f"{uav}.rrd"
        with MissionLog(path, recording_id=RID, process_name=uav, batch_size=7) as log:
            log.event(t0, "start")
            for i in range(20):
                log.pose(uav, t0 + 0.5 * i, 10.0 * i, 0.0, 0.0)
                log.scalars(uav, t0 + 0.5 * i, tracking_error_m=1.0)
            log.event(float("nan"), "unknown time")
        parts.append(path)
    small = tmp_path / "boot.rrd"
    with MissionLog(small, recording_id="boot", process_name="uav9") as log:
        log.pose("uav9", 12.5, 0.0, 0.0, 0.0)
    boot = subprocess.run(
        [rerun_cli(), "rrd", "print", "-vv", str(small)], capture_output=True, text=True, check=True
    ).stdout
    assert _timeline_types(boot, "sim_time") == {"Duration(ns)"}
    out = merge_recordings(parts, tmp_path / "m.rrd")
    verify_recording(out)
    text = subprocess.run(
        [rerun_cli(), "rrd", "print", "-vv", str(out)], capture_output=True, text=True, check=True
    ).stdout
    assert _timeline_types(text, "sim_time") == {"Timestamp(ns)"}
    rows = recording_rows(out)[RID]
    assert rows["/plots/tracking_error_m/uav2"] == 20
    assert rows["/events/uav1"] == 2
