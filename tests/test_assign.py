"""Target manager (companion.assign): eq. (5)-(7), the selectivity rule, exact search."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any
from unittest.mock import patch

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.assign import (
    Satisficing,
    assignment_value,
    median_costs,
    priority_weights,
    satisficing,
    solve_assignment,
    team_configuration_values,
    team_utility,
)
from companion.assign.search import _fits_a_profile

INF = math.inf


def _u(m: int) -> float:
    return 1.0 / (1.0 + math.exp(-3.0 * (m - 2)))


# --- median_costs -----------------------------------------------------------------------------


def test_median_costs_takes_the_median_of_each_pairs_candidates() -> None:
    lengths = [[np.array([1.0, 5.0, 3.0]), np.array([2.0, 4.0])]]
    threats = [[np.array([9.0, 7.0, 8.0]), np.array([1.0, 3.0])]]
    ml, mt = median_costs(lengths, threats)
    assert ml.tolist() == [[3.0, 3.0]]
    assert mt.tolist() == [[8.0, 2.0]]


def test_median_costs_is_inf_where_no_path_reaches_a_target() -> None:
    ml, mt = median_costs([[np.array([]), np.array([2.0])]], [[np.array([]), np.array([1.0])]])
    assert ml[0, 0] == INF and mt[0, 0] == INF
    assert ml[0, 1] == 2.0


def test_median_costs_rejects_mismatched_candidate_counts() -> None:
    with pytest.raises(ValueError, match="lengths"):
        median_costs([[np.array([1.0, 2.0])]], [[np.array([1.0])]])


# --- eq. (5) ------------------------------------------------------------------------------------


def test_acceptability_is_one_for_the_closest_and_zero_for_the_farthest_target() -> None:
    s = satisficing([[10.0, 30.0, 20.0]], [[0.0, 0.0, 0.0]])
    assert s.mu_a[0].tolist() == [1.0, 0.0, 0.5]


def test_rejectability_is_the_normalised_median_threat() -> None:
    s = satisficing([[1.0, 2.0, 3.0]], [[4.0, 2.0, 3.0]])
    assert s.mu_r[0].tolist() == [1.0, 0.0, 0.5]


def test_normalisation_is_per_vehicle() -> None:
    s = satisficing([[10.0, 20.0], [200.0, 100.0]], [[1.0, 2.0], [2.0, 1.0]])
    assert s.mu_a.tolist() == [[1.0, 0.0], [0.0, 1.0]]


def test_one_target_is_both_closest_and_least_exposed() -> None:
    s = satisficing([[42.0]], [[7.0]])
    assert (s.mu_a[0, 0], s.mu_r[0, 0]) == (1.0, 0.0)
    assert s.sets == ((0,),)


def test_equal_costs_make_every_target_satisficing() -> None:
    s = satisficing([[5.0, 5.0, 5.0]], [[2.0, 2.0, 2.0]], selectivity=2.5)
    assert s.sets == ((0, 1, 2),)


def test_unreachable_target_is_never_satisficing_and_not_in_the_normalisation() -> None:
    s = satisficing([[10.0, INF, 20.0]], [[1.0, INF, 0.0]], selectivity=0.0)
    assert 1 not in s.sets[0]
    assert s.mu_a[0].tolist() == [1.0, 0.0, 0.0]
    assert s.mu_r[0].tolist() == [1.0, 1.0, 0.0]
    assert not s.reachable[0, 1]


def test_vehicle_with_no_reachable_target_has_an_empty_set() -> None:
    s = satisficing([[INF, INF], [1.0, 2.0]], [[INF, INF], [1.0, 1.0]])
    assert s.sets[0] == ()


# --- eq. (6) and the selectivity rule -----------------------------------------------------------


def test_satisficing_set_uses_the_strict_inequality() -> None:
    # mu_a = [1, 0.5, 0], mu_r = [0, 0.25, 1]: target 1 has mu_a == 2 mu_r exactly
    s = satisficing([[10.0, 15.0, 20.0]], [[0.0, 1.0, 4.0]], selectivity=2.0)
    assert s.mu_a[0, 1] == 2.0 * s.mu_r[0, 1]
    assert s.sets == ((0,),)
    assert satisficing([[10.0, 15.0, 20.0]], [[0.0, 1.0, 4.0]], selectivity=1.99).sets == ((0, 1),)


def test_larger_selectivity_shrinks_the_set() -> None:
    lengths = [[10.0, 12.0, 15.0, 18.0, 20.0]]
    threats = [[5.0, 3.0, 4.0, 1.0, 0.0]]
    sizes = [len(satisficing(lengths, threats, selectivity=b).sets[0]) for b in (0.5, 1, 2, 4)]
    assert sizes == sorted(sizes, reverse=True) and sizes[0] > sizes[-1]


def test_selectivity_is_lowered_to_the_best_ratio_when_the_set_would_be_empty() -> None:
    # target 0: closest, most exposed (1, 1); target 1: (0.5, 0.8); target 2: farthest, safest
    s = satisficing([[10.0, 15.0, 20.0]], [[10.0, 8.0, 0.0]], selectivity=2.0)
    assert s.sets == ((0,),)
    assert s.selectivity_used[0] == pytest.approx(1.0)


def test_selectivity_is_kept_when_the_set_is_not_empty() -> None:
    s = satisficing([[10.0, 15.0, 20.0], [10.0, 15.0, 20.0]], [[0.0, 8.0, 10.0], [10, 8, 0]],
                    selectivity=2.0)
    assert s.selectivity_used.tolist() == [2.0, pytest.approx(1.0)]


costs = st.lists(st.sampled_from([0.0, 1.0, 2.0, 3.0, 5.0, 8.0, INF]), min_size=1, max_size=6)


@settings(max_examples=150, deadline=None)
@given(lengths=costs, threats=costs, b=st.floats(0.0, 5.0))
def test_lowered_selectivity_is_the_supremum_that_keeps_the_set_non_empty(
    lengths: list[float], threats: list[float], b: float
) -> None:
    n = min(len(lengths), len(threats))
    lens, thr = [lengths[:n]], [[t if math.isfinite(x) else INF for x, t in
                                 zip(lengths[:n], threats[:n], strict=True)]]
    s = satisficing(lens, thr, selectivity=b)
    if not s.reachable.any():
        assert s.sets == ((),)
        return
    assert s.sets[0], "a vehicle with a reachable target always has a satisficing target"
    used = float(s.selectivity_used[0])
    assert used >= 1.0 or used == b
    if used < b:  # lowered: empty at the supremum (strict >), the same set just below it
        assert satisficing(lens, thr, selectivity=used).sets[0] in ((), s.sets[0])
        below = satisficing(lens, thr, selectivity=used * (1 - 1e-9)).sets[0]
        assert below == s.sets[0]


@settings(max_examples=100, deadline=None)
@given(lengths=costs, threats=costs, b=st.floats(0.0, 0.999))
def test_selectivity_below_one_never_needs_lowering(
    lengths: list[float], threats: list[float], b: float
) -> None:
    n = min(len(lengths), len(threats))
    s = satisficing([lengths[:n]], [threats[:n]], selectivity=b)
    assert s.selectivity_used[0] == b


def test_negative_selectivity_is_rejected() -> None:
    with pytest.raises(ValueError, match="selectivity"):
        satisficing([[1.0]], [[1.0]], selectivity=-1.0)


# --- value ------------------------------------------------------------------------------------


def test_team_utility_is_the_papers_sigmoid() -> None:
    assert team_utility(2) == 0.5
    assert team_utility(3) == pytest.approx(_u(3))
    assert team_utility(1) < 0.05 < 0.95 < team_utility(3)


def test_fig4_three_and_three_is_the_best_configuration_of_six() -> None:
    rows = team_configuration_values(6)
    assert rows[0][0] == (3, 3)
    assert rows[0][1] == pytest.approx(2 * _u(3) ** 2)


def test_fig4_four_one_one_is_worth_less_than_five_one() -> None:
    values = dict(team_configuration_values(6))
    assert values[(4, 1, 1)] < values[(5, 1)]


def _sat(
    mu_a: list[list[float]], mu_r: list[list[float]], sets: list[tuple[int, ...]]
) -> Satisficing:
    a, r = np.array(mu_a), np.array(mu_r)
    return Satisficing(mu_a=a, mu_r=r, sets=tuple(sets), selectivity_used=np.ones(len(sets)),
                       reachable=np.ones(a.shape, dtype=bool))


def test_value_is_spread_times_force_plus_epsilon_min_margin() -> None:
    margin = np.array([[0.5, 0.1], [0.2, 0.9], [0.3, 0.3]])
    v = assignment_value([0, 0, 1], margin, (1.0, 1.0), 0.1, [0.0, _u(1), _u(2), _u(3)])
    assert v == pytest.approx(2 * _u(2) * _u(1) + 0.1 * 0.2)


def test_unassigned_vehicles_are_out_of_gamma_and_of_the_minimum() -> None:
    margin = np.array([[-0.9, -0.9], [0.4, 0.1]])
    v = assignment_value([None, 1], margin, (1.0, 1.0), 0.5, [0.0, _u(1), _u(2)])
    assert v == pytest.approx(_u(1) + 0.5 * 0.1)


def test_equal_priorities_reduce_to_the_papers_value_exactly() -> None:
    assert priority_weights([3.7, 3.7, 3.7], 3) == (1.0, 1.0, 1.0)
    rng = np.random.default_rng(4)
    sat = satisficing(rng.uniform(1, 9, (5, 6)), rng.uniform(0, 9, (5, 6)), selectivity=0.5)
    plain = solve_assignment(sat, epsilon=0.01)
    equal = solve_assignment(sat, priority=np.full(6, 0.3), epsilon=0.01)
    assert (equal.assignment, equal.value) == (plain.assignment, plain.value)


def test_priority_weight_is_the_priority_over_the_mean() -> None:
    assert priority_weights([1.0, 3.0], 2) == (0.5, 1.5)


def test_high_priority_target_wins_a_tie_in_team_value() -> None:
    # two vehicles; both targets equally good for both: with equal priorities the lower index
    # wins, a higher priority on target 1 moves the team there
    sat = _sat([[1.0, 1.0]] * 2, [[0.0, 0.0]] * 2, [(0, 1), (0, 1)])
    assert solve_assignment(sat, epsilon=0.01).assignment == (0, 0)
    assert solve_assignment(sat, priority=[1.0, 2.0], epsilon=0.01).assignment == (1, 1)


@pytest.mark.parametrize("priority", [[0.0, 1.0], [1.0, -2.0], [1.0, math.nan], [1.0]])
def test_bad_priorities_are_rejected(priority: list[float]) -> None:
    sat = _sat([[1.0, 1.0]], [[0.0, 0.0]], [(0, 1)])
    with pytest.raises(ValueError, match="priorit"):
        solve_assignment(sat, priority=priority, epsilon=0.01)


def test_negative_epsilon_is_rejected() -> None:
    sat = _sat([[1.0]], [[0.0]], [(0,)])
    with pytest.raises(ValueError, match="epsilon"):
        solve_assignment(sat, epsilon=-0.1)


def test_unknown_method_is_rejected() -> None:
    sat = _sat([[1.0]], [[0.0]], [(0,)])
    with pytest.raises(ValueError, match="method"):
        solve_assignment(sat, epsilon=0.1, method="greedy")  # type: ignore[arg-type]


# --- search -----------------------------------------------------------------------------------


def test_ties_go_to_the_lowest_target_index() -> None:
    sat = _sat([[1.0, 1.0, 1.0]] * 3, [[0.0, 0.0, 0.0]] * 3, [(0, 1, 2)] * 3)
    for method in ("search", "enumerate"):
        assert solve_assignment(sat, epsilon=0.01, method=method).assignment == (0, 0, 0)


def test_ties_go_to_the_lowest_vehicle_index_first() -> None:
    # six identical vehicles, two identical targets: two teams of three (Fig. 4's best); of the
    # 20 tied assignments the lexicographically smallest puts vehicles 0-2 on target 0
    sat = _sat([[1.0, 1.0]] * 6, [[0.0, 0.0]] * 6, [(0, 1)] * 6)
    for method in ("search", "enumerate"):
        res = solve_assignment(sat, epsilon=0.01, method=method)
        assert res.assignment == (0, 0, 0, 1, 1, 1)


def test_epsilon_term_picks_the_team_whose_worst_member_has_the_best_margin() -> None:
    margin_a = [[0.9, 0.2], [0.8, 0.3]]
    sat = _sat(margin_a, [[0.0, 0.0], [0.0, 0.0]], [(0, 1), (0, 1)])
    assert solve_assignment(sat, epsilon=0.01).assignment == (0, 0)


def test_vehicle_without_reachable_target_is_left_unassigned() -> None:
    sat = satisficing([[INF, INF], [1.0, 2.0], [1.0, 2.0]], [[INF, INF], [1.0, 1.0], [1, 1]])
    res = solve_assignment(sat, epsilon=0.01)
    assert res.assignment == (None, 0, 0)
    assert res.value == pytest.approx(_u(2) + 0.01 * 1.0)


def test_nobody_reachable_gives_value_zero_and_no_assignment() -> None:
    sat = satisficing([[INF], [INF]], [[INF], [INF]])
    for method in ("search", "enumerate"):
        res = solve_assignment(sat, epsilon=0.01, method=method)
        assert (res.assignment, res.value, res.satisficing_space) == ((None, None), 0.0, 1)


def test_result_reports_the_exhaustive_and_satisficing_spaces() -> None:
    sat = _sat([[1.0, 0.5, 0.0]] * 2, [[0.0, 0.0, 0.0]] * 2, [(0, 1), (0,)])
    res = solve_assignment(sat, epsilon=0.01)
    assert (res.exhaustive_space, res.satisficing_space) == (9, 2)


def test_same_input_gives_the_same_assignment() -> None:
    rng = np.random.default_rng(11)
    sat = satisficing(rng.uniform(1, 9, (7, 9)), rng.uniform(0, 9, (7, 9)))
    runs = {solve_assignment(sat, epsilon=0.01) for _ in range(3)}
    assert len(runs) == 1


def test_search_visits_fewer_nodes_than_the_satisficing_space() -> None:
    rng = np.random.default_rng(3)
    sat = satisficing(rng.uniform(1, 9, (6, 10)), rng.uniform(0, 9, (6, 10)), selectivity=0.5)
    res = solve_assignment(sat, epsilon=0.01)
    assert res.nodes_visited * 50 < res.satisficing_space


@st.composite
def instances(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, float, float, list[float] | None]:
    m = draw(st.integers(1, 5))
    n = draw(st.integers(1, 6))
    grid = st.sampled_from([0.0, 1.0, 2.0, 3.0, 4.0, 6.0, INF])  # coarse: many exact ties
    lengths = np.array(draw(st.lists(st.lists(grid, min_size=n, max_size=n), min_size=m,
                                     max_size=m)))
    threats = np.array(draw(st.lists(st.lists(grid, min_size=n, max_size=n), min_size=m,
                                     max_size=m)))
    b = draw(st.sampled_from([0.0, 0.5, 1.0, 1.5, 2.5]))
    eps = draw(st.sampled_from([0.0, 1e-3, 0.01, 0.2, 1.0]))
    prio = draw(st.one_of(st.none(), st.lists(st.sampled_from([0.5, 1.0, 2.0, 3.0]),
                                              min_size=n, max_size=n)))
    return lengths, threats, b, eps, prio


@settings(max_examples=400, deadline=None)
@given(instances())
def test_search_and_enumeration_return_the_same_assignment_and_value(
    inst: tuple[np.ndarray, np.ndarray, float, float, list[float] | None],
) -> None:
    lengths, threats, b, eps, prio = inst
    sat = satisficing(lengths, threats, selectivity=b)
    fast = solve_assignment(sat, priority=prio, epsilon=eps, method="search")
    ref = solve_assignment(sat, priority=prio, epsilon=eps, method="enumerate")
    assert fast.assignment == ref.assignment
    assert fast.value == ref.value
    assert ref.nodes_visited == ref.satisficing_space


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(3, 7), n=st.integers(3, 9))
def test_search_matches_enumeration_on_continuous_costs(seed: int, m: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    sat = satisficing(rng.uniform(10, 100, (m, n)), rng.uniform(0, 50, (m, n)),
                      selectivity=float(rng.choice([1.0, 1.5, 2.0])))
    prio = rng.uniform(0.5, 3, n) if seed % 2 else None
    fast = solve_assignment(sat, priority=prio, epsilon=0.01)
    ref = solve_assignment(sat, priority=prio, epsilon=0.01, method="enumerate")
    assert (fast.assignment, fast.value) == (ref.assignment, ref.value)


@st.composite
def tied_teams(draw: st.DrawFn) -> tuple[Satisficing, float, list[float] | None]:
    """Up to 7 vehicles with few distinct margins: many equal V' and equal min margins."""
    m = draw(st.integers(3, 7))
    n = draw(st.integers(2, 6))
    level = st.sampled_from([0.0, 0.25, 0.5, 1.0])
    mu_a = np.array(draw(st.lists(st.lists(level, min_size=n, max_size=n), min_size=m,
                                  max_size=m)))
    sets = tuple(tuple(sorted(draw(st.sets(st.integers(0, n - 1), min_size=1, max_size=3))))
                 for _ in range(m))
    eps = draw(st.sampled_from([0.0, 0.01, 0.3, 1.0]))
    prio = draw(st.one_of(st.none(), st.lists(st.sampled_from([1.0, 2.0]), min_size=n,
                                              max_size=n)))
    return _sat(mu_a.tolist(), np.zeros((m, n)).tolist(), list(sets)), eps, prio


