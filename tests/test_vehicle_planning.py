"""The vehicle's epoch: the start it proposes, and the decision it takes from an outcome."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.epoch.pipeline import EpochPlanner, Threats
from companion.epoch.plan import VehicleStart, initial_starts
from companion.mission import Mission, load_mission
from companion.vehicle.channel import EpochOutcome, SoloChannel
from companion.vehicle.planning import (
    Egress,
    EpochWork,
    Finish,
    Fly,
    Hold,
    Keep,
    Proposal,
    Trigger,
    decide,
    propose,
)

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


@pytest.fixture(scope="module")
def case() -> Mission:
    return load_mission(MISSIONS / "case_study.toml")


def _threats(m: Mission) -> Threats:
    return Threats.of(
        {
            tid: ((float(t.position_m[0]), float(t.position_m[1])), t.lethal_radius_m)
            for tid, t in zip(m.threat_ids(), m.threats, strict=True)
        }
    )


def _never(_t: float) -> bool:
    return False


@pytest.mark.parametrize("now", [100.0, 100.3, 101.9])
def test_members_reacting_to_one_event_propose_the_same_start(now: float) -> None:
    p = propose(Trigger(99.0, "visited"), now, lead_s=20.0, planning_s=0.0, committed=_never)
    assert p.t_propose_s == 120.0 and p.t_event_grid_s == 120.0


def test_a_slow_planner_proposes_a_later_start_but_commits_on_the_events_grid_point() -> None:
    seen = []
    p = propose(
        Trigger(99.0, "popup"), 100.0, lead_s=20.0, planning_s=47.0, committed=seen.append
    )
    assert p.t_propose_s == 150.0  # the first grid point after now + planning
    assert seen == [120.0]


@pytest.mark.parametrize("now", [125.0, 130.0, 141.9])
def test_members_that_learn_of_an_event_late_still_commit_on_its_grid_point(now: float) -> None:
    seen: list[float] = []
    p = propose(Trigger(99.0, "visited"), now, lead_s=20.0, planning_s=0.0, committed=seen.append)
    assert seen == [120.0] and p.t_event_grid_s == 120.0  # the same for every member
    assert p.t_propose_s == math.ceil((now + 20.0) / 5.0) * 5.0  # the start: from now


def test_a_stale_event_starts_from_now() -> None:
    p = propose(Trigger(-math.inf, "retry"), 100.0, lead_s=20.0, planning_s=0.0, committed=_never)
    assert p.t_propose_s == 120.0


def test_a_known_start_is_kept() -> None:
    p = propose(Trigger(5.0, "initial", 42.0), 10.0, 20.0, 0.0, _never)
    assert (p.t_propose_s, p.t_event_grid_s) == (42.0, 42.0)


def _solo_epoch(case: Mission, uav: str, committed: bool = False):
    planner = EpochPlanner(case)
    start = initial_starts(case)[uav]
    threats = _threats(case)
    targets = [t.id for t in case.targets]
    table = planner.table(uav, start, targets, threats, t_propose_s=10.0, visited=[])
    work = EpochWork(planner, uav, threats, committed, lambda _t: start)
    out = SoloChannel(uav).run_epoch(1, table, work.assignment, work.team_message, work.tot)
    return out, work, Proposal(10.0, 10.0, committed)


def test_an_agreed_solo_epoch_is_flown(case: Mission) -> None:
    out, work, proposal = _solo_epoch(case, "uav1")
    d = decide(out, work, proposal, all_visited=False)
    assert isinstance(d, Fly)
    assert d.target == out.assignment["uav1"] and d.t_start_s == 10.0
    assert d.team.tot is not None and "uav1" in d.team.tot.choices


def test_a_committed_vehicle_keeps_its_plan(case: Mission) -> None:
    out, work, proposal = _solo_epoch(case, "uav1", committed=True)
    assert isinstance(decide(out, work, proposal, all_visited=False), Keep)


def test_a_disagreement_is_never_flown(case: Mission) -> None:
    out, work, proposal = _solo_epoch(case, "uav1")
    bad = EpochOutcome(out.epoch, out.tables, out.assignment, False, detail="disagreeing")
    d = decide(bad, work, proposal, all_visited=False)
    assert isinstance(d, Hold) and d.retry


def test_a_team_without_a_common_tot_replans_at_once_without_that_target(case: Mission) -> None:
    out, work, proposal = _solo_epoch(case, "uav1")
    target = out.assignment["uav1"]
    failed = EpochOutcome(
        out.epoch, out.tables, out.assignment, True, target, out.cfs, None, "gap too wide"
    )
    work.teams[target] = type(work.teams[target])(target, ("uav1",), None, 20, {}, "gap")
    d = decide(failed, work, proposal, all_visited=False)
    assert isinstance(d, Hold) and d.retry and d.exclude == target


def test_an_assigned_member_without_a_flyable_candidate_plans_again(case: Mission) -> None:
    out, work, proposal = _solo_epoch(case, "uav1")
    work.cands = None  # it abstained: no candidate clear of the keep-outs from its start
    d = decide(out, work, proposal, all_visited=False)
    assert isinstance(d, Hold) and d.retry and "no flyable candidate" in d.why


def test_nothing_assigned_to_anyone_finishes_the_mission(case: Mission) -> None:
    out, work, proposal = _solo_epoch(case, "uav1")
    empty = EpochOutcome(out.epoch, out.tables, {"uav1": None}, True)
    d = decide(empty, work, proposal, all_visited=False)
    assert isinstance(d, Finish) and not d.ok


def test_a_late_plan_of_a_team_agreed_without_this_member_holds_instead_of_crashing(
    case: Mission,
) -> None:
    """The crash of issue 14: u2's plan agreed 27.8 s late, for a team whose TOT* the others
    had computed without u2's function (``team.tot.choices['u2']``: KeyError)."""
    planner = EpochPlanner(case)
    starts, threats = initial_starts(case), _threats(case)
    target = "T1"
    msgs, cands = {}, {}
    for u in ("uav1", "uav2"):
        got = planner.team_message(u, starts[u], target, threats)
        assert got is not None
        msgs[u], cands[u] = got
    team_without_uav2 = planner.team(target, {"uav1": msgs["uav1"]})
    assert team_without_uav2.tot is not None
    assert "uav2" not in team_without_uav2.tot.choices
    late = planner.late_trajectory(
        "uav2", cands["uav2"], team_without_uav2, starts["uav2"], 27.8, threats
    )
    assert late is None
    work = EpochWork(planner, "uav2", threats, False, lambda _t: starts["uav2"])
    work.cands, work.teams[target] = cands["uav2"], team_without_uav2
    tables = {
        u: planner.table(u, starts[u], [target], threats, t_propose_s=0.0, visited=[])
        for u in ("uav1", "uav2")
    }
    out = EpochOutcome(
        3,
        tables,
        {"uav1": target, "uav2": target},
        True,
        target,
        {"uav1": msgs["uav1"]},
        team_without_uav2.tot,
    )
    d = decide(out, work, Proposal(0.0, 0.0, False), all_visited=False)
    assert isinstance(d, Hold) and d.retry and "left out" in d.why


def test_nothing_assigned_as_the_team_starts_too_close_flies_out_instead(case: Mission) -> None:
    """Random 20 x 30, seed 2000: the whole team struck T4, 820 m from T25, and every start
    was within T25's radar radius plus two turn diameters: the mission ended with T25 open.
    Too close is no reason to finish: the team flies out, then plans again."""
    target = case.targets[0]
    e, n = target.position_m
    start = VehicleStart((e + target.radar_radius_m + 500.0, n), 0.0, 25.0)
    planner = EpochPlanner(case)
    threats = _threats(case)
    table = planner.table("uav1", start, [target.id], threats, t_propose_s=10.0, visited=[])
    assert not math.isfinite(table.median_length_m[0])
    work = EpochWork(planner, "uav1", threats, False, lambda _t: start)
    out = SoloChannel("uav1").run_epoch(1, table, work.assignment, work.team_message, work.tot)
    assert out.assignment == {"uav1": None}
    d = decide(out, work, Proposal(10.0, 10.0, False), all_visited=False)
    assert isinstance(d, Egress) and target.id in d.why
