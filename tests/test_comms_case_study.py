"""The agent's Zenoh channel with the real blocks: five vehicles of the case study agree on
the plan ``companion plan`` computes in one process (real Zenoh peers on loopback)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion import agent
from companion.comms import MonotonicClock, ZenohChannel
from companion.comms.channel import team_summary
from companion.comms.local import open_loopback_team
from companion.intercept import coordination_function
from companion.mission import load_mission
from companion.plan import (
    EpochInput,
    boundary_candidates,
    cost_row,
    initial_starts,
    member_limits,
    plan_epoch,
    threat_graph,
    vehicle_candidates,
)

MISSION_FILE = Path(__file__).resolve().parents[1] / "missions" / "case_study.toml"


class CaseStudy:
    """Each vehicle's own part of the case study's first epoch (as the agent computes it)."""

    def __init__(self) -> None:
        self.mission = load_mission(MISSION_FILE)
        m = self.mission
        self.threats = np.array([t.position_m for t in m.threats], dtype=float).reshape(-1, 2)
        self.graph = threat_graph(m, self.threats)
        self.starts = initial_starts(m)
        self.targets = [t.id for t in m.targets]
        self.uavs = [u.id for u in m.uavs]

    def table(self, uav: str) -> agent.CostTable:
        cands = vehicle_candidates(self.graph, self.mission, self.starts[uav], self.targets)
        ml, mt = cost_row(cands, self.targets)
        return agent.CostTable(
            uav=uav, t_propose_s=0.0, targets=list(self.targets),
            median_length_m=[float(x) for x in ml], median_threat=[float(x) for x in mt],
            visited=[],
        )

    def team_message(self, uav: str, assignment: dict[str, str | None]) -> Any:
        m, mine = self.mission, assignment.get(uav)
        if mine is None:
            return None
        k_max = max(m.planner.k, m.intercept.k_max)
        wide = vehicle_candidates(self.graph, m, self.starts[uav], [mine], k=k_max)[mine]
        bc = boundary_candidates(m, mine, wide, self.threats)
        cf = coordination_function(
            bc.lengths_m[: m.planner.k], bc.threat_costs[: m.planner.k], kappa=m.planner.kappa,
            **member_limits(m, uav, self.starts[uav], self.threats),
        )
        return agent.TeamMessage(
            uav=uav, target=mine, cf=cf,
            boundary_lengths_m=[float(x) for x in bc.lengths_m],
            boundary_threats=[float(x) for x in bc.threat_costs],
        )

    def channel(self, bus: Any) -> ZenohChannel:
        m = self.mission
        return ZenohChannel(
            bus, agent.CostTable, agent.TeamMessage,
            lambda tables: agent.compute_assignment(m, tables)[0],
            lambda target, msgs: team_summary(agent.compute_team(m, target, msgs)),
            deadline_s=5.0,
        )


@pytest.fixture(scope="module")
def case() -> CaseStudy:
    return CaseStudy()


@pytest.fixture
def channels(case: CaseStudy) -> Iterator[dict[str, ZenohChannel]]:
    buses = open_loopback_team(case.mission.mission.name, case.uavs, MonotonicClock())
    chans = {b.uav: case.channel(b) for b in buses}
    yield chans
    for c in chans.values():
        c.close()


def negotiate_all(case: CaseStudy, chans: dict[str, ZenohChannel]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    errors: list[BaseException] = []

    def run(u: str) -> None:
        try:
            out[u] = chans[u].negotiate(
                1, case.table(u), lambda a, t_start, u=u: case.team_message(u, a)
            )
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(u,)) for u in chans]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60.0)
    assert not errors, errors
    return out


def test_five_agents_agree_on_the_assignment_and_tots_companion_plan_computes(case, channels):
    out = negotiate_all(case, channels)
    m = case.mission
    plan = plan_epoch(EpochInput(m, case.threats, case.starts, tuple(case.targets)))
    for u, (tables, msgs) in out.items():
        assert sorted(tables) == sorted(case.uavs)
        assignment = agent.compute_assignment(m, tables)[0]
        assert assignment == plan.assigned
        mine = assignment[u]
        assert mine is not None and set(msgs) == {v for v, t in assignment.items() if t == mine}
        team = agent.compute_team(m, mine, msgs)
        assert team.tot is not None and plan.teams[mine].tot is not None
        assert team.tot.tot_s == pytest.approx(plan.teams[mine].tot.tot_s, rel=1e-9)
    results = [c.last_result for c in channels.values()]
    assert all(r is not None and r.agreed and r.epoch == 0 for r in results)


def test_pop_up_threats_and_visited_targets_become_team_events(case, channels):
    a, b = channels[case.uavs[0]], channels[case.uavs[1]]
    a.publish_event(agent.TeamEvent("popup", 12.5, "popup1", (-15000.0, -2000.0), 800.0))
    a.publish_event(agent.TeamEvent("visited", 30.0, case.targets[0]))
    events: list[Any] = []

    def both_seen() -> bool:
        events.extend(b.poll_events())
        return {e.kind for e in events} >= {"popup", "visited"}

    assert b.bus.wait(both_seen, b.bus.clock.now() + 10.0)
    popup = next(e for e in events if e.kind == "popup")
    assert (popup.subject, popup.position_m, popup.lethal_radius_m) == (
        "popup1", (-15000.0, -2000.0), 800.0
    )
    visited = next(e for e in events if e.kind == "visited")
    assert (visited.subject, visited.t_s) == (case.targets[0], 30.0)


def test_a_lost_vehicle_becomes_a_lost_event(case, channels):
    a, gone = channels[case.uavs[0]], channels[case.uavs[-1]]
    a.poll_events()
    gone.close()
    events: list[Any] = []

    def lost() -> bool:
        events.extend(a.poll_events())
        return any(e.kind == "lost" for e in events)

    assert a.bus.wait(lost, a.bus.clock.now() + 10.0)
    assert [e.subject for e in events if e.kind == "lost"] == [case.uavs[-1]]
