"""G* = argmax V(G) over the individually satisficing assignments prod_i S_Vi (Sec. III-B).

Contract
--------
:func:`solve_assignment` takes a :class:`~companion.assign.satisficing.Satisficing`, the
targets' priorities and ``epsilon`` and returns an :class:`AssignmentResult`. Two methods give
the same answer:

* ``"enumerate"`` -- the paper's method: every assignment of ``prod_i |S_Vi|`` is evaluated.
* ``"search"`` -- exact branch and bound (below); visits far fewer nodes.

Which assignment is G* (deterministic, machine independent)
-----------------------------------------------------------
Let ``V_max`` be the largest value over ``prod_i S_Vi`` and ``tol = 1e-9 * max(1, |V_max|)``.
G* is the lexicographically smallest target-index tuple (vehicle 0 most significant, targets
compared by index) among the assignments with ``V(G) >= V_max - tol``. The tolerance makes
mathematically equal values that round differently (e.g. equal priority sums in another order)
count as ties, so the lowest vehicle index, then the lowest target index, decides. Vehicles with
an empty ``S_Vi`` (no reachable target) are ``None`` and take no part in the value. The caller
sorts vehicles and targets by id so every vehicle computes the same G*.

Exact search
------------
Branch and bound over vehicles, two passes:

1. Find ``V_max``: depth first, most constrained vehicle first, children in decreasing order of
   their bound; a child is pruned when its (safe, slightly inflated) upper bound cannot exceed
   the incumbent.
2. Find G*: depth first in the canonical order (vehicle index, target index ascending); a
   child is pruned when its bound is below ``V_max - tol``; the first leaf reaching it is G*.

The bound of a partial assignment (teams with counts ``c_j`` so far, ``r`` vehicles left,
``a_j`` of them having target ``j`` in their set) relaxes "each vehicle picks from its own set"
to "target ``j`` ends with at most ``c_j + a_j`` vehicles". ``log U`` is concave (log-sigmoid),
so for a given number ``k`` of new teams the best product is obtained greedily from the largest
marginal gains ``log U(m+1) - log U(m)`` (resource allocation with concave separable utility),
with the ``k`` largest caps and ``k`` largest weights among untouched targets; the bound is the
max over ``k``, plus ``eps * min(current min margin, min over remaining vehicles of their best
margin)``. The bound is exact at a leaf, so the search is exact.
"""

from __future__ import annotations

__all__ = ["AssignmentResult", "DEFAULT_EPSILON", "TIE_RTOL", "solve_assignment"]

import itertools
import math
from array import array
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from companion.assign.satisficing import Satisficing
from companion.assign.value import assignment_value, priority_weights, team_utility

DEFAULT_EPSILON = 0.01
TIE_RTOL = 1e-9
_BOUND_RTOL = 1e-10  # inflation of the bound against rounding (exp of a sum vs a product)
_THETA_SLACK = 1e-9  # margins this close to the cut are kept (rounding of the division)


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
        Assignments evaluated: complete ones for ``"enumerate"``; partial and complete ones
        whose bound or value was computed, both passes, for ``"search"``.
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
        assignment, value, nodes = _BranchAndBound(sat, weights, epsilon).solve()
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


def _tolerance(v_max: float) -> float:
    return TIE_RTOL * max(1.0, abs(v_max))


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
    v_max = max(values)
    threshold = v_max - _tolerance(v_max)
    for idx, combo in enumerate(itertools.product(*(sat.sets[i] for i in active))):
        if values[idx] >= threshold:
            for i, t in zip(active, combo, strict=True):
                full[i] = t
            return tuple(full), values[idx], len(values)
    raise AssertionError("unreachable: the maximum is in the list")


