"""The epoch pipeline (``companion.epoch.plan``): what it promises every member's trajectory."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest

from companion.epoch.pipeline import plan_epoch
from companion.epoch.plan import (
    EpochInput,
    MissionPlan,
    VehicleStart,
    egress_trajectory,
    initial_starts,
    member_limits,
    start_clearance_m,
    tg_accel_mps2,
    tg_turn_radius_m,
    wind_reserve_mps,
)
from companion.geometry import compass_deg_to_heading_rad, polyline_clearance
from companion.mission import Mission, load_mission

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


@pytest.fixture(scope="module")
def case() -> Mission:
    return load_mission(MISSIONS / "case_study.toml")


def _plan(
    mission: Mission, starts: dict[str, VehicleStart], open_targets: list[str]
) -> MissionPlan:
    threats = np.array([t.position_m for t in mission.threats], dtype=float)
    lethal = np.array([t.lethal_radius_m for t in mission.threats], dtype=float)
    return plan_epoch(EpochInput(mission, threats, starts, tuple(open_targets), lethal))


def _assert_trajectories_keep_the_plan(
    mission: Mission, plan: MissionPlan, plan_starts: dict[str, VehicleStart] | None = None
) -> int:
    """Every member arrives on its target's boundary at TOT*, not before, within its turn-rate
    bound and clear of every lethal radius and of the keep-out margin around it. Returns the
    number of trajectories checked."""
    threats = np.array([t.position_m for t in mission.threats], dtype=float)
    lethal = np.array([t.lethal_radius_m for t in mission.threats], dtype=float)
    checked = 0
    for tid, team in plan.teams.items():
        if team.tot is None:
            continue
        target = next(t for t in mission.targets if t.id == tid)
        for u in team.members:
            traj = plan.trajectories[u]
            uav = mission.uav(u)
            c = mission.trajectory.turn_rate_margin * uav.turn_rate_max_rad_s
            assert traj.duration_s == pytest.approx(team.tot.tot_s, abs=1e-6), (tid, u)
            assert traj.max_turn_rate_rad_s <= c * (1 + 1e-12), (tid, u)
            s = traj.sample_array(0.25)
            xy = np.column_stack([s["east_m"], s["north_m"]])
            d = np.hypot(*(xy - np.asarray(target.position_m)).T)
            inside = np.nonzero(d < target.radar_radius_m - 1.0)[0]
            first_in = s["t_s"][inside[0]] if len(inside) else math.inf
            assert first_in >= traj.duration_s - 0.5, (tid, u, traj.duration_s - first_in)
            v0 = plan_starts[u].speed_mps if plan_starts else None
            slowing_loiter = team.tot.choices[u].orbits and v0 is not None and v0 > traj.speed_mps
            if v0 is not None and not slowing_loiter:  # (a loiter slowing down keeps a step)
                assert s["speed_mps"][0] == pytest.approx(v0), (tid, u)
                dv = np.abs(np.diff(s["speed_mps"])) / np.maximum(np.diff(s["t_s"]), 1e-9)
                assert np.all(dv <= tg_accel_mps2(mission, uav) * (1 + 1e-9)), (tid, u)
            clearance = polyline_clearance(xy, threats)
            # every candidate offered was checked as flown (flyable_candidates)
            assert np.all(clearance > lethal + mission.planner.lethal_margin_m), (tid, u)
            checked += 1
    return checked


#: The case study's first target layout, on which the epoch below was recorded.
FIRST_LAYOUT_M = {
    "T1": (-6000.0, 22000.0),
    "T2": (12000.0, 21000.0),
    "T3": (22000.0, 8000.0),
    "T4": (22000.0, -10000.0),
    "T5": (10000.0, -21000.0),
    "T6": (18000.0, -2000.0),
}


def test_a_reassigned_team_after_a_strike_flies_exactly_its_tot(case):
    """Recorded from a flight: five vehicles leaving T6's boundary for T4, four of them
    starting with a U-turn. With the turn radius set by the agreed speed, the TG could match
    the length at the top speed but not at the agreed 120 m/s (its initial turn could not be
    compensated at the smaller radius): four members reached T4's boundary 10 s early."""
    case = msgspec.structs.replace(
        case,
        targets=[msgspec.structs.replace(t, position_m=FIRST_LAYOUT_M[t.id]) for t in case.targets],
    )
    recorded = {
        "uav1": ((19771.180211577688, -1871.6129636551386), 289.7598584356899),
        "uav2": ((19771.207943804242, -1871.6171216512594), 289.7598584356899),
        "uav3": ((19701.60590846925, -1930.5651283091802), 292.1204988409751),
        "uav4": ((17325.381130256217, -3586.7998420530785), 47.323955122230124),
        "uav5": ((19791.089918329406, -1874.4690547640575), 289.82982675462904),
    }
    starts = {u: VehicleStart(p, compass_deg_to_heading_rad(h)) for u, (p, h) in recorded.items()}
    plan = _plan(case, starts, ["T1", "T2", "T4"])
    team = plan.teams["T4"]
    assert team.members == ("uav1", "uav2", "uav3", "uav4", "uav5")
    assert _assert_trajectories_keep_the_plan(case, plan) == 5
    slow = [u for u in team.members if team.tot.choices[u].speed_mps < 125.0]
    assert slow, "the case needs members slower than the top speed"
    for u in slow:  # flown below the rate bound, on the top speed's radius
        traj = plan.trajectories[u]
        radius = tg_turn_radius_m(case, case.uav(u))
        turning = [p for p in traj.primitives if p.turn_rate_rad_s]
        assert all(p.speed_mps / abs(p.turn_rate_rad_s) == pytest.approx(radius) for p in turning)