@settings(max_examples=200, deadline=None)
@given(tied_teams())
def test_search_matches_enumeration_on_larger_teams_with_tied_margins(
    inst: tuple[Satisficing, float, list[float] | None],
) -> None:
    sat, eps, prio = inst
    fast = solve_assignment(sat, priority=prio, epsilon=eps)
    ref = solve_assignment(sat, priority=prio, epsilon=eps, method="enumerate")
    assert (fast.assignment, fast.value) == (ref.assignment, ref.value)


def test_search_at_20_by_30_beats_every_sampled_assignment() -> None:
    rng = np.random.default_rng(5)
    sat = satisficing(rng.uniform(10, 100, (20, 30)), rng.uniform(0, 50, (20, 30)),
                      selectivity=0.6)
    res = solve_assignment(sat, epsilon=0.01)
    weights = priority_weights(np.ones(30), 30)
    utilities = [0.0] + [team_utility(k) for k in range(1, 21)]
    sampled = [assignment_value([int(rng.choice(s)) for s in sat.sets], sat.margin, weights,
                                0.01, utilities) for _ in range(2000)]
    assert res.value >= max(sampled)
    assert res.value == assignment_value(res.assignment, sat.margin, weights, 0.01, utilities)


# --- the team-size profiles' cut ---------------------------------------------------------------

