"""The assignment search's fast parts against their plain references (companion.assign.search).

The bound and the team-size check are rewritten for speed; the search must not notice: the
bound is the same float bit for bit, the check the same boolean, and whole searches visit
the same nodes and return the same G*.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import companion.assign.search as search
from companion.assign import satisficing, solve_assignment
from companion.assign.value import _v_prime, priority_weights


def reference_bound(dec: search._Decomposed, counts: list[int], avail: list[int],
                    remaining: int, stop: float = math.inf) -> float:
    """The relaxation of the module docstring as first written: unit gains level by level
    (always in full: ``stop`` is ignored)."""
    log_u, gain, weights = dec.log_u, dec.gain, dec.weights
    base = 0.0
    w_c = 0.0
    mult = [0] * (dec.n_vehicles + 1)
    new_caps: list[int] = []
    new_w: list[float] = []
    for j in range(dec.n_targets):
        c = counts[j]
        a = avail[j]
        if c:
            base += log_u[c]
            w_c += weights[j]
            for m in range(c, c + a):
                mult[m] += 1
        elif a:
            new_caps.append(a)
            new_w.append(weights[j])
    if remaining == 0:
        return _v_prime({j: c for j, c in enumerate(counts) if c},
                        weights, dec.utilities) if w_c else -math.inf
    new_caps.sort(reverse=True)
    new_w.sort(reverse=True)
    best = -math.inf
    w_k = w_c
    for k in range(min(remaining, len(new_caps)) + 1):
        if k:
            w_k += new_w[k - 1]
            for m in range(1, new_caps[k - 1]):
                mult[m] += 1
        need = remaining - k
        s = 0.0
        m = 1
        while need > 0 and m < len(mult):
            take = mult[m] if mult[m] < need else need
            s += take * gain[m]
            need -= take
            m += 1
        if need > 0 or w_k == 0.0:
            continue
        value = w_k * math.exp(base + k * log_u[1] + s)
        if value > best:
            best = value
    if best == -math.inf:
        return -math.inf
    return best * (1.0 + search._BOUND_RTOL) + 1e-13


def reference_completable(counts: list[int], sizes: tuple[int, int, int],
                          left: list[tuple[int, ...]]) -> bool:
    """The team-size check as first written: target tuples, augmenting paths."""
    s_min, s_max, k_max = sizes
    started = [(j, c) for j, c in enumerate(counts) if c]
    if len(started) > k_max or any(c > s_max for _, c in started):
        return False
    may_start = len(started) < k_max
    if sum(s_max - c for _, c in started) + (k_max - len(started)) * s_max < len(left):
        return False
    if any(not any(counts[t] < s_max and (counts[t] or may_start) for t in o) for o in left):
        return False
    need = [(j, s_min - c) for j, c in started if c < s_min]
    if sum(d for _, d in need) > len(left):
        return False
    owners: dict[int, list[int]] = {j: [] for j, _ in need}
    for v, o in enumerate(left):
        for t in o:
            if t in owners:
                owners[t].append(v)
    match: dict[int, int] = {}

    def augment(j: int, seen: set[int]) -> bool:
        for v in owners[j]:
            if v not in seen:
                seen.add(v)
                if v not in match or augment(match[v], seen):
                    match[v] = j
                    return True
        return False

    return all(augment(j, set()) for j, d in need for _ in range(d))


def _mask(targets: tuple[int, ...]) -> int:
    return sum(1 << t for t in targets)


@st.composite
def bound_states(draw: st.DrawFn) -> tuple[search._Decomposed, list[int], list[int], int]:
    m = draw(st.integers(1, 22))
    n = draw(st.integers(1, 32))
    prio = draw(st.one_of(st.none(), st.lists(st.sampled_from([0.5, 1.0, 2.0, 3.7]),
                                              min_size=n, max_size=n)))
    sat = satisficing(np.ones((m, n)), np.zeros((m, n)))
    weights = priority_weights(np.ones(n) if prio is None else prio, n)
    dec = search._Decomposed(sat, weights, 0.01)
    placed = draw(st.integers(0, m))
    counts = [0] * n
    for t in draw(st.lists(st.integers(0, n - 1), min_size=placed, max_size=placed)):
        counts[t] += 1
    remaining = draw(st.integers(0, m - placed))
    avail = [draw(st.integers(0, remaining)) for _ in range(n)]
    return dec, counts, avail, remaining


@settings(max_examples=600, deadline=None)
@given(bound_states())
def test_bound_is_bit_for_bit_the_reference_relaxation(
    state: tuple[search._Decomposed, list[int], list[int], int],
) -> None:
    dec, counts, avail, remaining = state
    fast = dec._vprime_bound(list(counts), list(avail), remaining)
    ref = reference_bound(dec, counts, avail, remaining)
    assert fast == ref or (math.isnan(fast) and math.isnan(ref))


@settings(max_examples=400, deadline=None)
@given(bound_states(), st.floats(0.0, 40.0))
def test_bound_stopped_early_compares_with_the_stop_as_the_full_bound(
    state: tuple[search._Decomposed, list[int], list[int], int], stop: float
) -> None:
    dec, counts, avail, remaining = state
    early = dec._vprime_bound(list(counts), list(avail), remaining, stop)
    ref = reference_bound(dec, counts, avail, remaining)
    assert (early >= stop) == (ref >= stop)
    assert early <= ref


@st.composite
def size_states(draw: st.DrawFn) -> tuple[list[int], tuple[int, int, int], list[tuple[int, ...]]]:
    n = draw(st.integers(1, 14))
    counts = draw(st.lists(st.integers(0, 5), min_size=n, max_size=n))
    s_min = draw(st.integers(1, 5))
    s_max = draw(st.integers(s_min, 6))
    k_max = draw(st.integers(1, 13))
    left = draw(st.lists(st.sets(st.integers(0, n - 1), min_size=1, max_size=n), max_size=14))
    return counts, (s_min, s_max, k_max), [tuple(sorted(o)) for o in left]


@settings(max_examples=1500, deadline=None)
@given(size_states())
def test_team_size_check_is_the_reference_check(
    state: tuple[list[int], tuple[int, int, int], list[tuple[int, ...]]],
) -> None:
    counts, sizes, left = state
    fast = search._teams_completable(counts, sizes, [_mask(o) for o in left])
    assert fast == reference_completable(counts, sizes, left)


def _completions_exist(counts: list[int], sizes: tuple[int, int, int],
                       left: list[tuple[int, ...]]) -> bool:
    """Brute force: some choice of a target per vehicle ``left`` ends with every team
    in ``s_min..s_max`` and at most ``k_max`` teams."""
    s_min, s_max, k_max = sizes
    for choice in itertools.product(*left):
        final = list(counts)
        for t in choice:
            final[t] += 1
        teams = [c for c in final if c]
        if len(teams) <= k_max and all(s_min <= c <= s_max for c in teams):
            return True
    return False


@settings(max_examples=1500, deadline=None)
@given(size_states())
def test_the_new_teams_check_never_refutes_a_state_that_can_be_completed(
    state: tuple[list[int], tuple[int, int, int], list[tuple[int, ...]]],
) -> None:
    counts, sizes, left = state
    left = left[:6]
    avail = [sum(t in o for o in left) for t in range(len(counts))]
    if _completions_exist(counts, sizes, left):
        assert search._new_teams_possible(counts, avail, sizes, [_mask(o) for o in left])


def test_the_new_teams_check_refutes_what_the_team_size_check_lets_through() -> None:
    """Two started teams of 4 (full), four vehicles left for teams of exactly 4: each of
    the untouched targets 2, 3 is reachable by two of them only."""
    counts, sizes = [4, 4, 0, 0], (4, 4, 3)
    left = [(2,), (3,), (2,), (3,)]
    masks = [_mask(o) for o in left]
    avail = [sum(t in o for o in left) for t in range(4)]
    assert search._teams_completable(counts, sizes, masks)
    assert not _completions_exist(counts, sizes, left)
    assert not search._new_teams_possible(counts, avail, sizes, masks)


def test_augmenting_paths_agree_with_halls_condition_beyond_ten_teams() -> None:
    rng = np.random.default_rng(11)
    for _ in range(300):
        n_teams = int(rng.integers(1, 9))
        owners = [int(rng.integers(0, 1 << 10)) for _ in range(n_teams)]
        demand = [int(rng.integers(0, 3)) for _ in range(n_teams)]
        hall = all(
            bin(_union(owners, s)).count("1") >= sum(d for i, d in enumerate(demand) if s >> i & 1)
            for s in range(1 << n_teams)
        )
        assert search._places_matched(owners, demand) == hall


def _union(owners: list[int], subset: int) -> int:
    out = 0
    for i, o in enumerate(owners):
        if subset >> i & 1:
            out |= o
    return out


@pytest.mark.parametrize(("seed", "m", "n", "b"), [(0, 20, 30, 0.6), (1, 20, 30, 0.6),
                                                   (2, 20, 30, 1.0), (3, 14, 20, 0.8),
                                                   (4, 12, 16, 1.0), (5, 20, 30, 0.6)])
@pytest.mark.parametrize("priorities", [False, True])
def test_search_visits_the_reference_searchs_nodes_and_finds_its_assignment(
    seed: int, m: int, n: int, b: float, priorities: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(seed)
    sat = satisficing(rng.uniform(10, 100, (m, n)), rng.uniform(0, 50, (m, n)), selectivity=b)
    prio = rng.choice([1.0, 2.0, 3.0], n) if priorities else None
    fast = solve_assignment(sat, priority=prio, epsilon=0.01)
    monkeypatch.setattr(search._Decomposed, "_vprime_bound", reference_bound)
    monkeypatch.setattr(search, "_teams_completable", lambda counts, sizes, left: (
        reference_completable(counts, sizes, [_targets(o) for o in left])))
    ref = solve_assignment(sat, priority=prio, epsilon=0.01)
    assert (fast.assignment, fast.value, fast.nodes_visited) == (
        ref.assignment, ref.value, ref.nodes_visited)


def _targets(mask: int) -> tuple[int, ...]:
    return tuple(t for t in range(mask.bit_length()) if mask >> t & 1)
