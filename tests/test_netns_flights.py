"""Radio faults in flight: a secured team on separate hosts (``companion run --netns``).

Each flight is ``companion run missions/small_plane.toml --netns --zenoh-keys DIR`` (two
vehicles, each with its companion and its SITL vehicle in a namespace of its own, clients of
the ground station's router over mutual TLS with passwords and the team's access control);
the test drives the radio from outside through the run's namespaces: a 5 s cut of one
vehicle's link in flight, then a flight with 200 ms one-way delay and 5 % frame loss on
every vehicle's link in both directions. Every property is read from the flown report.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from companion.mission import load_mission
from companion.run.netns import NETNS_DIR, Topology
from companion.run.runner import RADIO_LEASE_MS
from tests.conftest import (
    MISSIONS,
    ROOT,
    assignments_by_epoch,
    flight_misses,
    load_tool,
    wait_until,
)
from tests.netns import drops_fit_loss, needs_netns, unique_prefix

pytestmark = [needs_netns, pytest.mark.slow, pytest.mark.xdist_group("flights")]

MISSION = MISSIONS / "small_plane.toml"
UAVS = [u.id for u in load_mission(MISSION).uavs]
# the cut flight's speed-up; the lossy flight flies at 4 (a round trip of 400 ms is 3.2 s of
# mission time at 8, beyond the epoch's negotiation deadline)
SPEEDUP = 8.0
LOSSY_SPEEDUP = 4.0
CUT_S = 5.0  # wall seconds the link is down
LEASE_S = RADIO_LEASE_MS / 1000.0  # the radio's lease (the loopback default is 2 s)


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    make_keys = load_tool("tools/make_keys.py").make_keys
    return make_keys(tmp_path_factory.mktemp("keys"), [*UAVS, "sensor"],
                     router_ips=[Topology.router_ip])


def _status(out: Path, uav: str) -> dict[str, Any]:
    try:
        return json.loads((out / "vehicles" / f"{uav}.status.json").read_text())
    except (OSError, ValueError):
        return {}


def _fly(out: Path, keys: Path, during: Callable[[Topology, Path], dict[str, Any]],
         speedup: float = SPEEDUP) -> dict[str, Any]:
    """Fly the mission with ``during(topology, out)`` run meanwhile; what both returned."""
    prefix = unique_prefix()
    topo = Topology(prefix, tuple(UAVS))  # the run's namespaces (it makes and removes them)
    with open(out.parent / f"{out.name}.log", "w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "companion.cli", "run", str(MISSION), "--netns",
             "--netns-prefix", prefix, "--zenoh-keys", str(keys), "--speedup", str(speedup),
             "--out", str(out), "--timeout-s", "400"],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
        )
    try:
        # the topology is complete once the router listens (before the SITL and the flies)
        router_log = out / "logs" / "router.log"
        assert wait_until(lambda: proc.poll() is not None or (
            router_log.exists() and "router listening" in router_log.read_text()), 120.0, 0.1)
        assert proc.poll() is None, (out.parent / f"{out.name}.log").read_text()[-3000:]
        faults = during(topo, out)
        code = proc.wait(timeout=500)
    finally:
        for uav in list(topo.relays):  # a test that failed while the radio was impaired
            topo.clear(uav)
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=60)
        for ns in NETNS_DIR.glob(f"{prefix}-*"):  # a runner that died leaves them
            subprocess.run(["ip", "netns", "del", ns.name], check=False)
    report = json.loads((out / "report.json").read_text())
    vehicles = {
        u: json.loads((out / "vehicles" / f"{u}.json").read_text()) for u in UAVS
    }
    return {"code": code, "report": report, "vehicles": vehicles, "faults": faults}


def _flying(out: Path) -> bool:
    return all(_status(out, u).get("phase") == "flying" for u in UAVS)


# -- a 5 s cut ---------------------------------------------------------------------------------
def _mission_now_s(out: Path, uav: str) -> float:
    """``uav``'s mission time now, from its status file's clock reading (host monotonic time
    is one clock for every namespace)."""
    clock = _status(out, uav)["clock"]
    return float(clock["mission_s"] + (time.monotonic() - clock["host_s"]) * SPEEDUP)


@pytest.fixture(scope="module")
def cut_flight(tmp_path_factory: pytest.TempPathFactory, keys: Path) -> dict[str, Any]:
    def cut_uav2(topo: Topology, out: Path) -> dict[str, Any]:
        assert wait_until(lambda: _flying(out), 240.0, poll_s=0.1), "never flying"
        time.sleep(2.0)  # a few mission seconds into the agreed plan
        topo.cut("uav2")
        cut = _mission_now_s(out, "uav2")
        time.sleep(CUT_S)  # the fault's length, not a synchronisation
        topo.restore("uav2")
        return {"cut_t_s": cut, "restored_t_s": _mission_now_s(out, "uav2")}

    return _fly(tmp_path_factory.mktemp("cut") / "run", keys, cut_uav2)


def _events(v: dict[str, Any], kind: str, uav: str, after_s: float) -> list[float]:
    return [e["t_s"] for e in v["events"]
            if e["kind"] == kind and e.get("uav") == uav and e["t_s"] > after_s]


def test_a_team_cut_in_two_for_5_s_still_visits_every_target_together(cut_flight) -> None:
    report, vehicles = cut_flight["report"], cut_flight["vehicles"]
    assert cut_flight["code"] == 0 and report["status"] == "complete", report["reason"]
    assert flight_misses(report["targets"], vehicles) == [], report["targets"]
    assert report["network"]["secured"] and report["network"]["refused_counts"] == {}


def test_the_cut_vehicle_is_lost_to_the_others_after_the_lease(cut_flight) -> None:
    cut = cut_flight["faults"]["cut_t_s"]
    lost = _events(cut_flight["vehicles"]["uav1"], "member_lost", "uav2", cut)
    assert lost, cut_flight["vehicles"]["uav1"]["events"]
    after_s = (lost[0] - cut) / SPEEDUP  # mission seconds -> wall (the SITL ran at SPEEDUP)
    print(f"uav2 lost to uav1 {after_s:.2f} s (wall) after the cut")
    assert 0.5 * LEASE_S < after_s < LEASE_S + 2.0
    # and planned without it
    without = [e for e in cut_flight["vehicles"]["uav1"]["epoch_log"] if e["t_start_s"] > cut]
    assert without and without[0]["members"] == ["uav1"], without


def test_the_cut_vehicle_flies_on_and_rejoins_at_the_next_epoch(cut_flight) -> None:
    faults, (v1, v2) = cut_flight["faults"], (cut_flight["vehicles"][u] for u in UAVS)
    cut, restored = faults["cut_t_s"], faults["restored_t_s"]
    joined = _events(v1, "member_joined", "uav2", cut)
    assert joined, v1["events"]
    # the next epoch is the one proposed after the join (an epoch proposed alone before it
    # may still start after it: the lead time)
    nxt = [e["epoch"] for e in v1["events"] if e["kind"] == "epoch" and e["t_s"] >= joined[0]]
    assert nxt, v1["events"]
    later = [e for e in v1["epoch_log"] if e["epoch"] == nxt[0]]
    assert later and later[0]["agreed"] and later[0]["members"] == UAVS, later
    theirs = {e["epoch"]: e for e in v2["epoch_log"]}
    assert theirs[later[0]["epoch"]]["assignment"] == later[0]["assignment"]
    print(f"uav2 rejoined {(joined[0] - restored) / SPEEDUP:.2f} s (wall) after the restore; "
          f"epoch {later[0]['epoch']} agreed with it")
    # cut off, it flew on: the agreed plan until it too had lost its team (no new plan
    # started within the lease), its setpoint stream unbroken (MAVLink is on its own host)
    assert not [e for e in v2["epoch_log"] if cut < e["t_start_s"] < cut + LEASE_S * SPEEDUP]
    track = v2["track"]["t_s"]
    gaps = [b - a for a, b in zip(track, track[1:], strict=False) if cut <= a <= restored]
    assert gaps and max(gaps) < 1.0
    assert cut_flight["report"]["sitl"]["setpoint_gap_max_wall_s"] < 0.5
    assert cut_flight["report"]["vehicles"]["uav2"]["cross_track_max_m"] < 20.0


def test_nothing_is_lost_from_the_report_of_a_cut_flight(cut_flight) -> None:
    report = cut_flight["report"]
    for u in UAVS:
        assert report["vehicles"][u]["status"] == "complete"
        assert report["vehicles"][u]["samples"] > 100
        assert report["network"]["traffic"][u]["msgs_in"] > 0
    events = [e for e in report["events"] if e["kind"] in ("member_lost", "member_joined")]
    assert events and all(isinstance(e["t_s"], float) for e in events), events


# -- 200 ms and 5 % loss -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lossy_flight(tmp_path_factory: pytest.TempPathFactory, keys: Path) -> dict[str, Any]:
    def impair_all(topo: Topology, out: Path) -> dict[str, Any]:
        # before the companions connect: every message of the flight crosses the bad radio
        for i, uav in enumerate(UAVS):
            topo.impair(uav, delay_s=0.2, loss=0.05, seed=i)
        assert wait_until(lambda: all(_status(out, u).get("phase") in ("complete", "stopped",
                                                                         "failed")
                                      for u in UAVS), 400.0, poll_s=0.2)
        return {u: topo.clear(u) for u in UAVS}

    return _fly(tmp_path_factory.mktemp("lossy") / "run", keys, impair_all, LOSSY_SPEEDUP)


def test_every_epoch_agrees_through_200_ms_delay_and_5_percent_loss(lossy_flight) -> None:
    report, vehicles = lossy_flight["report"], lossy_flight["vehicles"]
    assert lossy_flight["code"] == 0 and report["status"] == "complete", report["reason"]
    unagreed = [e for v in vehicles.values() for e in v["epoch_log"] if not e["agreed"]]
    assert not unagreed, unagreed
    by_epoch = assignments_by_epoch(vehicles.values())
    assert by_epoch and all(len(a) == 1 for a in by_epoch.values()), by_epoch
    assert flight_misses(report["targets"], vehicles) == [], report["targets"]
    walls = [ev["wall_s"] for v in vehicles.values() for ev in v["events"] if ev["kind"] == "plan"]
    print(f"epochs agreed in {min(walls):.2f}-{max(walls):.2f} s (wall, planning included)")


def test_the_lossy_radio_really_dropped_and_delayed_frames(lossy_flight) -> None:
    total_sent = total_dropped = 0
    for uav, counts in lossy_flight["faults"].items():
        k = UAVS.index(uav) + 1
        for a, b in ((f"a{k}", f"b{k}"), (f"b{k}", f"a{k}")):
            sent, dropped = counts[f"frames_{a}_to_{b}"], counts.get(f"dropped_{a}_to_{b}", 0)
            # ~300 frames a direction: 27 dropped (9 %) is an honest radio's chance
            assert sent > 100 and drops_fit_loss(dropped, sent + dropped, 0.05), counts
            total_sent, total_dropped = total_sent + sent, total_dropped + dropped
    # pooled (~1200 frames) the band is 2.3-8.3 %: a radio that drops none, or a tenth, fails
    assert drops_fit_loss(total_dropped, total_sent + total_dropped, 0.05), (
        total_dropped, total_sent)
