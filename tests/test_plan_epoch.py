"""The epoch's planning core (``companion.epoch.plan`` / ``pipeline``): the lazy member
candidates equal the eager reference, keep-outs are checked on what is flown, unreachable
targets are named, teams loiter as long as their gap needs, starts inside keep-outs escape."""

from __future__ import annotations

import argparse
import json
import math
import tomllib

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.epoch.pipeline import (
    CostTable,
    EpochPlanner,
    Threats,
    compute_assignment,
    exclusions,
    plan_epoch,
)
from companion.epoch.plan import (
    EpochInput,
    TeamResult,
    VehicleStart,
    boundary_candidates,
    escape_from,
    flyable_candidates,
    flyable_count,
    initial_starts,
    member_boundary,
    tg_turn_radius_m,
    threat_graph,
    vehicle_candidates,
)
from companion.geometry import polyline_clearance, truncate_at_circle
from companion.mission import Mission, load_mission, mission_from_dict
from companion.run import plan_cmd
from companion.trajectory import Trajectory, build_trajectory
from tests.conftest import MISSIONS, load_tool

load_tool("tools/random_mission.py")  # what bench_planning imports
bench_planning = load_tool("tools/bench_planning.py")  # and bench_livelock


@pytest.fixture(scope="module")
def case() -> Mission:
    return load_mission(MISSIONS / "case_study.toml")


def _random(seed: int) -> Mission:
    return mission_from_dict(tomllib.loads(bench_planning.random_text(seed)))


def _epoch(mission: Mission, starts: dict[str, VehicleStart] | None = None) -> EpochInput:
    return EpochInput(
        mission,
        mission.threats_m(),
        starts or initial_starts(mission),
        tuple(t.id for t in mission.targets),
        mission.lethal_radii_m(),
        threat_ids=tuple(mission.threat_ids()),
    )


# -- A: the lazy member candidates are the reference's ------------------------------------


@pytest.mark.parametrize("which", ["case", 3])
def test_stage_5_on_the_builds_kept_from_stage_3_is_the_fresh_trajectory(case, which):
    """The planner keeps stage 3's TG plans for stage 5: the trajectory it gives is, primitive
    for primitive, the one built from nothing (vehicle_trajectory without a cache)."""
    from companion.epoch.plan import vehicle_trajectory

    mission = case if which == "case" else _random(which)
    epoch = _epoch(mission)
    threats = Threats(epoch.threats_m, epoch.lethal_radius_m)
    planner = EpochPlanner(mission)
    plan = plan_epoch(epoch, planner)
    for uav, target in plan.assigned.items():
        team = plan.teams.get(target) if target else None
        if team is None or team.tot is None or uav not in team.tot.choices:
            continue
        out = planner.team_message(uav, epoch.starts[uav], target, threats)
        assert out is not None
        cands = out[1]
        kept = planner.trajectory(uav, cands, team)
        fresh = vehicle_trajectory(mission, uav, cands.start, cands.boundary, team)
        assert kept.primitives == fresh.primitives
        assert kept.length_m == fresh.length_m and kept.duration_s == fresh.duration_s


@pytest.mark.parametrize("which", ["case_study", "random-3", "random-5"])
def test_member_boundary_equals_the_eager_reference(case, which):
    """k_max paths, cut at the boundary, 2k built and checked (the reference) give exactly
    the candidates, lengths and threat costs the lazy member_boundary gives."""
    mission = case if which == "case_study" else _random(int(which.split("-")[1]))
    threats, lethal = mission.threats_m(), mission.lethal_radii_m()
    graph = threat_graph(mission, threats)
    n = flyable_count(mission)
    starts = initial_starts(mission)
    rng = np.random.default_rng(len(which))
    for u in mission.uavs:
        for target in rng.choice([t.id for t in mission.targets], size=2, replace=False):
            wide = vehicle_candidates(
                graph, mission, starts[u.id], [target], k=mission.intercept.k_max,
                uav_id=u.id, lethal_radius_m=lethal,
            )[target]  # fmt: skip
            bc = boundary_candidates(mission, target, wide, threats)
            ref = flyable_candidates(
                mission, u.id, starts[u.id], bc, n, threats_m=threats, lethal_radius_m=lethal,
                target_id=target,
            )
            got_wide, got = member_boundary(
                graph, mission, u.id, starts[u.id], target, lethal_radius_m=lethal
            )
            assert np.array_equal(got.lengths_m, ref.lengths_m), (u.id, target)
            assert np.array_equal(got.threat_costs, ref.threat_costs), (u.id, target)
            assert len(got.waypoints) == len(ref.waypoints)
            for a, b in zip(got.waypoints, ref.waypoints, strict=True):
                assert np.array_equal(a, b)
            k = min(mission.planner.k, len(wide))
            assert [p.cost for p in got_wide[:k]] == [p.cost for p in wide[:k]]


