"""G* = argmax V(G) over the individually satisficing assignments prod_i S_Vi (Sec. III-B).

Contract
--------
:func:`solve_assignment` takes a :class:`~companion.assign.satisficing.Satisficing`, the
targets' priorities and ``epsilon`` and returns an :class:`AssignmentResult`. Two methods give
the same answer:

* ``"enumerate"`` -- the paper's method: every assignment of ``prod_i |S_Vi|`` is evaluated.
* ``"search"`` -- an exact decomposed search (below); visits far fewer nodes.

Which assignment is G* (deterministic, machine independent)
-----------------------------------------------------------
Values are compared by their tie class ``q(V) = floor(V / VALUE_QUANTUM)`` (1e-9): exact
integers, so the order is total and the same on every machine, and values that differ only by
rounding (e.g. equal priority sums added in another order) are ties. G* has the largest class;
among those, the lexicographically smallest target-index tuple (vehicle 0 most significant,
targets compared by index). Vehicles with an empty ``S_Vi`` (no reachable target) are ``None``
and take no part in the value. The caller sorts vehicles and targets by id so every vehicle
computes the same G*. Both methods implement exactly this order.

Exact search (decomposed)
-------------------------
Write ``V(G) = V'(G) + eps * d(G)`` with ``d(G)`` the min margin and, for a cut ``theta``,
``F(theta) = max V'`` over the assignments that use only options with margin ``>= theta``.
``F`` is a non-increasing step function of the cut and ``max V = max_theta F(theta) + eps
theta`` over the distinct margins (exact in floating point too: both operations are
monotone), attained at the top of a step. So:

1. *Steps of F.* ``F(-inf)`` by a V' search; the top of its step by bisection over the sorted
   distinct margins with V' existence checks (a witness's own min margin moves the lower end
   up) down to a window of ``_CLIMB_MARGINS`` margins, then by climbing: a check one margin
   above the witness's min margin, until one is refuted (close to the top a refutation
   searches nearly everything, while a witness is found in a few nodes, so the climb pays
   one refutation where the bisection paid several); then the next step starts one margin
   higher with its own V' maximum, and so on until
   a step cannot reach the class of the best witness even with the largest possible margin.
   Each step keeps a witness (an assignment on its top) and an upper bound on ``F`` there.
2. *Top class.* ``q*`` is the class of the best witness, unless the steps' upper bounds
   leave room for the class above (ties of the V' search, below), which is then tried first.
3. *Lexicographic order.* Per step that can reach ``q*``: the options are cut at the margin
   the step needs, and vehicles are fixed in index order to the smallest target for which a
   completion with the needed V' still exists (one check covers all targets below the
   current witness's; the witness's own target needs none). The result is verified in class;
   if it is not (the check is necessary, not sufficient, when a step spans several margins)
   an exact lexicographic depth-first search with V' and margin pruning decides. The
   smallest over the steps is G*.

V' searches are depth first over the vehicles (fewest options first; one-target vehicles are
placed up front without a bound of their own). An existence check tries a vehicle's targets
lazily (teams already started, then by cap, then by margin) and computes a child's bound only
when it is tried; a maximum is best-bound first. A team-count state (vehicles placed,
counts) whose subtree has been searched in full is not searched again: its completions are
the same. Nor is one that an earlier existence check refuted with a floor as low and, for
every vehicle, at least the options of this one (its completions include these): the
bisection's checks at rising cuts share their work.
With equal weights (the paper's V), V' depends only on the team sizes, so its possible
values are the integer partitions of the active vehicles: a maximum steps through them from
the root bound down, each screened by Hall-type counts (for every ``s``: teams of size
``>= s`` need as many distinct targets that ``>= s`` vehicles can reach, and their vehicles
must each have such a target) before an existence check; values are then exact. With
priorities, V' maxima are found by branch and bound and are exact up to ties: subtrees that
cannot beat the best by more than ``_TIE_RTOL`` are pruned (symmetric optima would otherwise
be enumerated), which stage 2 accounts for by the steps' upper bounds.

The bound of a partial assignment (teams with counts ``c_j`` so far, ``r`` vehicles left,
``a_j`` of them having target ``j`` in their set) relaxes "each vehicle picks from its own set"
to "target ``j`` ends with at most ``c_j + a_j`` vehicles". ``log U`` is concave (log-sigmoid),
so for a given number ``k`` of new teams the best product is obtained greedily from the largest
marginal gains ``log U(m+1) - log U(m)`` (resource allocation with concave separable utility),
with the ``k`` largest caps and ``k`` largest weights among untouched targets; the bound is the
max over ``k`` (inflated against rounding). It is exact at a leaf, so every stage is exact;
the search is still exponential in the worst case (see the benchmark).

Nodes (``nodes_visited``) count every evaluation, over all stages: each partial or complete
assignment whose V' bound or value is computed (a search's root included), and each
team-size profile screened. Revisited refuted states and forced moves are not evaluated and
not counted.
"""

from __future__ import annotations

__all__ = ["AssignmentResult", "DEFAULT_EPSILON", "VALUE_QUANTUM", "solve_assignment"]

import bisect
import functools
import itertools
import math
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from companion.assign.satisficing import Satisficing
from companion.assign.value import (
    _v_prime,
    assignment_value,
    integer_partitions,
    priority_weights,
    team_utility,
)

