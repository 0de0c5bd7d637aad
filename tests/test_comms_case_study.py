"""Negotiation with the real blocks: five vehicles of the case study, each on its own Zenoh
peer (loopback), agree on the plan ``companion plan`` computes in one process (both on the
tables and team messages as the radio carries them, ``companion.epoch.wire``)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.comms import CoopBus, MonotonicClock, Negotiator
from companion.comms.local import open_loopback_team
from companion.epoch import pipeline
from companion.epoch.pipeline import plan_epoch
from companion.epoch.plan import EpochInput, cost_row, initial_starts, member_limits
from companion.epoch.wire import RadioForms, TableCodec, TeamMessageCodec
from companion.intercept import coordination_function
from companion.mission import load_mission

MISSION_FILE = Path(__file__).resolve().parents[1] / "missions" / "case_study.toml"


class CaseStudy:
    """Each vehicle's own part of the case study's first epoch, taken from the one-process
    plan (``plan_epoch``, what ``companion plan`` runs), so the test follows the pipeline."""

    def __init__(self) -> None:
        self.mission = load_mission(MISSION_FILE)
        m = self.mission
        self.threats = np.array([t.position_m for t in m.threats], dtype=float).reshape(-1, 2)
        self.starts = initial_starts(m)
        self.targets = [t.id for t in m.targets]
        self.uavs = [u.id for u in m.uavs]
        self.plan = plan_epoch(
            EpochInput(m, self.threats, self.starts, tuple(self.targets)), radio=RadioForms(m)
        )

    def table(self, uav: str) -> pipeline.CostTable:
        ml, mt = cost_row(self.plan.candidates[uav], self.targets)
        return pipeline.CostTable(
            uav=uav, t_propose_s=0.0, targets=list(self.targets),
            median_length_m=[float(x) for x in ml], median_threat=[float(x) for x in mt],
            visited=[],
        )

    def team_message(self, uav: str, assignment: dict[str, str | None]) -> Any:
        m, mine = self.mission, assignment.get(uav)
        if mine is None or self.plan.assigned.get(uav) != mine:
            return None  # only the plan's own target has boundary candidates here
        bc = self.plan.boundary[uav]
        cf = coordination_function(
            bc.lengths_m[: m.planner.k], bc.threat_costs[: m.planner.k], kappa=m.planner.kappa,
            **member_limits(m, uav, self.starts[uav], self.threats),
        )
        return pipeline.TeamMessage(
            uav=uav, target=mine, cf=cf,
            boundary_lengths_m=[float(x) for x in bc.lengths_m],
            boundary_threats=[float(x) for x in bc.threat_costs],
        )

    def compute_assignment(self, tables: Any) -> dict[str, str | None]:
        return pipeline.compute_assignment(self.mission, tables).assigned

    def compute_tot(self, target: str, msgs: Any) -> Any:
        team = pipeline.compute_team(self.mission, target, msgs)
        if team.tot is None:
            raise RuntimeError(team.failure or "no common TOT")
        return team.tot


@pytest.fixture(scope="module")
def case() -> CaseStudy:
    return CaseStudy()


@pytest.fixture
def buses(case: CaseStudy) -> Iterator[list[CoopBus]]:
    team = open_loopback_team(case.mission.mission.name, case.uavs, MonotonicClock())
    yield team
    for b in team:
        b.close()


def negotiate_all(case: CaseStudy, buses: list[CoopBus]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    errors: list[BaseException] = []

    def run(bus: CoopBus) -> None:
        try:
            m = case.mission
            neg = Negotiator(bus, TableCodec(m), TeamMessageCodec(m))
            out[bus.uav] = neg.run_epoch(
                0, case.table(bus.uav), case.compute_assignment,
                lambda a, tables, u=bus.uav: case.team_message(u, a), case.compute_tot, 5.0,
            )
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(b,)) for b in buses]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60.0)
    assert not errors, errors
    return out


def test_five_vehicles_agree_on_the_assignment_and_tots_companion_plan_computes(case, buses):
    out = negotiate_all(case, buses)
    plan = case.plan
    assert set(out) == set(case.uavs)
    for u, r in out.items():
        assert r.agreed and sorted(r.tables) == sorted(case.uavs)
        assert r.assignment == plan.assigned
        mine = r.target
        assert mine == plan.assigned[u] and mine is not None
        assert set(r.cfs) == {v for v, t in plan.assigned.items() if t == mine}
        assert plan.teams[mine].tot is not None
        assert r.tot == plan.teams[mine].tot  # the same numbers off the radio: exactly
    assert len({r.assignment_phase.digest for r in out.values()}) == 1