#: G* and TOT* of the first epoch recorded with the code before the lazy candidates
#: (54c4c38: ``tools/bench_planning.py`` compares them in one run).
RECORDED = {
    "case_study": (
        {"uav1": "T1", "uav2": "T1", "uav3": "T4", "uav4": "T4", "uav5": "T4"},
        {"T1": 219.3672999908378, "T4": 277.5077464357867},
    ),
    "random-3": (
        {"uav1": "T3", "uav2": "T4", "uav3": "T3", "uav4": "T3", "uav5": "T4", "uav6": "T4"},
        {"T3": 524.2376055720945, "T4": 583.6415355085882},
    ),
    "random-4": (
        {"uav1": "T6", "uav2": "T6", "uav3": "T8", "uav4": "T8", "uav5": "T6", "uav6": "T8"},
        {"T6": 224.17177566620148, "T8": 240.9285946148734},
    ),
}


@pytest.mark.parametrize("which", sorted(RECORDED))
def test_plan_epoch_agrees_the_reference_assignment_and_tots(case, which):
    mission = case if which == "case_study" else _random(int(which.split("-")[1]))
    plan = plan_epoch(_epoch(mission))
    assigned, tots = RECORDED[which]
    assert plan.assigned == assigned
    assert {t: r.tot.tot_s for t, r in plan.teams.items() if r.tot} == pytest.approx(
        tots, rel=1e-12
    )


def test_member_boundary_offers_only_candidates_built_and_checked_as_flown(case):
    """The flyable-lengths rule: every candidate offered has its trajectory's length, and
    that trajectory, sampled densely, stays out of every keep-out."""
    threats, lethal = case.threats_m(), case.lethal_radii_m()
    start = VehicleStart((-23000.0, -15000.0), math.radians(200.0))  # a U-turn onto the paths
    _, got = member_boundary(
        threat_graph(case, threats), case, "uav3", start, "T5", lethal_radius_m=lethal
    )
    uav = case.uav("uav3")
    assert len(got.lengths_m) == flyable_count(case)
    for w, length in zip(got.waypoints, got.lengths_m, strict=True):
        traj = build_trajectory(
            w,
            speed_mps=uav.speed_max_mps,
            turn_rate_rad_s=case.trajectory.turn_rate_margin * uav.turn_rate_max_rad_s,
            initial_heading_rad=start.heading_rad,
            turn_radius_m=tg_turn_radius_m(case, uav),
        )
        assert traj.length_m == length
        s = traj.sample_array(0.1)
        xy = np.column_stack([s["east_m"], s["north_m"]])
        assert np.all(polyline_clearance(xy, threats) > lethal + case.planner.lethal_margin_m)


# -- B: keep-outs on what is flown; unreachable targets named -----------------------------


def _one_target_mission(threats: list[dict], *, radar_m: float = 1500.0) -> Mission:
    return mission_from_dict(
        {
            "mission": {
                "name": "keepout",
                "home": {"lat_deg": 40.0, "lon_deg": -111.0},
                "region_m": {
                    "east_min": -20000.0, "east_max": 20000.0,
                    "north_min": -20000.0, "north_max": 20000.0,
                },
            },
            "uav": [
                {
                    "id": f"uav{i + 1}", "start_m": [-15000.0, -6000.0 + 6000.0 * i],
                    "heading_deg": 90.0, "altitude_m": 1000.0 + 100 * i,
                    "speed_min_mps": 90.0, "speed_max_mps": 150.0, "turn_rate_max_deg_s": 12.0,
                }
                for i in range(3)
            ],
            "target": [{"id": "T", "position_m": [8000.0, 0.0], "radar_radius_m": radar_m}],
            "threat": threats,
        }
    )  # fmt: skip