DATA = Path(__file__).parent / "data"


def test_started_teams_fit_a_profile_only_as_different_teams_of_it() -> None:
    profile = [(4, 3, 3, 3, 3)]
    assert _fits_a_profile([0, 4, 0, 3, 1], profile)
    assert not _fits_a_profile([0, 4, 0, 4, 1], profile)  # one place of 4
    assert not _fits_a_profile([1] * 6, profile)  # six teams, five places
    assert _fits_a_profile([0, 4, 4], [(4, 3, 3, 3, 3), (4, 4, 4, 4)])


#: the search with one of its cuts taken out, or its step's top found another way: none
#: changes the assignment (a cut only removes subtrees without a solution)
_UNCUT = {
    "no profile cut": ("_fits_a_profile", {"return_value": True}),
    "no new-teams cut": ("_new_teams_possible", {"return_value": True}),
}
_TOPS = {
    "bisection to the end": ("_CLIMB_MARGINS", {"new": -1}),
    "climbing from the first witness": ("_CLIMB_MARGINS", {"new": 10**6}),
    "climbing the last 4 margins": ("_CLIMB_MARGINS", {"new": 4}),
}


def _solve_with(change: str, sat: Satisficing) -> Any:
    name, how = {**_UNCUT, **_TOPS}[change]
    with patch(f"companion.assign.search.{name}", **how):
        return solve_assignment(sat, epsilon=0.01)


