"""Tests of companion.intercept: coordination functions, TOT*, adaptive k and loiter orbits."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.intercept import (
    CoordinationFunction,
    NoCommonTOT,
    coordination_function,
    plan_team,
    segment_cost,
    team_tot,
)

KAPPA = 0.25
TAU_S = 2.0 * math.pi / 0.2  # one loiter circle at c = 0.2 rad/s


def _cf(lengths, threats, vmin=100.0, vmax=150.0, vnom=125.0, kappa=KAPPA, **kw):
    return coordination_function(
        lengths,
        threats,
        speed_min_mps=vmin,
        speed_max_mps=vmax,
        speed_nom_mps=vnom,
        kappa=kappa,
        **kw,
    )


def _brute(lengths, threats, vmin, vmax, vnom, kappa, t):
    """Min over the raw candidate segments at TOTs ``t`` (+inf where none is feasible)."""
    L = np.asarray(lengths)[:, None]
    J = np.asarray(threats)[:, None]
    cost = kappa * L + (1 - kappa) * J * vnom * t[None, :] / L
    inside = (t[None, :] >= L / vmax) & (t[None, :] <= L / vmin)
    return np.where(inside, cost, np.inf).min(axis=0)


@st.composite
def members(draw, max_k=8):
    k = draw(st.integers(1, max_k))
    lengths = draw(st.lists(st.floats(5e3, 1e5), min_size=k, max_size=k))
    threats = draw(st.lists(st.floats(0.0, 5e4), min_size=k, max_size=k))
    vmin = draw(st.floats(20.0, 200.0))
    vmax = vmin * draw(st.floats(1.05, 2.0))
    vnom = draw(st.floats(vmin, vmax))
    return lengths, threats, vmin, vmax, vnom


def _member_cf(m, kappa=KAPPA):
    lengths, threats, vmin, vmax, vnom = m
    return _cf(lengths, threats, vmin, vmax, vnom, kappa)


# --- coordination function -----------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(members(), st.floats(0.0, 1.0))
def test_envelope_equals_min_of_segments_and_is_never_above_any(m, kappa):
    lengths, threats, vmin, vmax, vnom = m
    cf = _member_cf(m, kappa)
    t = np.linspace(min(lengths) / vmax, max(lengths) / vmin, 2001)
    env = cf.evaluate(t)
    brute = _brute(lengths, threats, vmin, vmax, vnom, kappa, t)
    tol = 1e-7 * np.maximum(1.0, np.abs(np.where(np.isfinite(brute), brute, 0.0)))
    assert np.array_equal(np.isfinite(env), np.isfinite(brute))
    finite = np.isfinite(brute)
    assert np.all(np.abs(env[finite] - brute[finite]) <= tol[finite])


@settings(max_examples=100, deadline=None)
@given(members())
def test_feasible_set_is_union_of_speed_ranges(m):
    lengths, _, vmin, vmax, _ = m
    cf = _member_cf(m)
    ranges = sorted((L / vmax, L / vmin) for L in lengths)
    merged: list[list[float]] = []
    for lo, hi in ranges:
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    assert np.allclose(np.asarray(cf.feasible_s), np.asarray(merged), rtol=1e-12)


def test_each_piece_names_the_candidate_that_realises_it():
    cf = _cf([30000.0, 33000.0, 45000.0], [900.0, 400.0, 0.0])
    for (lo, hi, c_lo, c_hi), cand in zip(cf.segments, cf.segment_candidate, strict=True):
        mid = 0.5 * (lo + hi)
        expected = segment_cost(
            cf.lengths_m[cand],
            cf.threat_costs[cand],
            mid,
            orbits=0,
            speed_nom_mps=125.0,
            kappa=KAPPA,
        )
        assert 0.5 * (c_lo + c_hi) == pytest.approx(float(expected), rel=1e-12)


def test_crossing_segments_switch_candidate_at_their_intersection():
    # Short but threatened (cost rises with time exposed) vs long and safe: they cross once.
    cf = _cf([30000.0, 34000.0], [1200.0, 0.0], vmin=100.0, vmax=150.0)
    a = (KAPPA * 30000.0, 0.75 * 1200.0 * 125.0 / 30000.0)
    b = (KAPPA * 34000.0, 0.0)
    cross = (b[0] - a[0]) / (a[1] - b[1])
    assert 34000.0 / 150.0 < cross < 300.0
    assert cf.segment_candidate == [0, 1]
    assert cf.segments[0][1] == pytest.approx(cross, rel=1e-12)
    assert cf.feasible_s == [(200.0, 340.0)]


def test_gap_between_candidates_gives_two_feasible_intervals():
    cf = _cf([20000.0, 40000.0], [0.0, 0.0])
    assert cf.feasible_s == [(20000.0 / 150.0, 200.0), (40000.0 / 150.0, 400.0)]


def test_no_candidates_give_an_empty_function():
    cf = _cf([], [])
    assert cf.segments == [] and cf.feasible_s == []


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"vmin": 150.0, "vmax": 100.0}, "speed_min_mps < speed_max_mps"),
        ({"kappa": 1.5}, "kappa"),
        ({"max_orbits": 2}, "orbit_time_s"),
    ],
)
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _cf([30000.0], [10.0], **kwargs)


def test_negative_length_is_refused():
    with pytest.raises(ValueError, match="lengths_m"):
        _cf([-1.0], [10.0])


# --- serialisation -------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(members(), st.integers(0, 2))
def test_msgpack_round_trip_is_lossless(m, orbits):
    lengths, threats, vmin, vmax, vnom = m
    cf = _cf(lengths, threats, vmin, vmax, vnom, orbit_time_s=TAU_S, max_orbits=orbits)
    back = msgspec.msgpack.decode(msgspec.msgpack.encode(cf), type=CoordinationFunction)
    assert back == cf


def test_plain_shape_is_json_with_segment_quadruples():
    cf = _cf([30000.0, 33000.0], [900.0, 400.0])
    plain = msgspec.json.decode(msgspec.json.encode(cf.to_plain()))
    assert set(plain) >= {"segments", "segment_candidate", "segment_orbits", "feasible_s"}
    assert all(len(s) == 4 for s in plain["segments"])
    assert "version" not in plain
    assert CoordinationFunction.from_plain(plain) == cf


def test_malformed_function_is_refused_on_decode():
    plain = _cf([30000.0, 33000.0], [900.0, 400.0]).to_plain()
    plain["segment_candidate"] = [0, 7]
    with pytest.raises(msgspec.ValidationError, match="candidate 7"):
        CoordinationFunction.from_plain(plain)


# --- team TOT ------------------------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(st.lists(members(), min_size=1, max_size=4))
def test_team_tot_is_feasible_and_no_grid_tot_is_cheaper(team):
    fs = {f"u{i}": _member_cf(m) for i, m in enumerate(team)}
    lo = max(min(m[0]) / m[3] for m in team)
    hi = min(max(m[0]) / m[2] for m in team)
    grid = np.linspace(lo, hi, 4001) if lo <= hi else np.empty(0)
    total = sum(
        (_brute(m[0], m[1], m[2], m[3], m[4], KAPPA, grid) for m in team), np.zeros(grid.size)
    )
    if not np.isfinite(total).any():
        try:
            res = team_tot(fs)
        except NoCommonTOT:
            return
        # The grid may miss a feasible sliver; then TOT* must still be feasible (checked below).
        total = np.array([np.inf])
    else:
        res = team_tot(fs)
    for f in fs.values():
        assert any(lo_ <= res.tot_s <= hi_ for lo_, hi_ in f.feasible_s)
    assert res.total_cost <= float(total.min()) + 1e-7 * max(1.0, abs(res.total_cost))


@settings(max_examples=100, deadline=None)
@given(st.lists(members(), min_size=1, max_size=4))
def test_members_fly_their_chosen_path_at_a_speed_in_range_that_meets_tot(team):
    fs = {f"u{i}": _member_cf(m) for i, m in enumerate(team)}
    try:
        res = team_tot(fs)
    except NoCommonTOT:
        return
    for mid, choice in res.choices.items():
        f = fs[mid]
        assert f.speed_min_mps <= choice.speed_mps <= f.speed_max_mps
        assert choice.length_m == f.lengths_m[choice.candidate]
        assert choice.length_m / choice.speed_mps == pytest.approx(res.tot_s, rel=1e-9)
        assert choice.orbits == 0 and choice.extension_m == 0.0


def test_single_member_team_is_its_own_minimum():
    cf = _cf([30000.0, 33000.0, 45000.0], [900.0, 400.0, 0.0])
    res = team_tot({"solo": cf})
    t = np.linspace(200.0, 450.0, 100001)
    assert res.total_cost == pytest.approx(float(np.min(cf.evaluate(t))), rel=1e-9)
    assert res.tot_s == pytest.approx(200.0)


def test_result_does_not_depend_on_mapping_order():
    a = _cf([30000.0, 33000.0], [900.0, 400.0])
    b = _cf([36000.0, 40000.0], [2000.0, 100.0], vmin=110.0, vmax=160.0)
    c = _cf([28000.0], [5000.0], vmin=90.0, vmax=130.0)
    one = team_tot({"a": a, "b": b, "c": c})
    other = team_tot({"c": c, "a": a, "b": b})
    assert msgspec.msgpack.encode(one) == msgspec.msgpack.encode(other)
    assert list(one.choices) == ["a", "b", "c"]


def test_ties_go_to_the_smallest_tot():
    # Zero threat: cost = kappa * L, flat in TOT, so every feasible TOT ties.
    res = team_tot({"a": _cf([30000.0], [0.0]), "b": _cf([31000.0], [0.0])})
    assert res.tot_s == pytest.approx(31000.0 / 150.0, rel=1e-12)


def test_disjoint_feasible_sets_raise_with_the_offending_members():
    a = _cf([20000.0], [0.0])
    b = _cf([22000.0], [0.0])
    far = _cf([60000.0], [0.0])
    with pytest.raises(NoCommonTOT) as info:
        team_tot({"a": a, "b": b, "far": far})
    assert info.value.members == ("far",)
    assert info.value.pairs == (("a", "far"), ("b", "far"))
    assert info.value.feasible_s["far"] == [(400.0, 600.0)]


def test_two_disjoint_members_are_both_named():
    with pytest.raises(NoCommonTOT) as info:
        team_tot({"a": _cf([20000.0], [0.0]), "far": _cf([60000.0], [0.0])})
    assert info.value.members == ("a", "far")


# --- loiter orbits -------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(members(max_k=3), st.integers(1, 3), st.floats(0.1, 50.0))
def test_orbit_chords_lie_within_tolerance_above_true_cost(m, max_orbits, tol):
    lengths, threats, vmin, vmax, vnom = m
    cf = _cf(
        lengths,
        threats,
        vmin,
        vmax,
        vnom,
        orbit_time_s=TAU_S,
        max_orbits=max_orbits,
        orbit_cost_tol=tol,
    )
    assert cf.max_error <= tol
    for (lo, hi, c_lo, c_hi), cand, n in zip(
        cf.segments, cf.segment_candidate, cf.segment_orbits, strict=True
    ):
        t = np.linspace(lo, hi, 9)
        chord = c_lo + (t - lo) / max(hi - lo, 1e-300) * (c_hi - c_lo)
        true = segment_cost(
            lengths[cand],
            threats[cand],
            t,
            orbits=n,
            speed_nom_mps=vnom,
            kappa=KAPPA,
            orbit_time_s=TAU_S,
        )
        slack = 1e-9 * np.abs(true) + 1e-9
        assert np.all(chord >= true - slack)
        assert np.all(chord <= true + tol + slack)


def test_orbit_variant_shifts_tot_range_by_whole_circle_times():
    cf = _cf([30000.0], [0.0], orbit_time_s=TAU_S, max_orbits=2)
    assert cf.feasible_s[0][0] == pytest.approx(200.0)
    assert cf.feasible_s[-1][1] == pytest.approx(300.0 + 2 * TAU_S)


def test_orbit_threat_cost_is_charged_per_circle():
    t = 250.0 + TAU_S
    base = segment_cost(
        30000.0, 0.0, t, orbits=1, speed_nom_mps=125.0, kappa=KAPPA, orbit_time_s=TAU_S
    )
    risky = segment_cost(
        30000.0,
        0.0,
        t,
        orbits=1,
        speed_nom_mps=125.0,
        kappa=KAPPA,
        orbit_time_s=TAU_S,
        orbit_threat_per_m=0.5,
    )
    assert float(risky - base) == pytest.approx(0.75 * 0.5 * TAU_S * 125.0)


def test_member_choice_reports_loiter_extension():
    near = _cf([20000.0], [0.0], orbit_time_s=TAU_S, max_orbits=4)
    far = _cf([40000.0], [0.0])
    res = team_tot({"near": near, "far": far})
    c = res.choices["near"]
    assert c.orbits >= 1
    assert c.extension_m == pytest.approx(c.orbits * TAU_S * c.speed_mps)
    assert c.length_m / c.speed_mps + c.orbits * TAU_S == pytest.approx(res.tot_s, rel=1e-9)
    assert 100.0 <= c.speed_mps <= 150.0


def test_safe_loiterer_flies_slowest_so_its_orbits_are_shortest():
    # Orbit length 2 pi V / c grows with V, so with no threat the best is the slowest speed on
    # the fewest orbits that reach the other member's window: the END of a piece, not a start.
    near = _cf([20000.0], [0.0], orbit_time_s=TAU_S, max_orbits=3)
    far = _cf([40000.0], [0.0])
    res = team_tot({"near": near, "far": far})
    assert res.tot_s == pytest.approx(200.0 + 3 * TAU_S, rel=1e-12)  # near's last feasible TOT
    assert res.choices["near"].orbits == 3
    assert res.choices["near"].speed_mps == pytest.approx(100.0, rel=1e-9)


# --- plan_team -----------------------------------------------------------------------------


def _source(table):
    """Candidate callable over fixed lists (best first), counting the calls."""
    calls: list[tuple[str, int]] = []

    def candidates(member, k):
        calls.append((member, k))
        lengths, threats = table[member]
        return lengths[:k], threats[:k]

    return candidates, calls


def _limits(member):
    return {
        "speed_min_mps": 100.0,
        "speed_max_mps": 150.0,
        "speed_nom_mps": 125.0,
        "orbit_time_s": TAU_S,
    }


def test_plan_team_doubles_k_for_the_non_overlapping_members_until_they_meet():
    near_lengths = [20000.0 + 10.0 * i for i in range(10)] + [36000.0] * 10
    table = {
        "far": ([45000.0 + i for i in range(40)], [0.0] * 40),
        "near": (near_lengths, [0.0] * 20),
    }
    src, calls = _source(table)
    plan = plan_team(["near", "far"], src, _limits, kappa=KAPPA, k=5, k_max=40)
    assert plan.k_used == 20
    assert {m: len(f.lengths_m) for m, f in plan.functions.items()} == {"far": 20, "near": 20}
    assert plan.tot.choices["near"].length_m == 36000.0
    assert calls == [("far", 5), ("near", 5), ("far", 10), ("near", 10), ("far", 20), ("near", 20)]
    assert all(f.max_orbits == 0 for f in plan.functions.values())


def test_plan_team_leaves_k_of_overlapping_members_alone():
    table = {
        "a": ([45000.0] * 8, [0.0] * 8),
        "b": ([46000.0] * 8, [0.0] * 8),
        "near": ([20000.0] * 4 + [40000.0] * 4, [0.0] * 8),
    }
    src, _ = _source(table)
    plan = plan_team(list(table), src, _limits, kappa=KAPPA, k=2, k_max=8)
    assert {m: len(f.lengths_m) for m, f in plan.functions.items()} == {"a": 2, "b": 2, "near": 8}
    assert plan.tot.choices["near"].length_m == 40000.0


def test_plan_team_falls_back_to_orbits_when_k_is_exhausted():
    table = {"far": ([45000.0], [0.0]), "near": ([20000.0, 20500.0], [0.0, 0.0])}
    src, _ = _source(table)
    plan = plan_team(["near", "far"], src, _limits, kappa=KAPPA, k=1, k_max=8, max_orbits=5)
    assert plan.functions["near"].max_orbits == 5
    assert plan.tot.choices["near"].orbits >= 1
    assert plan.tot.choices["far"].orbits == 0


def test_plan_team_without_orbits_fails_clearly():
    table = {"far": ([45000.0], [0.0]), "near": ([20000.0], [0.0])}
    src, _ = _source(table)
    with pytest.raises(NoCommonTOT, match="after raising k"):
        plan_team(["near", "far"], src, _limits, kappa=KAPPA, k=1, k_max=4, max_orbits=1)
    with pytest.raises(NoCommonTOT, match="after raising k") as info:
        plan_team(["near", "far"], src, _limits, kappa=KAPPA, k=1, k_max=4)
    assert info.value.members == ("far", "near")
    assert info.value.k == {"far": 2, "near": 2}  # asked for 2, each source had only 1


def test_plan_team_succeeds_first_time_when_sets_overlap():
    table = {"a": ([30000.0], [100.0]), "b": ([32000.0], [50.0])}
    src, calls = _source(table)
    plan = plan_team(["b", "a"], src, _limits, kappa=KAPPA, k=10)
    tot, k_used, functions = plan
    assert calls == [("a", 10), ("b", 10)]
    assert k_used == 10 and set(functions) == {"a", "b"} and tot.tot_s > 0.0


@settings(max_examples=60, deadline=None)
@given(st.lists(members(max_k=4), min_size=1, max_size=3), st.integers(1, 3))
def test_team_tot_with_orbits_is_optimal_within_the_chord_tolerance(team, max_orbits):
    fs = {f"u{i}": _cf(*m, orbit_time_s=TAU_S, max_orbits=max_orbits) for i, m in enumerate(team)}
    lo = max(min(m[0]) / m[3] for m in team)
    hi = min(max(m[0]) / m[2] + max_orbits * TAU_S for m in team)
    grid = np.linspace(lo, hi, 4001)
    total = np.zeros(grid.size)
    for lengths, threats, vmin, vmax, vnom in team:
        best = np.full(grid.size, np.inf)
        for n in range(max_orbits + 1):
            for L, J in zip(lengths, threats, strict=True):
                inside = (grid - n * TAU_S >= L / vmax) & (grid - n * TAU_S <= L / vmin)
                cost = segment_cost(
                    L, J, np.where(inside, grid, L / vmax + n * TAU_S), orbits=n,
                    speed_nom_mps=vnom, kappa=KAPPA, orbit_time_s=TAU_S,
                )  # fmt: skip
                best = np.minimum(best, np.where(inside, cost, np.inf))
        total += best
    try:
        res = team_tot(fs)
    except NoCommonTOT:
        assert not np.isfinite(total).any()
        return
    slack = sum(f.max_error for f in fs.values()) + 1e-7 * abs(res.total_cost)
    assert res.total_cost <= float(total.min()) + slack
    for mid, c in res.choices.items():
        f = fs[mid]
        assert f.speed_min_mps <= c.speed_mps <= f.speed_max_mps
        assert c.length_m / c.speed_mps + c.orbits * TAU_S == pytest.approx(res.tot_s, rel=1e-9)


# --- plan_team's delay stage: as many orbits as the gap needs --------------------------------


def test_plan_team_loiters_as_many_orbits_as_the_gap_between_feasible_sets_needs():
    """near arrives in [133, 200] s at the latest, far from 600 s: at least
    ceil(400 / TAU_S) orbits, far more than max_orbits, found in one pass."""
    table = {"far": ([90000.0], [0.0]), "near": ([20000.0], [0.0])}
    src, _ = _source(table)
    plan = plan_team(
        ["near", "far"], src, _limits, kappa=KAPPA, k=1, k_max=1, max_orbits=2,
        max_delay_s=900.0,
    )  # fmt: skip
    need = math.ceil((600.0 - 200.0) / TAU_S)
    near = plan.tot.choices["near"]
    assert near.orbits >= need > 2
    assert near.orbits * TAU_S <= 900.0
    assert plan.tot.choices["far"].orbits == 0
    assert plan.tot.tot_s == pytest.approx(near.length_m / near.speed_mps + near.orbits * TAU_S)
    assert plan.functions["near"].segment_orbits and min(plan.functions["near"].segment_orbits) > 0


def test_plan_team_past_max_delay_names_who_would_wait_how_long():
    table = {"far": ([90000.0], [0.0]), "near": ([20000.0], [0.0])}
    src, _ = _source(table)
    with pytest.raises(NoCommonTOT, match=r"max_delay_s = 300 s.*near 400 s too early") as info:
        plan_team(
            ["near", "far"], src, _limits, kappa=KAPPA, k=1, k_max=1, max_orbits=2,
            max_delay_s=300.0,
        )  # fmt: skip
    assert info.value.members == ("near",)


def test_a_member_without_an_orbit_time_never_loiters():
    table = {"far": ([90000.0], [0.0]), "near": ([20000.0], [0.0])}
    src, _ = _source(table)

    def limits(member):
        lim = _limits(member)
        if member == "near":
            del lim["orbit_time_s"]
        return lim

    with pytest.raises(NoCommonTOT, match="near"):
        plan_team(
            ["near", "far"], src, limits, kappa=KAPPA, k=1, k_max=1, max_orbits=2,
            max_delay_s=900.0,
        )  # fmt: skip


@settings(max_examples=40, deadline=None)
@given(
    st.floats(15000.0, 40000.0),
    st.floats(45000.0, 150000.0),
    st.floats(0.0, 2000.0),
)
def test_a_two_member_gap_within_the_delay_bound_always_meets(near_m, far_m, threat):
    """Whatever the gap, if the early member's wait fits max_delay_s, there is a TOT*
    every member flies within its speed range."""
    table = {"far": ([far_m], [threat]), "near": ([near_m], [threat])}
    src, _ = _source(table)
    wait = far_m / 150.0 - near_m / 100.0
    plan = plan_team(
        ["near", "far"], src, _limits, kappa=KAPPA, k=1, k_max=1, max_orbits=0,
        max_delay_s=max(wait, 0.0) + 2.0 * TAU_S,
    )  # fmt: skip
    for c in plan.tot.choices.values():
        assert 100.0 - 1e-9 <= c.speed_mps <= 150.0 + 1e-9
        assert c.length_m / c.speed_mps + c.orbits * TAU_S == pytest.approx(plan.tot.tot_s)


def test_coordination_function_with_min_orbits_offers_only_those_circles():
    cf = coordination_function(
        [30000.0], [0.0], speed_min_mps=100.0, speed_max_mps=150.0, speed_nom_mps=125.0,
        kappa=KAPPA, orbit_time_s=TAU_S, max_orbits=5, min_orbits=3,
    )  # fmt: skip
    assert set(cf.segment_orbits) == {3, 4, 5}
    assert cf.feasible_s[0][0] == pytest.approx(200.0 + 3 * TAU_S)
    with pytest.raises(ValueError, match="min_orbits"):
        coordination_function(
            [30000.0], [0.0], speed_min_mps=100.0, speed_max_mps=150.0, speed_nom_mps=125.0,
            kappa=KAPPA, orbit_time_s=TAU_S, max_orbits=2, min_orbits=3,
        )  # fmt: skip


@pytest.mark.parametrize("seed", range(4))
def test_the_scalar_sweep_gives_the_numpy_sweeps_envelope_bit_for_bit(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Small envelopes are swept on Python floats (``_sweep_scalar``; here at every size):
    the same pieces and segments as the numpy sweep, on candidates' segments (ties of length
    and threat, loiter variants) and on raw segments that share ends, values and slopes."""
    import companion.intercept.coordination as coord

    rng = np.random.default_rng(seed)

    def sweeps(segs, cand, orbs):
        out = []
        for cap in (0, 10**9):
            monkeypatch.setattr(coord, "_SCALAR_SWEEP_MAX", cap)
            out.append(coord._lower_envelope(segs, cand, orbs))
        return out

    cases = []
    for trial in range(300):
        k = int(rng.integers(1, 12))
        lengths = rng.uniform(5000.0, 60000.0, k)
        if trial % 3 == 0:
            lengths[: k // 2] = lengths[0]
        threats = rng.uniform(0.0, 5000.0, k) if trial % 4 else np.full(k, 100.0)
        orbits = int(rng.integers(0, 3)) if trial % 2 else 0
        segs, cand, orbs, _ = coord._candidate_segments(
            lengths, threats, 80.0, float(rng.uniform(100.0, 200.0)), 120.0,
            float(rng.choice([0.0, 0.25, 1.0])), 60.0 if orbits else None, orbits,
            float(rng.uniform(0.0, 2.0)), float(rng.choice([1.0, 1e4])),
        )  # fmt: skip
        cases.append((segs, cand, orbs))
    for trial in range(300):
        m = int(rng.integers(1, 30))
        t0 = rng.choice(np.arange(0.0, 50.0, 5.0), m) if trial % 2 else rng.uniform(0, 100, m)
        t1 = t0 + (np.full(m, 5.0) if trial % 3 == 0 else rng.uniform(0.5, 60.0, m))
        c0 = rng.choice([0.0, 1.0, 2.0], m) if trial % 4 == 0 else rng.uniform(0, 100, m)
        segs = np.column_stack([t0, t1, c0, c0 + rng.uniform(-50.0, 50.0, m)])
        cases.append((segs, rng.integers(0, 5, m), rng.integers(0, 2, m)))
    for segs, cand, orbs in cases:
        (p_np, w_np), (p_py, w_py) = sweeps(segs, cand, orbs)
        assert w_py == w_np
        assert len(p_py) == len(p_np)
        assert all(np.array_equal(a, b) for a, b in zip(p_py, p_np, strict=True))


def _loiter_chords_one_by_one(L, t0, t1, base, slope, kappa, orbit_time_s, orbits, q, v_nom,
                              tol):  # fmt: skip
    """The loiter variants' chords as they were built before ``_loiter_segments``: one
    ``np.linspace`` per (orbit count, candidate), the reference it must equal bit for bit."""
    rows, cands, orbs, err = [], [], [], 0.0
    for n in orbits:
        tau = int(n) * float(orbit_time_s)
        const = (1.0 - kappa) * q * tau * v_nom
        for i in range(L.size):
            a_coef = kappa * tau * L[i]
            lo, hi = 1.0 / math.sqrt(t0[i]), 1.0 / math.sqrt(t1[i])  # s ** -0.5, exactly
            m = max(1, math.ceil((lo - hi) * math.sqrt(a_coef / tol)))
            u = np.linspace(lo, hi, m + 1)
            s = 1.0 / (u * u)
            s[0], s[-1] = t0[i], t1[i]
            c = base[i] + slope[i] * s + a_coef / s + const
            rows.append(np.column_stack([s[:-1] + tau, s[1:] + tau, c[:-1], c[1:]]))
            cands.append(np.full(m, i))
            orbs.append(np.full(m, int(n), dtype=np.int64))
            err = max(err, a_coef * float(np.max(np.diff(u) ** 2)))
    return np.concatenate(rows), np.concatenate(cands), np.concatenate(orbs), err


@pytest.mark.parametrize("seed", range(3))
def test_the_loiter_variants_built_at_once_are_the_one_by_one_chords_bit_for_bit(
    seed: int,
) -> None:
    """``_loiter_segments`` builds every (orbit count, candidate) variant in one pass: the
    same chords, candidates, orbit counts and chord error as a ``linspace`` per variant, with
    length ties, kappa 0 and 1, and several tolerances."""
    import companion.intercept.coordination as coord

    rng = np.random.default_rng(seed)
    for trial in range(400):
        k = int(rng.integers(1, 25))
        L = rng.uniform(2000.0, 90000.0, k)
        if trial % 7 == 0:
            L[: k // 2] = L[0]
        v_min = float(rng.uniform(60.0, 120.0))
        v_max = v_min * float(rng.uniform(1.05, 2.0))
        v_nom = float(rng.uniform(v_min, v_max))
        kappa = float(rng.choice([0.0, 1.0, rng.uniform()]))
        t0, t1 = L / v_max, L / v_min
        slope = (1.0 - kappa) * rng.uniform(0.0, 50.0, k) * v_nom / L
        base = kappa * L
        tau_s, q = float(rng.uniform(20.0, 120.0)), float(rng.uniform(0.0, 1e-3))
        tol = float(rng.choice([0.1, 1.0, 10.0]))
        orbits = np.arange(int(rng.integers(1, 3)), int(rng.integers(3, 6)))
        (rows, cand, orbs), err = coord._loiter_segments(
            t0, t1, L, base, slope, kappa, tau_s, orbits, q, v_nom, tol
        )
        want = _loiter_chords_one_by_one(L, t0, t1, base, slope, kappa, tau_s, orbits, q,
                                         v_nom, tol)  # fmt: skip
        assert np.array_equal(rows, want[0]) and np.array_equal(cand, want[1])
        assert np.array_equal(orbs, want[2]) and orbs.dtype == np.int64 and err == want[3]
