"""The agent's life cycle against the bundled SITL over real UDP: faults never end a flight."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from companion.epoch.pipeline import EpochPlanner
from companion.link import FlightLink, GuidanceConfig, LinkConfig
from companion.link.telemetry import Geodetic
from companion.mission import load_mission
from companion.vehicle.agent import CROSSING_WAIT_S, TRANSITIONS, Agent, AgentConfig, Phase
from companion.vehicle.channel import SoloChannel
from tests.conftest import MISSIONS, sitl_for_mission, write_mission_variant

pytestmark = pytest.mark.slow


class _FailsOnce(EpochPlanner):
    """The real planner, whose first team message raises (a bug in a stage)."""

    failed = 0

    def team_message(self, *args: Any) -> Any:
        if not self.failed:
            self.failed += 1
            raise KeyError("u2")
        return super().team_message(*args)


def test_every_phase_but_done_can_end_the_flight() -> None:
    assert all(Phase.DONE in TRANSITIONS[p] for p in Phase if p is not Phase.DONE)
    assert TRANSITIONS[Phase.DONE] == frozenset()


def test_a_planning_fault_holds_the_vehicle_and_it_plans_again(tmp_path: Path) -> None:
    path = write_mission_variant(
        MISSIONS / "popup.toml", tmp_path / "m.toml", drop=("popup_threat",)
    )
    mission = load_mission(path)
    uav = mission.uavs[0]
    home = mission.mission.home
    with sitl_for_mission(path, speedup=20.0) as sitl:
        link = FlightLink.open(
            sitl.endpoints[0].udp_url,
            mission.sysid(uav.id),
            home=Geodetic(home.lat_deg, home.lon_deg, home.alt_m),
            config=LinkConfig(
                rate_hz=mission.link.setpoint_rate_hz,
                guidance=GuidanceConfig(
                    speed_min_mps=uav.speed_min_mps,
                    speed_max_mps=uav.speed_max_mps,
                    turn_rate_max_rad_s=uav.turn_rate_max_rad_s,
                ),
            ),
        )
        planner = _FailsOnce(mission)
        agent = Agent(
            AgentConfig(mission=mission, uav_id=uav.id, out_dir=tmp_path, lead_s=20.0),
            link,
            SoloChannel(uav.id),
            planner=planner,
        )
        try:
            code = agent.run()
        finally:
            link.close(hand_back=True)
    report = json.loads((tmp_path / "vehicles" / f"{uav.id}.json").read_text())
    assert code == 0, report["reason"]
    assert planner.failed == 1
    kinds = [e["kind"] for e in report["events"]]
    fault = next(e for e in report["events"] if e["kind"] == "planning_fault")
    assert "KeyError" in fault["error"] and fault["inputs"]["targets"]
    assert kinds[kinds.index("planning_fault") + 1] == "hold"
    assert report["planning_faults"] == 1
    assert set(report["arrivals_s"]) == {t.id for t in mission.targets}


def test_a_crossing_a_fraction_late_for_the_next_epoch_still_counts_for_its_target() -> None:
    # CI's case study: T3's TOT 224.64, uav2 still short of T3's boundary when the epoch
    # planned at T6's visit took over at 225.0 (to T4); the crossing on the new leg is T3's
    legs = [(180.0, "T3", 224.64), (225.0, "T4", 449.25)]
    agent = Agent.__new__(Agent)
    agent._legs, agent.arrivals = legs, {}
    assert agent._legs_due(224.9) == [("T3", 224.64)]
    assert agent._legs_due(225.3) == [("T4", 449.25), ("T3", 224.64)]
    assert agent._legs_due(224.64 + CROSSING_WAIT_S + 1.0) == [("T4", 449.25)]
    agent.arrivals["T3"] = 225.2
    assert agent._legs_due(225.3) == [("T4", 449.25)]
    # a plan that took the vehicle off a target before its TOT: that target is not looked for
    agent._legs, agent.arrivals = [(180.0, "T3", 300.0), (225.0, "T4", 449.25)], {}
    assert agent._legs_due(230.0) == [("T4", 449.25)]
    assert agent._legs_due(100.0) == []


def test_a_leg_a_later_plan_already_ends_is_no_commitment() -> None:
    """Seed 2001's 20 x 30: committed to T2 (TOT 381.6) at 366, but epoch 22 had already
    switched the vehicle to T12 from 370; T12 was then visited. Keeping would fly to T12."""
    agent = Agent.__new__(Agent)
    agent.cfg = AgentConfig(mission=load_mission(MISSIONS / "case_study.toml"), uav_id="uav1")
    agent._legs, agent.arrivals = [(322.0, "T2", 381.6)], {}
    assert agent._committed(366.0)  # TOT within commit_s, the last leg: keep
    assert not agent._committed(340.0)  # TOT more than commit_s away
    agent._legs.append((370.0, "T12", 437.8))
    assert not agent._committed(366.0)  # the T2 leg ends at 370: plan again
    assert agent._committed(410.0)  # on the T12 leg, TOT 27.8 s away
    agent.arrivals["T12"] = 437.7
    assert not agent._committed(410.0)  # crossed already


class _CountingLink:
    """A link's latest state, published by a thread; counts how often it is read."""

    def __init__(self, *, with_wait_for: bool) -> None:
        self._cond = threading.Condition()
        self._state: Any = None
        self.reads = 0
        if with_wait_for:
            self.wait_for = self._wait_for

    @property
    def state(self) -> Any:
        self.reads += 1
        return self._state

    def publish(self, t_s: float) -> None:
        with self._cond:
            self._state = SimpleNamespace(t_s=t_s)
            self._cond.notify_all()

    def _wait_for(self, predicate: Any, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(predicate, timeout_s)


@pytest.mark.parametrize("with_wait_for", [True, False])
def test_the_agent_waits_for_each_new_state_woken_by_the_link(with_wait_for: bool) -> None:
    """With ``Link.wait_for`` the agent's loop is woken by each new state instead of looking
    every ``poll_s`` (most of a fly's main-loop CPU); a link without it is still polled."""
    link = _CountingLink(with_wait_for=with_wait_for)
    agent = Agent.__new__(Agent)
    agent.cfg = AgentConfig(mission=load_mission(MISSIONS / "case_study.toml"), uav_id="uav1")
    agent.link, agent._last_state_t = link, -float("inf")

    def publisher() -> None:
        for k in range(1, 4):
            time.sleep(0.2)
            link.publish(float(k))

    thread = threading.Thread(target=publisher)
    thread.start()
    got = [agent._wait_state().t_s for _ in range(3)]
    thread.join()
    assert got == [1.0, 2.0, 3.0]
    # 0.6 s of waiting: polled every 10 ms that is some 60 reads; woken, a few per state
    if with_wait_for:
        assert link.reads <= 4 * 3 + 2, link.reads
    else:
        assert link.reads >= 30, link.reads