def _epoch(name: str) -> Satisficing:
    d = np.load(DATA / f"assign_20x30_{name}.npz")
    return satisficing(d["median_length_m"], d["median_threat"], selectivity=1.0)


def test_the_profile_cut_keeps_the_assignment_of_a_20_x_30_epoch_and_its_search_short() -> None:
    """Seed 2004's 20 x 30, epoch 3: 16 bidders (4 committed), 28 targets. Only teams of
    (4, 3, 3, 3, 3) reach the top V'; with team sizes 3..4 alone the search tried two teams of
    4 for 67 442 nodes (300 ms on every member, the 9 s epoch of that run)."""
    sat = _epoch("seed2004_epoch3")
    cut, uncut = solve_assignment(sat, epsilon=0.01), _solve_with("no profile cut", sat)
    assert (cut.assignment, cut.value) == (uncut.assignment, uncut.value)
    assert cut.nodes_visited < 1000 < 60_000 < uncut.nodes_visited


def test_climbing_to_the_top_of_a_step_keeps_the_assignment_and_spares_refutations() -> None:
    """Seed 2000's 20 x 30, epoch 2 (the first planned: 20 bidders, 30 targets), whose
    search was 284 ms on each of 20 members. Only (4, 4, 4, 4, 4) reaches the top V', and the
    bisection for the top of its step refuted six cuts just above it (1 261-7 373 nodes each);
    climbing the last margins refutes one (new-teams cut off in both, as it was then)."""
    sat = _epoch("seed2000_epoch2")
    with patch("companion.assign.search._new_teams_possible", return_value=True):
        climbed = solve_assignment(sat, epsilon=0.01)
        bisected = _solve_with("bisection to the end", sat)
    assert (climbed.assignment, climbed.value) == (bisected.assignment, bisected.value)
    assert climbed.nodes_visited < 12_000 < 25_000 < bisected.nodes_visited