DEFAULT_EPSILON = 0.01
VALUE_QUANTUM = 1e-9
_BOUND_RTOL = 1e-12  # inflation of the bound against rounding (exp of a sum vs a product)
_THETA_SLACK = 1e-9  # margins this close to the cut are kept (rounding of the division)
_MAX_LEVEL_VEHICLES = 40  # partitions of more vehicles are too many to list
_TIE_RTOL = 4e-12  # a V' search ignores subtrees that cannot beat its best by more than this
# the top of a step of F is bisected down to this many distinct margins, then climbed (see
# _segments): over 96 epochs of three 20 x 30 runs, 32 % fewer nodes than bisection to the
# end, and the slowest epoch 27 604 -> 10 511 nodes (tools/bench_epochs.py)
_CLIMB_MARGINS = 32


def _upper(vprime: float) -> float:
    """Above every V' that a search returning ``vprime`` can have missed (ties pruned)."""
    return vprime * (1.0 + _TIE_RTOL) + 4e-13


@dataclass(frozen=True)
class AssignmentResult:
    """Result of :func:`solve_assignment`.

    Attributes
    ----------
    assignment : tuple of (int or None)
        Target index per vehicle, ``None`` for a vehicle with an empty satisficing set.
    value : float
        ``V(G*)``.
    nodes_visited : int
        Assignments evaluated: complete ones for ``"enumerate"``; for ``"search"``, partial
        and complete ones whose bound or value was computed plus team-size profiles
        screened, all stages (see the module docstring).
    satisficing_space : int
        ``prod |S_Vi|`` over the vehicles with a non-empty set.
    exhaustive_space : int
        ``N ** M``.
    method : str
    """

    assignment: tuple[int | None, ...]
    value: float
    nodes_visited: int
    satisficing_space: int
    exhaustive_space: int
    method: str = "search"


def solve_assignment(
    sat: Satisficing,
    *,
    priority: ArrayLike | None = None,
    epsilon: float = DEFAULT_EPSILON,
    method: Literal["search", "enumerate"] = "search",
) -> AssignmentResult:
    """G* = argmax V(G) over prod_i S_Vi, exact and deterministic.

    Parameters
    ----------
    sat : Satisficing
        Eq. (5)-(6) of the team.
    priority : (N,) array_like, optional
        Target priorities ``> 0`` (default: all equal, the paper's V).
    epsilon : float
        Weight ``>= 0`` of ``min_i (mu_A - mu_R)``; small, so team size dominates.
    method : {"search", "enumerate"}

    Returns
    -------
    AssignmentResult

    Raises
    ------
    ValueError
        Bad priorities, a negative or non-finite epsilon, or an unknown method.

    Notes
    -----
    Enumeration costs ``prod |S_Vi|`` value evaluations; the search is exponential in the
    worst case too, but its bound prunes nearly everything on the paper's instances.
    """
    n = sat.n_targets
    weights = priority_weights(np.ones(n) if priority is None else priority, n)
    if not (math.isfinite(epsilon) and epsilon >= 0.0):
        raise ValueError(f"epsilon must be finite and >= 0, got {epsilon!r}")
    space = math.prod(len(s) for s in sat.sets if s)
    exhaustive = n**sat.n_vehicles
    if method == "enumerate":
        assignment, value, nodes = _enumerate(sat, weights, epsilon)
    elif method == "search":
        assignment, value, nodes = _Decomposed(sat, weights, epsilon).solve()
    else:
        raise ValueError(f"unknown method {method!r}")
    return AssignmentResult(
        assignment=assignment,
        value=value,
        nodes_visited=nodes,
        satisficing_space=space,
        exhaustive_space=exhaustive,
        method=method,
    )


def _quantum(value: float) -> int:
    """The tie class of a value: ``floor(V / VALUE_QUANTUM)`` (monotone, exact integers)."""
    return math.floor(value / VALUE_QUANTUM)


def _utilities(m: int) -> list[float]:
    return [0.0] + [team_utility(k) for k in range(1, m + 1)]


def _enumerate(
    sat: Satisficing, weights: tuple[float, ...], epsilon: float
) -> tuple[tuple[int | None, ...], float, int]:
    active = [i for i, s in enumerate(sat.sets) if s]
    utilities = _utilities(sat.n_vehicles)
    margin = sat.margin
    full: list[int | None] = [None] * sat.n_vehicles
    values = array("d")
    for combo in itertools.product(*(sat.sets[i] for i in active)):
        for i, t in zip(active, combo, strict=True):
            full[i] = t
        values.append(assignment_value(full, margin, weights, epsilon, utilities))
    q_max = _quantum(max(values))
    for idx, combo in enumerate(itertools.product(*(sat.sets[i] for i in active))):
        if _quantum(values[idx]) == q_max:
            for i, t in zip(active, combo, strict=True):
                full[i] = t
            return tuple(full), values[idx], len(values)
    raise AssertionError("unreachable: the maximum is in the list")


Levels = tuple[tuple[float, tuple[tuple[int, ...], ...]], ...]
"""``(V', team-size profiles)`` pairs, V' descending (see :func:`_levels_of`)."""