def test_a_target_650_m_from_a_threat_is_planned():
    """Lethal radius 500 m + margin 300 m around a threat 650 m from T: the keep-out lies
    inside T's 1500 m radar circle, where nobody flies, so T is planned."""
    extra = [{"position_m": [-2000.0 + 3000 * i, 5000.0 * (-1) ** i]} for i in range(4)]
    mission = _one_target_mission([{"id": "near", "position_m": [8650.0, 0.0]}, *extra])
    plan = plan_epoch(_epoch(mission))
    assert plan.unreachable == {}
    team = plan.teams["T"]
    assert team.tot is not None and team.members


def _ring(centre: tuple[float, float], radius_m: float, n: int) -> list[dict]:
    return [
        {
            "id": f"ring{i}",
            "position_m": [
                centre[0] + radius_m * math.cos(2 * math.pi * i / n),
                centre[1] + radius_m * math.sin(2 * math.pi * i / n),
            ],
        }
        for i in range(n)
    ]


def test_a_target_surrounded_by_threats_is_named_unreachable_with_vehicle_and_threat():
    mission = _one_target_mission(_ring((8000.0, 0.0), 3000.0, 14))
    plan = plan_epoch(_epoch(mission))
    assert list(plan.unreachable) == ["T"]
    reasons = plan.unreachable["T"]
    assert [r["uav"] for r in reasons] == ["uav1", "uav2", "uav3"]
    for r in reasons:
        assert r["threat"] in {f"ring{i}" for i in range(14)}
        assert r["threat"] in r["reason"] and "keep-out" in r["reason"]
    planner = EpochPlanner(mission)
    threats = Threats(mission.threats_m(), mission.lethal_radii_m(), tuple(mission.threat_ids()))
    tables = {
        u.id: planner.table(u.id, initial_starts(mission)[u.id], ["T"], threats,
                            t_propose_s=0.0, visited=[])
        for u in mission.uavs
    }  # fmt: skip
    assert planner.unreachable(tables) == plan.unreachable
    wire = msgspec.msgpack.decode(msgspec.msgpack.encode(tables["uav1"]), type=CostTable)
    assert wire.unreachable["T"].threat == reasons[0]["threat"]


def test_plan_json_names_unreachable_targets(tmp_path, capsys):
    src = tmp_path / "ring.toml"
    mission = _one_target_mission(_ring((8000.0, 0.0), 3000.0, 14))
    src.write_text(_toml(msgspec.to_builtins(mission)))
    out = tmp_path / "plan.json"
    args = argparse.Namespace(mission=src, json=out, samples=None, starts=None)
    assert plan_cmd.run(args) == 0
    doc = json.loads(out.read_text())
    assert doc["unreachable"]["T"][0]["uav"] == "uav1"
    assert doc["unreachable"]["T"][0]["threat"].startswith("ring")
    for key in ("candidates", "assignment", "value", "search", "vehicles", "teams"):
        assert key in doc
    assert "T is unreachable" in capsys.readouterr().out


def _toml(raw: dict) -> str:
    from tests.conftest import _to_toml

    for key in ("uav", "target", "threat", "popup_threat"):
        if key in raw:
            raw[key] = [{k: v for k, v in item.items() if v is not None} for item in raw[key]]
    return _to_toml(raw)


# -- C: re-assignment without a failed team ------------------------------------------------


def _failed(target: str, members: tuple[str, ...], blocking: tuple[str, ...]) -> TeamResult:
    return TeamResult(target, members, None, 80, {}, "no common TOT", blocking)


def test_compute_assignment_leaves_excluded_vehicles_out_of_their_target(case):
    plan = plan_epoch(_epoch(case))
    planner = EpochPlanner(case)
    threats = Threats(case.threats_m(), case.lethal_radii_m())
    starts = initial_starts(case)
    tables = {
        u: planner.table(u, starts[u], [t.id for t in case.targets], threats,
                         t_propose_s=0.0, visited=[])
        for u in starts
    }  # fmt: skip
    assert compute_assignment(case, tables).assigned == plan.assigned
    failed = {"T4": _failed("T4", ("uav3", "uav4", "uav5"), ("uav5",))}
    again, ex = planner.reassignment(tables, failed)
    assert ex == {"T4": ("uav5",)}
    assert again.assigned["uav5"] != "T4"
    assert again.assigned == compute_assignment(case, dict(reversed(tables.items())), ex).assigned
    worse, ex2 = planner.reassignment(tables, {"T1": _failed("T1", ("uav1", "uav2"), ())}, ex)
    assert ex2 == {"T1": ("uav1", "uav2"), "T4": ("uav5",)}
    assert all(worse.assigned[u] != "T1" for u in ("uav1", "uav2"))
    assert worse.assigned["uav5"] != "T4"