def _random_starts(
    mission: Mission, rng: np.random.Generator, with_speed: bool
) -> dict[str, VehicleStart]:
    """Every vehicle anywhere in the region, any heading (and any speed of its range)."""
    reg = mission.mission.region_m
    return {
        u.id: VehicleStart(
            (rng.uniform(reg.east_min, reg.east_max), rng.uniform(reg.north_min, reg.north_max)),
            rng.uniform(-math.pi, math.pi),
            rng.uniform(u.speed_min_mps, u.speed_max_mps) if with_speed else None,
        )
        for u in mission.uavs
    }


@pytest.mark.parametrize("with_speed", [False, True], ids=["speed-unknown", "speed-known"])
@pytest.mark.parametrize("seed", range(6))
def test_random_starts_give_trajectories_that_keep_the_plan(case, seed, with_speed):
    """Vehicles anywhere in the region with any heading (and any speed), any subset of targets
    open. With the speed known, every trajectory also starts at it and changes speed no
    faster than the TG's acceleration."""
    rng = np.random.default_rng(seed)
    starts = _random_starts(case, rng, with_speed)
    ids = [t.id for t in case.targets]
    open_targets = sorted(rng.choice(ids, size=rng.integers(1, len(ids) + 1), replace=False))
    plan = _plan(case, starts, list(open_targets))
    _assert_trajectories_keep_the_plan(case, plan, starts)


def test_flyable_candidates_offers_only_candidates_checked_as_flown(case):
    """Every candidate offered to the team (the adaptive k included) has its TG trajectory's
    length and was checked clear of the keep-out: none is planned on a bare path length."""
    from companion.epoch.plan import (
        boundary_candidates,
        flyable_candidates,
        flyable_count,
        threat_graph,
        vehicle_candidates,
    )
    from companion.trajectory import build_trajectory

    threats = np.array([t.position_m for t in case.threats], dtype=float)
    lethal = np.array([t.lethal_radius_m for t in case.threats], dtype=float)
    start = VehicleStart((-23000.0, -15000.0), math.radians(200.0))  # a U-turn onto the paths
    wide = vehicle_candidates(
        threat_graph(case, threats),
        case,
        start,
        ["T5"],
        k=case.intercept.k_max,
        uav_id="uav3",
        lethal_radius_m=lethal,
    )["T5"]
    bc = boundary_candidates(case, "T5", wide, threats)
    n = flyable_count(case)
    fly = flyable_candidates(case, "uav3", start, bc, n, threats_m=threats, lethal_radius_m=lethal)
    assert len(bc.lengths_m) > n >= len(fly.lengths_m) > 0
    uav = case.uav("uav3")
    for w, length in zip(fly.waypoints, fly.lengths_m, strict=True):
        traj = build_trajectory(
            w,
            speed_mps=uav.speed_max_mps,
            turn_rate_rad_s=0.9 * uav.turn_rate_max_rad_s,
            initial_heading_rad=start.heading_rad,
            turn_radius_m=tg_turn_radius_m(case, uav),
        )
        assert traj.length_m == pytest.approx(length, rel=1e-12)
        s = traj.sample_array(0.25)
        xy = np.column_stack([s["east_m"], s["north_m"]])
        assert np.all(polyline_clearance(xy, threats) > lethal + case.planner.lethal_margin_m)