@functools.lru_cache(maxsize=512)
def _levels_of(n_active: int, max_teams: int) -> Levels:
    """Every value V' can take with ``n_active`` vehicles in at most ``max_teams`` teams,
    descending, with its team sizes.

    With all weights 1, V' depends only on the team sizes, an integer partition of the
    active vehicles into at most N teams, and :func:`_v_prime` gives the same float for every
    assignment with the same sizes: the team count (its sum of weights 1.0, exact) times the
    utilities multiplied largest team first (a partition lists its parts so), computed here as
    it does without its dict and sorts. Cached, with the caller's ``max_teams`` at most
    ``n_active`` (more targets than vehicles change nothing): a team's epochs ask for a few
    dozen (vehicles left to assign, targets left), and the 627 partitions of 20 vehicles
    were a seventh of its assignment search, each time the targets left changed.
    """
    utilities = _utilities(n_active)
    values: dict[float, list[tuple[int, ...]]] = {}
    for part in _partitions(n_active):
        if len(part) <= max_teams:
            prod = 1.0
            for m in part:
                prod *= utilities[m]
            values.setdefault(float(len(part)) * prod, []).append(part)
    return tuple((level, tuple(parts)) for level, parts in sorted(values.items(), reverse=True))


@functools.lru_cache(maxsize=64)
def _partitions(n: int) -> tuple[tuple[int, ...], ...]:
    """:func:`integer_partitions` of ``n``, listed once."""
    return tuple(integer_partitions(n))


def _size_limits(parts: Sequence[tuple[int, ...]]) -> tuple[int, int, int]:
    """``(smallest team, largest team, most teams)`` over team-size profiles."""
    return (min(p[-1] for p in parts), max(p[0] for p in parts), max(len(p) for p in parts))


def _fits_a_profile(counts: list[int], parts: Sequence[tuple[int, ...]]) -> bool:
    """Can the teams started (``counts`` per target) each become a different team of one of
    the profiles ``parts`` (each a partition, largest team first)? Matching the largest
    started team to the largest place, and so on down, is the best assignment of teams to
    places, so one comparison per profile decides. (Necessary for a solution.)"""
    started = sorted((c for c in counts if c), reverse=True)
    n = len(started)
    return any(
        n <= len(p) and all(c <= q for c, q in zip(started, p, strict=False)) for p in parts
    )


def _open_targets(counts: list[int], s_max: int, k_max: int) -> int:
    """Bit mask of the targets a vehicle may still join: a started team below ``s_max``,
    or any untouched target while fewer than ``k_max`` teams are started."""
    started = [j for j, c in enumerate(counts) if c]  # a few of the targets
    open_mask = 0
    started_mask = 0
    for j in started:
        started_mask |= 1 << j
        if counts[j] < s_max:
            open_mask |= 1 << j
    if len(started) < k_max:
        open_mask |= ((1 << len(counts)) - 1) ^ started_mask  # the untouched targets
    return open_mask


def _teams_completable(counts: list[int], sizes: tuple[int, int, int],
                       left: list[int]) -> bool:
    """Can the vehicles ``left`` (bit masks of their targets) bring every started team to
    ``s_min``, with no team above ``s_max``, at most ``k_max`` teams, and a place for each
    of them? (Necessary for a solution.)

    The missing places are matched to distinct vehicles by Hall's condition: every set of
    started teams below ``s_min`` has among its targets' owners at least as many vehicles as
    it misses places (``2^r`` sets of ``r <= 10`` such teams; beyond, augmenting paths).
    """
    s_min, s_max, k_max = sizes
    started = [j for j, c in enumerate(counts) if c]  # a few of the targets
    n_started = len(started)
    if n_started > k_max:
        return False
    places = 0
    need: list[tuple[int, int]] = []
    open_mask = 0  # started teams below s_max (untouched targets added below)
    started_mask = 0
    for j in started:
        c = counts[j]
        if c > s_max:
            return False
        places += s_max - c
        bit = 1 << j
        started_mask |= bit
        if c < s_max:
            open_mask |= bit
            if c < s_min:
                need.append((j, s_min - c))
    n_left = len(left)
    if places + (k_max - n_started) * s_max < n_left:
        return False  # not enough places
    if n_started < k_max:
        open_mask |= ((1 << len(counts)) - 1) ^ started_mask  # the untouched targets
    for o in left:
        if not o & open_mask:
            return False  # a vehicle with every target closed
    missing = 0
    for _, d in need:
        missing += d
    if missing > n_left:
        return False
    if not need:
        return True
    owners = []
    for j, d in need:
        bit = 1 << j
        own = 0
        v = 1
        for o in left:
            if o & bit:
                own |= v
            v <<= 1
        if own.bit_count() < d:
            return False  # Hall's condition on this team alone (the commonest failure)
        owners.append(own)
    if len(need) > 10:
        return _places_matched(owners, [d for _, d in need])
    union = [0] * (1 << len(need))
    demand = [0] * (1 << len(need))
    for subset in range(1, 1 << len(need)):
        low = subset & -subset
        i = low.bit_length() - 1
        u = union[subset ^ low] | owners[i]
        dd = demand[subset ^ low] + need[i][1]
        if u.bit_count() < dd:
            return False
        union[subset] = u
        demand[subset] = dd
    return True