def test_exclusions_name_every_member_when_the_failure_names_none():
    assert exclusions({"T": _failed("T", ("b", "a"), ())}) == {"T": ("a", "b")}


#: Seed 6 of tools/bench_livelock.py: a five-member team whose feasible sets span 82-1947 s
#: had no common TOT with four orbits at most (it held and failed again, epoch after epoch).
def test_a_team_far_apart_meets_by_loitering_as_long_as_its_gap_needs():
    bench = load_tool("tools/bench_livelock.py")
    mission = mission_from_dict(tomllib.loads(bench.mission_text(6)))
    starts = bench.hold_starts(bench.current(), mission, 6)
    plan = plan_epoch(_epoch(mission, starts))
    assert all(team.tot is not None for team in plan.teams.values())
    orbits = [c.orbits for t in plan.teams.values() for c in t.tot.choices.values()]
    assert max(orbits) > mission.intercept.max_orbits
    for team in plan.teams.values():
        for u, c in team.tot.choices.items():
            t_orbit = 2 * math.pi / (0.9 * mission.uav(u).turn_rate_max_rad_s)
            assert c.orbits * t_orbit <= mission.intercept.max_delay_s + 1e-9
            traj = plan.trajectories[u]
            assert traj.duration_s == pytest.approx(team.tot.tot_s, abs=1e-6)


def test_past_max_delay_the_team_is_reassigned_without_its_blocking_members():
    bench = load_tool("tools/bench_livelock.py")
    raw = tomllib.loads(bench.mission_text(6))
    raw["intercept"] = {"max_delay_s": 60.0}
    mission = mission_from_dict(raw)
    plan = plan_epoch(_epoch(mission, bench.hold_starts(bench.current(), mission, 6)))
    assert plan.failed_teams
    for tid, team in plan.failed_teams.items():
        assert "max_delay_s" in team.failure or "no candidate" in team.failure
        assert team.blocking
        for u in team.blocking:
            assert plan.assigned[u] != tid
    assert all(team.tot is not None for team in plan.teams.values())


# -- D: a start inside a keep-out plans its way out ----------------------------------------


def _keep_out(mission: Mission) -> np.ndarray:
    return mission.lethal_radii_m() + mission.planner.lethal_margin_m


@pytest.mark.parametrize("heading_rad", [0.0, 1.6, 3.1, -2.2])
def test_a_start_inside_a_keep_out_gets_candidates_that_leave_it_radially(case, heading_rad):
    threats, lethal, keep = case.threats_m(), case.lethal_radii_m(), _keep_out(case)
    centre = threats[14]  # R15
    start = VehicleStart((centre[0] + 300.0, centre[1] + 100.0), heading_rad, 120.0)
    graph = threat_graph(case, threats)
    ids = [t.id for t in case.targets]
    cands = vehicle_candidates(graph, case, start, ids, uav_id="uav3", lethal_radius_m=lethal)
    radial = np.array([300.0, 100.0]) / math.hypot(300.0, 100.0)
    for t in case.targets:
        assert cands[t.id], t.id
        for p in cands[t.id]:
            w = p.waypoints_m
            assert np.allclose(w[0], start.position_m)
            leg = (w[1] - w[0]) / np.hypot(*(w[1] - w[0]))
            assert leg == pytest.approx(radial)
            assert math.dist(w[1], centre) > keep[14]
            rest = truncate_at_circle(w[1:], np.asarray(t.position_m), t.radar_radius_m)
            assert np.all(polyline_clearance(rest, threats) > keep)
            first = polyline_clearance(w[:2], np.delete(threats, 14, axis=0))
            assert np.all(first > np.delete(keep, 14))
            assert p.length_m == pytest.approx(float(np.hypot(*np.diff(w, axis=0).T).sum()))