@pytest.mark.parametrize("seed", range(4))
def test_a_member_that_starts_late_still_arrives_at_tot_from_where_it_flew_on(case, seed):
    """An epoch agreed after its start: the member flew on straight for ``delay`` seconds.
    Its late trajectory starts there, at its speed, keeps the turn-rate bound and the
    keep-out, and reaches the boundary at the same TOT* (``delay`` less to fly); a delay that
    leaves no time to fly the path gets none (the agent then holds and plans again)."""
    from companion.epoch.plan import late_trajectory

    rng = np.random.default_rng(seed)
    threats = np.array([t.position_m for t in case.threats], dtype=float)
    lethal = np.array([t.lethal_radius_m for t in case.threats], dtype=float)
    starts = _random_starts(case, rng, with_speed=True)
    plan = _plan(case, starts, [t.id for t in case.targets])
    flown = 0
    for tid, team in plan.teams.items():
        if team.tot is None:
            continue
        target = next(t for t in case.targets if t.id == tid)
        for u in team.members:
            s0 = starts[u]
            delay = float(rng.uniform(1.0, 5.0))
            p = np.asarray(s0.position_m) + s0.speed_mps * delay * np.array(
                [math.cos(s0.heading_rad), math.sin(s0.heading_rad)]
            )
            late_start = VehicleStart((float(p[0]), float(p[1])), s0.heading_rad, s0.speed_mps)
            args = (case, u, late_start, plan.boundary[u], team)
            kw = {"threats_m": threats, "lethal_radius_m": lethal}
            assert late_trajectory(*args, team.tot.tot_s - 0.5, **kw) is None
            traj = late_trajectory(*args, delay, **kw)
            if traj is None:  # out of reach from there (speed range or keep-out): checked
                continue
            flown += 1
            uav = case.uav(u)
            assert traj.duration_s == pytest.approx(team.tot.tot_s - delay, abs=0.05), (tid, u)
            s = traj.sample_array(0.25)
            assert (s["east_m"][0], s["north_m"][0]) == pytest.approx(tuple(p), abs=1e-6)
            assert s["speed_mps"][0] == pytest.approx(s0.speed_mps) or team.tot.choices[u].orbits
            c = case.trajectory.turn_rate_margin * uav.turn_rate_max_rad_s
            assert traj.max_turn_rate_rad_s <= c * (1 + 1e-12)
            xy = np.column_stack([s["east_m"], s["north_m"]])
            d = np.hypot(*(xy - np.asarray(target.position_m)).T)
            end = traj.sample(traj.duration_s)
            r_end = math.dist((end.east_m, end.north_m), target.position_m)
            assert r_end == pytest.approx(target.radar_radius_m, abs=1.0), (tid, u)
            inside = np.nonzero(d < target.radar_radius_m - 1.0)[0]
            assert not len(inside) or s["t_s"][inside[0]] >= traj.duration_s - 0.5, (tid, u)
            assert np.all(polyline_clearance(xy, threats) > lethal + case.planner.lethal_margin_m)
    assert flown >= 2