def _new_teams_possible(counts: list[int], avail: list[int], sizes: tuple[int, int, int],
                        left: list[int]) -> bool:
    """Can the vehicles ``left`` that the started teams have no room for form new teams?
    (Necessary for a solution.) A new team forms on an untouched target that at least
    ``s_min`` of them can reach (``avail``: how many of them have each target), so every
    vehicle needs a started team with room or such a target, and there must be as many such
    targets as the new teams needed: the vehicles beyond the started teams' room, at most
    ``s_max`` a team."""
    s_min, s_max, k_max = sizes
    room = started = viable = 0
    room_mask = new_mask = 0  # started teams with room; untouched targets s_min can reach
    bit = 1
    for c, a in zip(counts, avail, strict=True):
        if c:
            started += 1
            if c < s_max:
                room += s_max - c
                room_mask |= bit
        elif a >= s_min:
            viable += 1
            new_mask |= bit
        bit <<= 1
    n_left = len(left)
    if n_left > room and (started >= k_max or viable < -(-(n_left - room) // s_max)):
        return False
    open_mask = room_mask if started >= k_max else room_mask | new_mask  # k_max: no new team
    return all(o & open_mask for o in left)


def _places_matched(owners: list[int], demand: list[int]) -> bool:
    """Whether ``demand[i]`` places of each team ``i`` can go to distinct vehicles among
    its ``owners[i]`` (bit masks): augmenting paths."""
    match: dict[int, int] = {}  # vehicle -> team whose missing place it fills

    def augment(i: int, seen: set[int]) -> bool:
        rest = owners[i]
        while rest:
            low = rest & -rest
            rest ^= low
            v = low.bit_length() - 1
            if v not in seen:
                seen.add(v)
                if v not in match or augment(match[v], seen):
                    match[v] = i
                    return True
        return False

    return all(augment(i, set()) for i, d in enumerate(demand) for _ in range(d))


def _target_mask(targets: tuple[int, ...]) -> int:
    mask = 0
    for t in targets:
        mask |= 1 << t
    return mask


Segment = tuple[float, float, float, list[int], float]
"""``(F_up, theta_lo, theta_hi, witness, witness V')``: a step of ``F`` (see `_segments`)."""


class _Decomposed:
    """The exact search of the module docstring: V' searches per margin cut, then lex order."""

    def __init__(self, sat: Satisficing, weights: tuple[float, ...], epsilon: float) -> None:
        self.n_targets = sat.n_targets
        self.margin = sat.margin.tolist()
        self.weights = weights
        self.epsilon = epsilon
        self.active = [i for i, s in enumerate(sat.sets) if s]
        self.sets = [sat.sets[i] for i in self.active]
        m = sat.n_vehicles
        self.n_vehicles = m
        self.utilities = _utilities(m)
        self.log_u = [-math.inf] + [math.log(u) for u in self.utilities[1:]]
        # gain[m] = log U(m+1) - log U(m), decreasing in m (log-sigmoid is concave)
        self.gain = [0.0] + [self.log_u[k + 1] - self.log_u[k] for k in range(1, m)] + [0.0]
        self.rows = [self.margin[i] for i in self.active]
        self.uniform = all(w == 1.0 for w in weights)
        self.levels = self._levels()
        self.nodes = 0
        # per existence check so far: (its options as target masks, its floor, the states
        # it refuted); see _vprime_dfs
        self.refuted_by: list[tuple[list[int], float, set[tuple[int, ...]]]] = []

    def _levels(self) -> Levels | None:
        """Every value V' can take, descending, with its team sizes; None unless all
        weights are 1 (see :func:`_levels_of`)."""
        n_active = len(self.active)
        if any(w != 1.0 for w in self.weights) or n_active > _MAX_LEVEL_VEHICLES:
            return None
        return _levels_of(n_active, min(self.n_targets, n_active))

    def _passing_parts(self, opts: list[tuple[int, ...]], floor: float, ceiling: float,
                       *, first_only: bool = False) -> Iterator[tuple[float, tuple[int, ...]]]:
        """The ``(level, team sizes)`` with level in ``[floor, ceiling]`` (descending) that
        pass Hall-type counts on ``opts`` (with ``first_only``, one per level); each team-size
        profile examined counts as a node.

        With ``cap_t`` the vehicles that have target ``t`` and ``u_i`` the largest cap among
        vehicle ``i``'s targets, teams of sizes ``s_1 >= s_2 >= ...`` need, for every ``s``,
        at most ``#{t : cap_t >= s}`` teams of size ``>= s`` (distinct targets) and at most
        ``#{i : u_i >= s}`` vehicles in them (a vehicle's team is no larger than its target's
        cap). Levels failing this for every profile cannot be reached.
        """
        assert self.levels is not None
        cap = [0] * self.n_targets
        for o in opts:
            for t in o:
                cap[t] += 1
        m = len(opts)
        targets_ge = [0] * (m + 2)
        vehicles_ge = [0] * (m + 2)
        for c in cap:
            targets_ge[min(c, m)] += 1
        for o in opts:
            vehicles_ge[min(max(cap[t] for t in o), m)] += 1
        for s in range(m, 0, -1):
            targets_ge[s] += targets_ge[s + 1]
            vehicles_ge[s] += vehicles_ge[s + 1]
        for level, parts in self.levels:
            if level < floor:
                return
            if level > ceiling:
                continue
            for part in parts:
                self.nodes += 1
                if all(i + 1 <= targets_ge[s] and sum(part[: i + 1]) <= vehicles_ge[s]
                       for i, s in enumerate(part)):
                    yield level, part
                    if first_only:
                        break

    # -- public -------------------------------------------------------------------------
    def solve(self) -> tuple[tuple[int | None, ...], float, int]:
        if not self.active:
            return (None,) * self.n_vehicles, 0.0, 0
        segments, b_lo = self._segments()
        eps = self.epsilon
        b_hi = max(seg[0] + (eps * seg[2] if eps > 0.0 else 0.0) for seg in segments)
        for q in range(_quantum(b_hi), _quantum(b_lo) - 1, -1):
            found = self._top_class(segments, q)
            if found is not None:
                full = self._full(found)
                return full, self._value(full), self.nodes
        raise AssertionError("unreachable: a witness reaches the class of b_lo")

    def _top_class(self, segments: list[Segment], q: int) -> tuple[int, ...] | None:
        """Lexicographically first assignment in class ``>= q`` (None if there is none)."""
        eps = self.epsilon
        goal = q * VALUE_QUANTUM - 1e-3 * VALUE_QUANTUM
        found: tuple[int, ...] | None = None
        for vp_up, theta_lo, theta_hi, witness, vp_w in segments:
            top = eps * theta_hi if eps > 0.0 else 0.0
            if vp_up + top < goal:
                continue
            cut = theta_lo
            if eps > 0.0:
                cut = max(cut, (goal - vp_up) / eps - _THETA_SLACK)
            vp_floor = goal - top
            start = witness if vp_w >= vp_floor else None
            got = self._lex_first(self._options(cut), vp_floor, goal, q, start)
            if got is not None and (found is None or got < found):
                found = got
        return found

    def _full(self, assignment: list[int] | tuple[int, ...]) -> tuple[int | None, ...]:
        full: list[int | None] = [None] * self.n_vehicles
        for i, t in zip(self.active, assignment, strict=True):
            full[i] = t
        return tuple(full)

    def _value(self, full: tuple[int | None, ...] | list[int | None]) -> float:
        return assignment_value(full, self.margin, self.weights, self.epsilon, self.utilities)

    def _vprime_of(self, assignment: list[int]) -> float:
        counts: dict[int, int] = {}
        for t in assignment:
            counts[t] = counts.get(t, 0) + 1
        return _v_prime(counts, self.weights, self.utilities)

    # -- stage 1: F(theta) and max V --------------------------------------------------------
    def _segments(self) -> tuple[list[Segment], float]:
        """The steps of ``F(theta)`` that can hold the maximum, and a lower bound on max V.

        Returns the steps ``(F_up, theta_lo, theta_hi, witness, witness V')`` (``F(theta) <=
        F_up`` for the cuts ``theta`` in ``[theta_lo, theta_hi]``; the witness has min margin
        ``theta_hi``; cuts above the last step cannot reach the class of the lower bound)
        and the largest canonical V among the witnesses.
        """
        vp, witness = self._max_vprime(self._options(-math.inf), -math.inf)
        assert witness is not None
        eps = self.epsilon
        if eps == 0.0:
            vp_up = vp if self.levels is not None else _upper(vp)
            return ([(vp_up, -math.inf, math.inf, witness, self._vprime_of(witness))],
                    self._value(self._full(witness)))
        thetas = sorted({row[t] for row, s in zip(self.rows, self.sets, strict=True) for t in s})
        cap = min(max(row[t] for t in s) for row, s in zip(self.rows, self.sets, strict=True))
        top = bisect.bisect_right(thetas, cap) - 1  # no assignment has a larger min margin
        segments: list[Segment] = []
        start = 0
        b_lo = -math.inf
        while True:
            lo = thetas.index(self._dmin(witness))
            hi = top
            while lo < hi:  # largest cut index at which V' >= vp is still reachable
                # bisect while the step's top may lie far above, then climb: near the top
                # a refutation is the dearest check, a witness one of the cheapest
                mid = (lo + hi + 1) // 2 if hi - lo > _CLIMB_MARGINS else lo + 1
                got = self._exists(self._options(thetas[mid]), vp)
                if got is None:
                    hi = mid - 1
                else:
                    witness = got
                    lo = thetas.index(self._dmin(got))
            vp_up = vp if self.levels is not None else _upper(vp)  # levels are exact
            segments.append((vp_up, thetas[start], thetas[lo], witness,
                             self._vprime_of(witness)))
            b_lo = max(b_lo, self._value(self._full(witness)))
            start = lo + 1
            if start > top:
                break
            floor = _quantum(b_lo) * VALUE_QUANTUM - 1e-3 * VALUE_QUANTUM - eps * thetas[top]
            vp, found = self._max_vprime(self._options(thetas[start]), floor, below=vp)
            if found is None:
                break
            witness = found
        return segments, b_lo

    def _options(self, theta: float) -> list[tuple[int, ...]]:
        return [tuple(t for t in s if row[t] >= theta)
                for row, s in zip(self.rows, self.sets, strict=True)]

    def _dmin(self, assignment: list[int]) -> float:
        return min(row[t] for row, t in zip(self.rows, assignment, strict=True))

    # -- V' searches -----------------------------------------------------------------------
    def _max_vprime(self, opts: list[tuple[int, ...]], floor: float,
                    below: float = math.inf) -> tuple[float, list[int] | None]:
        """Max canonical V' over ``prod opts`` if it is ``>= floor`` (else ``(-inf, None)``),
        up to ties: no assignment has a V' above ``_upper`` of the value returned. ``below``:
        ``V' < below`` is known for every assignment of ``prod opts``.

        With equal weights, the values V' can take are tried in turn from the root bound
        down (existence checks; the value returned is then exact). Otherwise a quick dive for
        an assignment that reaches the root bound (often tight), then best-bound-first branch
        and bound.
        """
        root = self._root_bound(opts)
        if root < floor:
            return -math.inf, None
        if self.levels is not None:
            ceiling = min(root, math.nextafter(below, -math.inf))
            for level, _ in self._passing_parts(opts, floor, ceiling, first_only=True):
                parts = [p for lv, ps in self.levels if lv == level for p in ps]
                found = self._vprime_dfs(opts, level, first=True, parts=parts)
                if found is not None:
                    return level, found
            return -math.inf, None
        witness = self._vprime_dfs(opts, max(floor, root * (1.0 - 3e-12) - 3e-13), first=True)
        if witness is not None:
            value = self._vprime_of(witness)
            if _upper(value) >= root:
                return value, witness
        return self._vprime_max(opts, floor, witness)

    def _exists(self, opts: list[tuple[int, ...]], floor: float) -> list[int] | None:
        """Some assignment of ``prod opts`` with canonical ``V' >= floor``, or None."""
        root = self._root_bound(opts)
        if root < floor:
            return None
        if self.levels is None:
            return self._vprime_dfs(opts, floor, first=True)
        parts = []
        for _level, part in self._passing_parts(opts, floor, root):
            floor = _level  # every V' >= floor is one of these levels: the last is the floor
            parts.append(part)
        if not parts:
            return None
        return self._vprime_dfs(opts, floor, first=True, parts=parts)

    def _root_bound(self, opts: list[tuple[int, ...]]) -> float:
        """Bound of ``prod opts`` with its forced moves (one-target vehicles) made."""
        if any(not o for o in opts):
            return -math.inf
        counts = [0] * self.n_targets
        avail = [0] * self.n_targets
        free = 0
        for o in opts:
            if len(o) == 1:
                counts[o[0]] += 1
            else:
                free += 1
                for t in o:
                    avail[t] += 1
        self.nodes += 1
        return self._vprime_bound(counts, avail, free)

    def _vprime_max(self, opts: list[tuple[int, ...]], floor: float,
                    start: list[int] | None) -> tuple[float, list[int] | None]:
        """Best-bound-first branch and bound for the largest V' (ties pruned)."""
        best: list[Any] = [-math.inf, None]
        if start is not None:
            best[0], best[1] = self._vprime_of(start), start
        self._vprime_dfs(opts, floor, first=False, best=best)
        return best[0], best[1]

    def _vprime_dfs(self, opts: list[tuple[int, ...]], floor: float, *, first: bool,
                    best: list[Any] | None = None,
                    parts: Sequence[tuple[int, ...]] | None = None) -> list[int] | None:
        """Depth-first V' search over ``prod opts`` (vehicles with fewest options first).

        ``first``: return the first assignment with ``V' >= floor``, trying each vehicle's
        targets in the order of their caps (``counts + avail``, then margin) and computing a
        child's bound only when it is tried. Otherwise keep in ``best`` the largest V' found
        (children best bound first; subtrees that cannot beat ``_upper(best)`` are pruned).
        A state (vehicles placed, team counts) whose subtree was searched in full is not
        searched again (its completions are the same); with ``first``, neither is one refuted
        by an earlier such search (``self.refuted_by``) on at least these options per vehicle
        with a floor as low. Forced moves (one-target vehicles) are made first, without a
        bound of their own (the caller's root bound includes them).
        ``parts``: the team-size profiles a solution can have (those that can reach
        ``floor``, equal weights: V' is a function of the team sizes), so every team of a
        solution has ``s_min..s_max`` vehicles and there are at most ``k_max`` teams
        (``_size_limits``); a child is then cut when a team is too large, there are too many
        teams, the vehicles left cannot bring every started team to ``s_min`` (a bipartite
        matching of the missing places to distinct vehicles), those beyond the started
        teams' room have too few untouched targets that ``s_min`` of them can reach for the
        new teams they need (:func:`_new_teams_possible`: seed 2000's first 20 x 30 epoch,
        10 511 -> 5 553 nodes), or the teams started fit no
        profile (:func:`_fits_a_profile`: with ``(4, 3, 3, 3, 3)`` the only one, two teams of
        4 are a dead end that the size limits alone searched for 67 000 nodes, 300 ms, on a
        20 x 30 epoch with 4 vehicles committed), and no V' bound is computed: the caps' bound
        then prunes almost nothing these counts do not (3571 nodes against 3588 on a 20 x 30
        mission) at twice their cost. Which leaf is found first does not depend on the cuts
        (they remove only subtrees without a solution; the order of the children is the
        state's), so neither does the assignment.
        """
        counts = [0] * self.n_targets
        avail = [0] * self.n_targets
        assigned = [-1] * len(opts)
        for k, o in enumerate(opts):
            if len(o) == 1:
                counts[o[0]] += 1
                assigned[k] = o[0]
            else:
                for t in o:
                    avail[t] += 1
        remaining = sorted((k for k, o in enumerate(opts) if len(o) > 1),
                           key=lambda k: (len(opts[k]), k))
        k_all = len(remaining)
        if best is None:
            best = [-math.inf, None]
        sizes = _size_limits(parts) if parts is not None else None
        if k_all == 0:  # the root bound was this exact value
            value = _v_prime({j: c for j, c in enumerate(counts) if c}, self.weights,
                             self.utilities)
            if value >= floor and (best[1] is None or value > _upper(best[0])):
                best[0], best[1] = value, list(assigned)
            return best[1] if first else None
        rows = self.rows
        used = [False] * len(opts)
        masks = [_target_mask(o) for o in opts]
        refuted: set[tuple[int, ...]] = set()
        # an existence check's refuted states are refuted for every later check on fewer
        # options (per vehicle) with a floor as high: its completions are among theirs
        known: set[tuple[int, ...]] = set().union(*(
            r for m, f, r in self.refuted_by
            if f <= floor and all(not a & ~b for a, b in zip(masks, m, strict=True))
        )) if first else set()
        forced = 0  # the key's mask names every vehicle placed, the forced ones too
        for k, o in enumerate(opts):
            if len(o) == 1:
                forced |= 1 << k

        def evaluate(depth: int, left: list[int]) -> float:
            """A child's bound (``left``: the target masks of the vehicles still free)."""
            self.nodes += 1
            if depth == k_all - 1:
                return _v_prime({j: c for j, c in enumerate(counts) if c},
                                self.weights, self.utilities)
            if parts is not None:  # the team sizes decide (see the docstring)
                assert sizes is not None
                return floor if (_teams_completable(counts, sizes, left)
                                 and _new_teams_possible(counts, avail, sizes, left)
                                 and _fits_a_profile(counts, parts)) else -math.inf
            # an existence check only compares the bound with the floor
            return self._vprime_bound(counts, avail, k_all - depth - 1,
                                      floor if first else math.inf)

        def pick() -> int:
            """Fewest options first; with team sizes known, fewest still open (a target is
            closed when its team is full, or new while no team may be started)."""
            free = [v for v in remaining if not used[v]]
            if sizes is None:
                return free[0]
            open_mask = _open_targets(counts, sizes[1], sizes[2])
            return min(free, key=lambda v: ((masks[v] & open_mask).bit_count(), len(opts[v]), v))

        def dfs(depth: int, mask: int) -> bool:
            """True when the search is over (``first`` and a leaf found)."""
            k = pick()
            used[k] = True
            mask |= 1 << k
            left = [masks[v] for v in remaining if not used[v]] if sizes is not None else []
            row = rows[k]
            for t in opts[k]:
                avail[t] -= 1
            leaf = depth == k_all - 1
            children: list[tuple[float, int, tuple[int, ...] | None]] = []
            if first:
                order = sorted(opts[k], key=lambda t: (-counts[t], -avail[t], -row[t], t))
                children = [(math.nan, t, None) for t in order]
            else:
                for t in opts[k]:
                    counts[t] += 1
                    key = None if leaf else (mask, *counts)
                    if key is None or key not in refuted:
                        children.append((evaluate(depth, left), t, key))
                    counts[t] -= 1
                children.sort(key=lambda c: (-c[0], c[1]))
            done = False
            for value, t, key in children:
                if not first and (value < floor
                                  or (best[1] is not None and value <= _upper(best[0]))):
                    break
                counts[t] += 1
                assigned[k] = t
                if first:
                    key = None if leaf else (mask, *counts)
                    if key is None or not (key in refuted or key in known):
                        value = evaluate(depth, left)
                        if value < floor:
                            key = None
                    else:
                        value = -math.inf
                        key = None
                if value >= floor:
                    if leaf:
                        if first or best[1] is None or value > _upper(best[0]):
                            best[0], best[1] = value, list(assigned)
                        done = first
                    elif key is not None and key not in refuted:
                        done = dfs(depth + 1, mask)
                        if not done:
                            refuted.add(key)
                counts[t] -= 1
                assigned[k] = -1
                if done:
                    break
            for t in opts[k]:
                avail[t] += 1
            used[k] = False
            return done

        dfs(0, forced)
        if first:
            self.refuted_by.append((masks, floor, refuted))
        return best[1] if first else None

    # -- stage 2: the lexicographically smallest assignment of the top class ---------------
    def _lex_first(self, opts: list[tuple[int, ...]], vp_floor: float, goal: float, q: int,
                   witness: list[int] | None) -> tuple[int, ...] | None:
        """:meth:`_lex` through V' existence checks, vehicle by vehicle.

        The check "some completion of this prefix has ``V' >= vp_floor``" is necessary for
        class ``q``; the first vehicle's smallest target that passes it is fixed, then the
        next vehicle's. A witness's own target needs no check, and all targets below it are
        checked at once (on success the new witness's target is the next upper limit). If
        the assignment so built is not in class ``q`` (the check was not sufficient), the
        exact :meth:`_lex` decides.
        """
        if witness is None or any(t not in o for t, o in zip(witness, opts, strict=True)):
            witness = self._exists(opts, vp_floor)
        if witness is None:
            return None
        fixed = list(opts)
        for k in range(len(fixed)):
            smaller = tuple(t for t in fixed[k] if t < witness[k])
            while smaller:  # one check for all smaller targets; narrow down on success
                got = self._exists(fixed[:k] + [smaller] + fixed[k + 1:], vp_floor)
                if got is None:
                    break
                witness = got
                smaller = tuple(t for t in smaller if t < got[k])
            fixed[k] = (witness[k],)
        if _quantum(self._value(self._full(witness))) >= q:
            return tuple(witness)
        return self._lex(opts, vp_floor, goal, q)

    def _lex(self, opts: list[tuple[int, ...]], vp_floor: float, goal: float, q_star: int
             ) -> tuple[int, ...] | None:
        """First assignment of ``prod opts`` in lexicographic order whose V is in class
        ``q_star`` (or above); subtrees whose V' bound is below ``vp_floor`` or whose V bound
        is below ``goal`` are skipped."""
        k_all = len(opts)
        if any(not o for o in opts):
            return None
        eps = self.epsilon
        counts = [0] * self.n_targets
        avail = [0] * self.n_targets
        for o in opts:
            for t in o:
                avail[t] += 1
        best_after = [math.inf] * (k_all + 1)
        for k in range(k_all - 1, -1, -1):
            row = self.rows[k]
            best_after[k] = min(best_after[k + 1], max(row[t] for t in opts[k]))
        assigned = [-1] * k_all
        full: list[int | None] = [None] * self.n_vehicles

        def dfs(k: int, dmin: float) -> tuple[int, ...] | None:
            row = self.rows[k]
            for t in opts[k]:
                avail[t] -= 1
            leaf = k == k_all - 1
            out = None
            for t in opts[k]:
                d = min(dmin, row[t])
                counts[t] += 1
                assigned[k] = t
                self.nodes += 1
                if leaf:
                    for i, a in zip(self.active, assigned, strict=True):
                        full[i] = a
                    value = assignment_value(full, self.margin, self.weights, eps,
                                             self.utilities)
                    if _quantum(value) >= q_star:
                        out = tuple(assigned)
                else:
                    vp = self._vprime_bound(counts, avail, k_all - k - 1)
                    if vp >= vp_floor and vp + eps * min(d, best_after[k + 1]) >= goal:
                        out = dfs(k + 1, d)
                counts[t] -= 1
                assigned[k] = -1
                if out is not None:
                    break
            for t in opts[k]:
                avail[t] += 1
            return out

        return dfs(0, math.inf)

    # -- the bound -------------------------------------------------------------------------
    def _vprime_bound(self, counts: list[int], avail: list[int], remaining: int,
                      stop: float = math.inf) -> float:
        """Safe upper bound on V' = W * prod U(m) with the caps ``counts + avail``.

        ``remaining`` vehicles are still to place; target ``j`` can end with at most
        ``counts[j] + avail[j]`` vehicles. ``stop``: return as soon as the bound is known to
        be ``>= stop`` (a value between ``stop`` and the bound), for callers that only
        compare it with ``stop``.

        Notes
        -----
        ``mult[m]``, the number of unit gains ``gain[m]`` open at level ``m``, is built from
        a difference array (started targets) plus ``min(k, G[m])`` for the ``k`` largest new
        caps, ``G[m]`` the number of new caps above ``m``: ``O(N + M)`` per bound and the
        greedy sum per ``k`` stops where the vehicles run out. The sums are added in the
        order of the plain relaxation (targets ascending, levels ascending; zero terms
        skipped), so the bound is bit for bit the same float (``tests/test_assign_bound.py``).
        """
        log_u, gain, weights = self.log_u, self.gain, self.weights
        base = 0.0
        w_c = 0.0
        top = self.n_vehicles
        mult = [0] * (top + 2)  # first a difference array: +1 at c, -1 at c + a
        above = [0] * (top + 2)  # first the count of new caps a at a - 1
        new_w: list[float] = []  # weights of the untouched targets (empty: all weights 1)
        n_new = 0
        if self.uniform:  # every weight 1.0: the sums of weights are counts, exactly
            for c, a in zip(counts, avail, strict=True):
                if c:
                    base += log_u[c]
                    w_c += 1.0
                    if a:
                        mult[c] += 1
                        mult[c + a] -= 1
                elif a:
                    above[a - 1] += 1
                    n_new += 1
        else:
            for c, a, w in zip(counts, avail, weights, strict=True):
                if c:
                    base += log_u[c]
                    w_c += w
                    if a:
                        mult[c] += 1
                        mult[c + a] -= 1
                elif a:
                    above[a - 1] += 1
                    new_w.append(w)
            n_new = len(new_w)
        if remaining == 0:
            return _v_prime({j: c for j, c in enumerate(counts) if c},
                            weights, self.utilities) if w_c else -math.inf
        run_m = 0
        run_a = 0
        for m in range(top, 0, -1):  # above[m] = number of new caps > m
            run_a += above[m]
            above[m] = run_a
        for m in range(1, top + 1):
            run_m += mult[m]
            mult[m] = run_m
        new_w.sort(reverse=True)
        best = -math.inf
        w_k = w_c
        log_u1 = log_u[1]
        for k in range(min(remaining, n_new) + 1):
            if k:
                w_k += new_w[k - 1] if new_w else 1.0
            need = remaining - k
            s = 0.0
            m = 1
            while need > 0 and m <= top:
                g = above[m]
                take = mult[m] + (g if g < k else k)
                if take:
                    if take > need:
                        take = need
                    s += take * gain[m]
                    need -= take
                m += 1
            if need > 0 or w_k == 0.0:
                continue
            value = w_k * math.exp(base + k * log_u1 + s)
            if value > best:
                best = value
                if best * (1.0 + _BOUND_RTOL) + 1e-13 >= stop:
                    break
        if best == -math.inf:
            return -math.inf
        return best * (1.0 + _BOUND_RTOL) + 1e-13