def test_the_plan_from_inside_a_keep_out_flies_the_escape_first(case):
    threats = case.threats_m()
    centre = threats[14]
    starts = initial_starts(case)
    starts["uav3"] = VehicleStart((centre[0] + 300.0, centre[1] + 100.0), 2.5, 120.0)
    plan = plan_epoch(_epoch(case, starts))
    target = plan.assigned["uav3"]
    team = plan.teams[target]
    assert team.tot is not None and "uav3" in team.members
    radius = tg_turn_radius_m(case, case.uav("uav3"))
    esc = escape_from(case, starts["uav3"], threats, case.lethal_radii_m(), radius)
    assert esc is not None and esc.circles == ((14,),)
    chosen = plan.boundary["uav3"].waypoints[team.tot.choices["uav3"].candidate]
    assert np.allclose(chosen[:2], esc.waypoints_m)
    traj = plan.trajectories["uav3"]
    assert traj.path_length_m >= esc.length_m + math.dist(esc.waypoints_m[-1], chosen[2])
    assert team.tot.choices["uav3"].orbits == 0  # no loiter inside the keep-out
    s = traj.sample_array(0.5)
    xy = np.column_stack([s["east_m"], s["north_m"]])
    d = np.hypot(*(xy - centre).T)
    out = int(np.flatnonzero(d > _keep_out(case)[14])[0])
    assert np.all(polyline_clearance(xy[out:], threats) > _keep_out(case))


def test_a_start_outside_every_keep_out_has_no_escape(case):
    start = initial_starts(case)["uav1"]
    assert escape_from(case, start, case.threats_m(), case.lethal_radii_m(), 800.0) is None



def _random_track(rng: np.random.Generator) -> tuple[np.ndarray, Trajectory, np.ndarray]:
    """Five random waypoints, their trajectory at 150 m/s and six threats around them."""
    w = np.cumsum(rng.uniform(-6000.0, 6000.0, size=(5, 2)), axis=0)
    traj = build_trajectory(
        w, speed_mps=150.0, turn_rate_rad_s=0.19, initial_heading_rad=float(rng.uniform(-3, 3)),
        turn_radius_m=150.0 / 0.19,
    )  # fmt: skip
    return w, traj, rng.uniform(w.min(axis=0) - 2000.0, w.max(axis=0) + 2000.0, size=(6, 2))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-3.0, 3.0))
def test_flies_clear_decides_as_the_sampled_check(seed, offset_m):
    """Keep-outs drawn around the track's exact clearance, within metres of its edge: the
    exact fast path answers as the 25 m samples do (it defers to them in the band)."""
    from companion.epoch.plan import _flies_clear_sampled, flies_clear

    rng = np.random.default_rng(seed)
    mission = load_mission(MISSIONS / "case_study.toml")
    w, traj, threats = _random_track(rng)
    keep = traj.clearance_m(threats) + offset_m * rng.uniform(0.0, 1.0, size=6) ** 3
    assert mission.uav("uav1").speed_max_mps == 150.0
    assert flies_clear(traj, threats, keep, 150.0) == _flies_clear_sampled(
        traj, threats, keep, 150.0, ()
    )


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-3.0, 3.0))
def test_flies_clear_with_an_exempt_start_decides_as_the_sampled_check(seed, offset_m):
    """A track that starts inside a keep-out (exempt until it leaves it) is sampled for that
    threat only; the others are decided as without an exemption: the answer is the 25 m
    samples' against every threat."""
    from companion.epoch.plan import _flies_clear_sampled, flies_clear

    rng = np.random.default_rng(seed)
    w, traj, threats = _random_track(rng)
    threats[0] = w[0] + rng.uniform(-500.0, 500.0, size=2)  # the start lies in its keep-out
    keep = traj.clearance_m(threats) + offset_m * rng.uniform(0.0, 1.0, size=6) ** 3
    keep[0] = float(np.hypot(*(w[0] - threats[0]))) + rng.uniform(10.0, 1500.0)
    assert flies_clear(traj, threats, keep, 150.0, exempt=(0,)) == _flies_clear_sampled(
        traj, threats, keep, 150.0, (0,)
    )


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.0, 2 * math.pi),
    st.one_of(st.just(0.0), st.floats(0.01, 0.999)),
    st.floats(-math.pi, math.pi),
    st.lists(st.tuples(st.floats(-4000.0, 4000.0), st.floats(-4000.0, 4000.0)), max_size=4),
)
def test_escape_leaves_each_circle_it_starts_in_radially(bearing, depth, heading, others):
    """From anywhere inside a keep-out (with other threats about), every escape leg runs
    radially away from a circle its start lies in, and the last exit is outside them all."""
    mission = load_mission(MISSIONS / "case_study.toml")
    threats = np.array([(0.0, 0.0), *others]).reshape(-1, 2)
    lethal = np.full(len(threats), 500.0)
    keep = lethal + mission.planner.lethal_margin_m
    p = depth * keep[0] * np.array([math.cos(bearing), math.sin(bearing)])
    esc = escape_from(mission, VehicleStart(tuple(p), heading), threats, lethal, 400.0)
    assert esc is not None
    w = esc.waypoints_m
    assert np.allclose(w[0], p)
    for i, circles in enumerate(esc.circles):
        inside = np.hypot(*(threats - w[i]).T) <= keep
        assert set(np.flatnonzero(inside)) == set(circles)
        unit = (w[i + 1] - w[i]) / np.hypot(*(w[i + 1] - w[i]))

        def radial(j: int, i: int = i, unit: np.ndarray = unit) -> bool:
            away = w[i] - threats[j]
            norm = float(np.hypot(*away))
            if norm == 0.0:  # on the threat itself: along the heading
                return bool(np.allclose(unit, [math.cos(heading), math.sin(heading)]))
            return bool(np.allclose(unit, away / norm, atol=1e-9))

        assert any(radial(j) for j in circles)
    if len(esc.circles) < 8:
        assert np.all(np.hypot(*(threats - w[-1]).T) > keep)
    assert esc.length_m == pytest.approx(float(np.hypot(*np.diff(w, axis=0).T).sum()))