def test_boundary_candidates_drop_a_grazing_entry_while_a_steeper_one_exists(case):
    """A path whose leg crosses the radar circle as a chord 0.98 R from the centre enters at
    11.5 degrees: its reference dips metres into the circle and a vehicle a few metres off
    never crosses. It is dropped when a steeper candidate exists, kept when it is the only
    one (a grazing entry is better than no plan)."""
    from companion.epoch.plan import boundary_candidates
    from companion.planner.paths import CandidatePath

    target = case.targets[0]
    c = np.asarray(target.position_m, dtype=float)
    r = target.radar_radius_m
    threats = np.array([t.position_m for t in case.threats], dtype=float)

    def path(*points: tuple[float, float]) -> CandidatePath:
        w = c + np.array(points, dtype=float) * r
        return CandidatePath(w, float(np.hypot(*np.diff(w, axis=0).T).sum()), 0.0, 0.0)

    grazing = path((-6.0, 0.98), (6.0, 0.98), (0.0, 0.0))
    steep = path((-6.0, 0.5), (0.0, 0.0))
    both = boundary_candidates(case, target.id, [grazing, steep], threats)
    assert len(both.waypoints) == 1
    entry = both.waypoints[0][-1]
    assert math.dist(entry, c) == pytest.approx(r)
    ray = np.array([-6.0, 0.5]) / math.hypot(-6.0, 0.5)  # the steep path's radial last leg
    assert entry == pytest.approx(c + r * ray)
    alone = boundary_candidates(case, target.id, [grazing], threats)
    assert len(alone.waypoints) == 1
    assert alone.waypoints[0][-1][1] - c[1] == pytest.approx(0.98 * r)


@pytest.mark.parametrize(("wind", "reserve"), [(0.0, 0.0), (0.9, 0.0), (1.0, 2.0), (3.1, 4.5),
                                               (5.0, 6.5), (math.nan, 0.0)])
def test_the_wind_reserve_rounds_the_wind_up_and_ignores_a_calm(wind, reserve):
    assert wind_reserve_mps(wind) == reserve


def test_a_wind_reserve_narrows_the_planned_speed_range_at_both_ends(case):
    uav = case.uavs[0]
    start = initial_starts(case)[uav.id]
    calm = member_limits(case, uav.id, start, np.zeros((0, 2)))
    windy = member_limits(case, uav.id, replace(start, wind_reserve_mps=5.0), np.zeros((0, 2)))
    assert windy["speed_max_mps"] == pytest.approx(calm["speed_max_mps"] - 5.0)
    assert windy["speed_min_mps"] == pytest.approx(calm["speed_min_mps"] + 5.0)


def test_a_tailwind_towards_the_target_keeps_its_reserve_at_the_low_end(case):
    uav = case.uavs[0]
    start = initial_starts(case)[uav.id]
    target = (start.position_m[0] + 3000.0, start.position_m[1])  # east of the start
    calm = member_limits(case, uav.id, start, np.zeros((0, 2)), target_m=target)
    tail = replace(start, wind_reserve_mps=2.0, wind_en=(2.0, 0.0))
    lim = member_limits(case, uav.id, tail, np.zeros((0, 2)), target_m=target)
    assert lim["speed_min_mps"] == pytest.approx(calm["speed_min_mps"] + 2.0)
    assert lim["speed_max_mps"] == pytest.approx(calm["speed_max_mps"] - 1.0)


def test_in_a_wind_the_range_planned_is_of_true_airspeeds(case):
    uav = case.uavs[0]
    start = replace(initial_starts(case)[uav.id], wind_reserve_mps=1.0, tas_per_eas=1.05)
    lim = member_limits(case, uav.id, start, np.zeros((0, 2)))
    v_min, v_max = 1.05 * uav.speed_min_mps, 1.05 * uav.speed_max_mps
    margin = case.intercept.speed_margin * (v_max - v_min)
    assert (lim["speed_min_mps"], lim["speed_max_mps"]) == (
        pytest.approx(v_min + margin + 1.0), pytest.approx(v_max - margin - 1.0))