class _BranchAndBound:
    """State of the two-pass branch and bound (see the module docstring)."""

    def __init__(self, sat: Satisficing, weights: tuple[float, ...], epsilon: float) -> None:
        self.sets = sat.sets
        self.n_targets = sat.n_targets
        self.margin = sat.margin.tolist()
        self.weights = weights
        self.epsilon = epsilon
        m = sat.n_vehicles
        self.utilities = _utilities(m)
        self.log_u = [-math.inf] + [math.log(u) for u in self.utilities[1:]]
        # gain[m] = log U(m+1) - log U(m), decreasing in m (log-sigmoid is concave)
        self.gain = [0.0] + [self.log_u[k + 1] - self.log_u[k] for k in range(1, m)] + [0.0]
        self.nodes = 0
        self.assigned: list[int | None] = [None] * m
        self.active = [i for i, s in enumerate(self.sets) if s]

    # -- public -------------------------------------------------------------------------
    def solve(self) -> tuple[tuple[int | None, ...], float, int]:
        if not self.active:
            return tuple(self.assigned), 0.0, 0
        self._prepare(sorted(self.active, key=lambda i: (len(self.sets[i]), i)))
        v_max = self._maximum()
        threshold = v_max - _tolerance(v_max)
        ties = [(a, v) for v, a in self.near if v >= threshold]
        best = min(ties, key=lambda av: [av[0][i] for i in self.active])
        return best[0], best[1], self.nodes

    # -- set-up -------------------------------------------------------------------------
    def _prepare(self, order: list[int]) -> None:
        self.order = order
        self.counts = [0] * self.n_targets
        self.avail = [0] * self.n_targets
        for i in order:
            for t in self.sets[i]:
                self.avail[t] += 1
        best_margin = [max(self.margin[i][t] for t in self.sets[i]) for i in order]
        suffix = [math.inf] * (len(order) + 1)
        for k in range(len(order) - 1, -1, -1):
            suffix[k] = min(best_margin[k], suffix[k + 1])
        self.suffix_margin = suffix
        self.assigned = [None] * len(self.assigned)

    # -- the search ---------------------------------------------------------------------
    def _maximum(self) -> float:
        """V_max, collecting in ``self.near`` every leaf within the tie tolerance of it.

        Depth first, children best bound first, a subtree pruned when its bound is below
        ``goal = max(aspiration, best - tol(best))``: no leaf within ``tol`` of the maximum is
        ever pruned, so every candidate for G* is collected, whatever the visiting order. The
        aspiration starts just below the root's bound; if no leaf reaches it, the gap to the
        root bound quadruples and the search repeats (iterated aspiration windows).
        """
        self.goal = -math.inf
        root = self._bound(len(self.order), math.inf, 0)
        gap = self.epsilon / 8.0 if self.epsilon > 0.0 else 1e-3
        guess = root - gap
        while True:
            self.aspiration = guess if guess > 0.0 else -math.inf
            self.best, self.goal = -math.inf, self.aspiration
            self.near: list[tuple[float, tuple[int | None, ...]]] = []
            self._dfs(0, math.inf)
            if self.near:
                return self.best
            gap *= 4.0
            guess = root - gap

    def _dfs(self, depth: int, dmin: float) -> None:
        self._leave_pool(depth, -1)
        for ub, t, child_dmin in self._children(depth, dmin):
            if ub < self.goal:
                break  # children come best bound first
            self._descend(depth, t)
            if depth + 1 == len(self.order):
                self.near.append((ub, tuple(self.assigned)))  # ub is the exact value here
                if ub > self.best:
                    self.best = ub
                    self.goal = max(self.aspiration, ub - _tolerance(ub))
            else:
                self._dfs(depth + 1, child_dmin)
            self._ascend(depth, t)
        self._leave_pool(depth, +1)

    # -- helpers -----------------------------------------------------------------------
    def _leave_pool(self, depth: int, sign: int) -> None:
        """Take the vehicle at ``depth`` out of (sign -1) or back into (+1) the availability."""
        for t in self.sets[self.order[depth]]:
            self.avail[t] += sign

    def _descend(self, depth: int, t: int) -> None:
        self.counts[t] += 1
        self.assigned[self.order[depth]] = t

    def _ascend(self, depth: int, t: int) -> None:
        self.counts[t] -= 1
        self.assigned[self.order[depth]] = None

    def _children(self, depth: int, dmin_now: float) -> list[tuple[float, int, float]]:
        """(safe bound or exact leaf value, target, new min margin), best bound first."""
        v = self.order[depth]
        options = self.sets[v]
        leaf = depth + 1 == len(self.order)
        out = []
        for t in options:
            dmin = min(dmin_now, self.margin[v][t])
            self.counts[t] += 1
            self.nodes += 1
            if leaf:
                self.assigned[v] = t
                value = assignment_value(
                    self.assigned, self.margin, self.weights, self.epsilon, self.utilities
                )
                self.assigned[v] = None
            else:
                value = self._bound(len(self.order) - depth - 1, dmin, depth + 1)
            self.counts[t] -= 1
            out.append((value, t, dmin))
        out.sort(key=lambda c: (-c[0], c[1]))
        return out

    def _bound(self, remaining: int, dmin: float, next_depth: int) -> float:
        """Upper bound on V over the completions that could reach ``self.goal``.

        First the profile bound on V' with the caps of all remaining options; then, if
        ``eps > 0``, options whose margin is too small to reach the goal even with that V'
        are dropped (a completion using one has ``V < goal``), the caps are recounted and the
        profile bound is taken again. Returns ``-inf`` when no completion can reach the goal.
        """
        vp = self._vprime_bound(self.avail, remaining)
        if vp == -math.inf:
            return -math.inf
        eps = self.epsilon
        if eps == 0.0 or self.goal == -math.inf:
            return vp + eps * min(dmin, self.suffix_margin[next_depth])
        for _ in range(2):
            theta = (self.goal - vp) / eps - _THETA_SLACK
            if dmin < theta:
                return -math.inf
            avail = [0] * self.n_targets
            margin_bound = dmin
            for v in self.order[next_depth:]:
                row = self.margin[v]
                best_d = -math.inf
                for t in self.sets[v]:
                    d = row[t]
                    if d >= theta:
                        avail[t] += 1
                        if d > best_d:
                            best_d = d
                if best_d == -math.inf:
                    return -math.inf
                if best_d < margin_bound:
                    margin_bound = best_d
            new_vp = self._vprime_bound(avail, remaining)
            if new_vp == -math.inf:
                return -math.inf
            if new_vp >= vp:
                break
            vp = new_vp
        return vp + eps * margin_bound

    def _vprime_bound(self, avail: list[int], remaining: int) -> float:
        """Safe upper bound on V' = W * prod U(m) given the caps ``counts + avail``."""
        log_u, gain, weights = self.log_u, self.gain, self.weights
        counts = self.counts
        base = 0.0
        w_c = 0.0
        mult = [0] * (len(self.assigned) + 1)
        new_caps: list[int] = []
        new_w: list[float] = []
        for j in range(self.n_targets):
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
        return best * (1.0 + _BOUND_RTOL) + 1e-12