def test_the_small_plane_popup_world_stays_plannable_with_both_popups_known():
    """small_plane_popup.toml (the pop-up mission for ArduPlane): once both pop-ups are known
    threats, T1 is still reachable from home and from where each plane is when it learns of
    them (the bundled SITL's detections), so a detection re-plans instead of ending the run."""
    mission = load_mission(MISSIONS / "small_plane_popup.toml")
    known = np.vstack([mission.threats_m(), [p.position_m for p in mission.popup_threats]])
    radii = np.concatenate([mission.lethal_radii_m(),
                            [p.lethal_radius_m for p in mission.popup_threats]])
    for where in ([(0.0, 0.0, 80.0), (0.0, 0.0, 100.0)],
                  [(1045.0, -580.0, 60.0), (201.0, 1115.0, 100.0)]):
        starts = {u.id: VehicleStart((p[0], p[1]), math.radians(90.0 - p[2]), u.speed_max_mps)
                  for u, p in zip(mission.uavs, where, strict=True)}
        epoch = EpochInput(mission, known, starts, ("T1",), radii)
        plan = plan_epoch(epoch)
        assert plan.unreachable == {} and plan.teams["T1"].members, (where, plan.unreachable)


def test_no_candidate_offered_enters_its_target_s_circle_before_its_end(tmp_path) -> None:
    """Random 20 x 30, seed 2003, epoch 16: uav1's 24.4 km candidate to T11 cut into T11's
    radar circle 41 s in (its arc 1687 m from the centre of a 2000 m circle), and three
    members crossed the boundary 125 s before their TOT*. No candidate offered does now."""
    from companion.epoch.pipeline import EpochPlanner, Threats
    from companion.epoch.plan import VehicleStart, _flyable_builds, enters_target_early

    rm = load_tool("tools/random_mission.py")
    path = tmp_path / "team20_3.toml"
    path.write_text(rm.random_mission_toml(seed=2003, uavs=20, targets=30, threats=30,
                                           popups=2, name="team20_3"))  # fmt: skip
    mission = load_mission(path)
    known = Threats.known_of(mission)
    popup = mission.popup_threats[0]  # "popup0", known by then
    known["popup0"] = (tuple(popup.position_m), popup.lethal_radius_m)
    start = VehicleStart((-33193.42309368787, 23878.32398457839),
                         np.radians(90.0 - 157.87969130648656), 135.8223601688542)  # fmt: skip
    cands = EpochPlanner(mission).member_candidates("uav1", start, "T11", Threats.of(known))
    assert cands is not None and len(cands.boundary.lengths_m) >= mission.planner.k
    assert not np.any(np.isclose(cands.boundary.lengths_m, 24390.355, atol=1.0))
    u = mission.uav("uav1")
    for traj in _flyable_builds(mission, u, start, cands.boundary.waypoints):
        assert not enters_target_early(traj, mission, "T11")