def test_the_new_teams_cut_keeps_the_assignment_of_that_epoch_and_halves_its_search() -> None:
    """The same epoch: its one refutation left (profile (4, 4, 4, 4, 4)) searched states whose
    vehicles beyond the started teams' room had fewer untouched targets that four of them
    can reach than the teams they need."""
    sat = _epoch("seed2000_epoch2")
    cut, uncut = solve_assignment(sat, epsilon=0.01), _solve_with("no new-teams cut", sat)
    assert (cut.assignment, cut.value) == (uncut.assignment, uncut.value)
    assert cut.nodes_visited < 6_000 < 10_000 < uncut.nodes_visited


@pytest.mark.parametrize("change", [*_UNCUT, *_TOPS])
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(10, 20), n=st.integers(5, 30))
def test_no_cut_and_no_way_to_a_steps_top_changes_the_assignment(
    change: str, seed: int, m: int, n: int
) -> None:
    """Teams too large to enumerate (the profile cut shortens about one search in four)."""
    rng = np.random.default_rng(seed)
    sat = satisficing(rng.uniform(10, 100, (m, n)), rng.uniform(0, 50, (m, n)),
                      selectivity=float(rng.choice([1.0, 1.5, 2.0])))
    got, other = solve_assignment(sat, epsilon=0.01), _solve_with(change, sat)
    assert (got.assignment, got.value) == (other.assignment, other.value)
    if change in _UNCUT:
        assert got.nodes_visited <= other.nodes_visited