def test_in_a_wind_the_turns_are_planned_for_the_top_speed_over_the_ground(case):
    uav = case.uavs[0]
    start = initial_starts(case)[uav.id]
    calm = tg_turn_radius_m(case, uav, start)
    assert calm == tg_turn_radius_m(case, uav) == pytest.approx(
        uav.speed_max_mps / (case.trajectory.turn_rate_margin * uav.turn_rate_max_rad_s))
    # a measured wind below the reserve's floor plans as in calm
    assert tg_turn_radius_m(case, uav, replace(start, wind_en=(3.0, 4.0))) == calm
    windy = replace(start, wind_reserve_mps=6.5, wind_en=(3.0, 4.0), tas_per_eas=1.1)
    assert tg_turn_radius_m(case, uav, windy) == pytest.approx(
        calm * (1.1 * uav.speed_max_mps + 5.0) / uav.speed_max_mps)
    # and the trajectory from there is built on that radius
    plan = plan_epoch(EpochInput(case, case.threats_m(), {**initial_starts(case), uav.id: windy},
                                 tuple(t.id for t in case.targets), case.lethal_radii_m()))
    traj = plan.trajectories[uav.id]
    turns = [p for p in traj.primitives if p.turn_rate_rad_s != 0.0 and p.source != "loiter"]
    assert turns, "the case study's first leg begins with turns"
    radius = tg_turn_radius_m(case, uav, windy)
    assert min(1.0 / abs(p.curvature_1pm) for p in turns) >= radius * (1.0 - 1e-9) > calm


def test_a_wind_reserve_beyond_the_range_leaves_a_tenth_of_it_to_plan_in(case):
    uav = case.uavs[0]
    start = replace(initial_starts(case)[uav.id], wind_reserve_mps=1e4)
    lim = member_limits(case, uav.id, start, np.zeros((0, 2)))
    span = uav.speed_max_mps - uav.speed_min_mps
    assert lim["speed_max_mps"] - lim["speed_min_mps"] == pytest.approx(0.1 * span)


def test_an_egress_flies_a_start_too_close_to_a_target_out_to_where_it_plans_for_it(case):
    """Heading straight at a target 500 m outside its radar circle (no plan from there:
    its initial turn would cut in), the egress turns and flies out; from its end the target
    is planned and assigned."""
    target = case.targets[0]
    centre = np.asarray(target.position_m, dtype=float)
    start = VehicleStart(tuple(centre + [target.radar_radius_m + 500.0, 0.0]), math.pi, 25.0)
    no_threats = np.zeros((0, 2))
    got = egress_trajectory(case, "uav1", start, [target.id], no_threats, None)
    assert got is not None and got[0] == target.id
    traj = got[1]
    end = traj.sample(traj.duration_s)
    out = VehicleStart((end.east_m, end.north_m), end.heading_rad, end.speed_mps)
    gap = float(np.hypot(end.east_m - centre[0], end.north_m - centre[1]))
    assert gap > target.radar_radius_m + start_clearance_m(case, "uav1", out)
    plan = _plan(case, {**initial_starts(case), "uav1": out}, [target.id])
    assert plan.assigned["uav1"] == target.id and "uav1" in plan.trajectories
    far = VehicleStart(tuple(centre + [gap + 1.0, 0.0]), 0.0, 25.0)
    assert egress_trajectory(case, "uav1", far, [target.id], no_threats, None) is None


def test_an_egress_turns_off_the_line_away_where_a_threat_blocks_it(case):
    target = case.targets[0]
    centre = np.asarray(target.position_m, dtype=float)
    start = VehicleStart(tuple(centre + [target.radar_radius_m + 500.0, 0.0]), 0.0, 25.0)
    threat = centre + [target.radar_radius_m + 4000.0, 0.0]  # on the line directly away
    got = egress_trajectory(case, "uav1", start, [target.id], threat[None, :], np.array([800.0]))
    assert got is not None
    samples = got[1].sample_array(1.0)
    track = np.column_stack([samples["east_m"], samples["north_m"]])
    keep_out = 800.0 + case.planner.lethal_margin_m
    assert polyline_clearance(track, threat[None, :])[0] > keep_out
    assert abs(track[-1, 1] - centre[1]) > 1000.0  # it left the line directly away
