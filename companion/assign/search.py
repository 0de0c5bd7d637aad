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
Values are compared by their tie class ``q(V) = floor(V / VALUE_QUANTUM)`` (1e-9): exact
integers, so the order is total and the same on every machine, and values that differ only by
rounding (e.g. equal priority sums added in another order) are ties. G* has the largest class;
among those, the lexicographically smallest target-index tuple (vehicle 0 most significant,
targets compared by index). Vehicles with an empty ``S_Vi`` (no reachable target) are ``None``
and take no part in the value. The caller sorts vehicles and targets by id so every vehicle
computes the same G*. Both methods implement exactly this order.

Exact search
------------
Depth-first branch and bound, one pass that collects every leaf within ``tol`` of the best
(so the visiting order does not matter for which G* is returned):

* the next vehicle to branch on is the one with the fewest options still able to reach the
  goal (fail first), children in decreasing order of their bound;
* a child is pruned when its (safe, slightly inflated) upper bound is below the goal
  ``max(aspiration, best - tol)``; the aspiration starts just below the root bound and is
  lowered geometrically until some leaf reaches it.

The bound of a partial assignment (teams with counts ``c_j`` so far, ``r`` vehicles left,
``a_j`` of them having target ``j`` in their set) relaxes "each vehicle picks from its own set"
to "target ``j`` ends with at most ``c_j + a_j`` vehicles". ``log U`` is concave (log-sigmoid),
so for a given number ``k`` of new teams the best product is obtained greedily from the largest
marginal gains ``log U(m+1) - log U(m)`` (resource allocation with concave separable utility),
with the ``k`` largest caps and ``k`` largest weights among untouched targets; the bound is the
max over ``k``, plus ``eps * min(current min margin, min over remaining vehicles of their best
margin)``. With ``eps > 0`` the options whose margin cannot reach the goal even with that V'
bound are dropped and the bound recomputed (margin filtering). The bound is exact at a leaf, so
the search is exact; it is still exponential in the worst case (see the benchmark).
"""

from __future__ import annotations

__all__ = ["AssignmentResult", "DEFAULT_EPSILON", "VALUE_QUANTUM", "solve_assignment"]

import bisect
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
VALUE_QUANTUM = 1e-9
_BOUND_RTOL = 1e-12  # inflation of the bound against rounding (exp of a sum vs a product)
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


class _BranchAndBound:
    """Depth-first branch and bound with dynamic vehicle order (see the module docstring)."""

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
        self.best_margin = [max((self.margin[i][t] for t in s), default=-math.inf)
                            for i, s in enumerate(self.sets)]

    # -- public -------------------------------------------------------------------------
    def solve(self) -> tuple[tuple[int | None, ...], float, int]:
        if not self.active:
            return tuple(self.assigned), 0.0, 0
        self._prepare()
        self._maximum()
        assert self.incumbent is not None
        return self.incumbent, self.best, self.nodes

    # -- set-up -------------------------------------------------------------------------
    def _prepare(self) -> None:
        self.remaining = list(self.active)
        self.counts = [0] * self.n_targets
        self.avail = [0] * self.n_targets
        for i in self.remaining:
            for t in self.sets[i]:
                self.avail[t] += 1
        self.assigned = [None] * len(self.assigned)

    # -- the search ---------------------------------------------------------------------
    def _maximum(self) -> None:
        """G* into ``self.incumbent`` (its value ``self.best``).

        Depth first, children best bound first. A child is pruned when its (safe) bound is
        below the aspiration, or lies in a lower tie class than the incumbent, or in the same
        class while every completion of it is lexicographically greater than the incumbent.
        The aspiration starts just below the root's bound; if no leaf reaches it, the gap to
        the root bound quadruples and the search repeats (iterated aspiration windows). The
        next vehicle to branch on is the one with the fewest options still able to reach the
        goal (fail first), ties to the lower index.
        """
        self.goal = -math.inf
        root, _ = self._bound(math.inf)
        gap = self.epsilon / 8.0 if self.epsilon > 0.0 else 1e-3
        guess = root - gap
        while True:
            self.aspiration = guess if guess > 0.0 else -math.inf
            self.best, self.goal = -math.inf, self.aspiration
            self.q_best = -1 << 62
            self.incumbent: tuple[int | None, ...] | None = None
            self._dfs(math.inf, -math.inf)
            if self.incumbent is not None:
                return
            gap *= 4.0
            guess = root - gap

    def _dfs(self, dmin: float, theta: float) -> None:
        v = self._pick_vehicle(theta)
        self.remaining.remove(v)
        for t in self.sets[v]:
            self.avail[t] -= 1
        for ub, t, child_dmin, child_theta in self._children(v, dmin, theta):
            if ub < self.goal:
                break  # children come best bound first
            q = _quantum(ub)
            if q < self.q_best:
                break
            self.counts[t] += 1
            self.assigned[v] = t
            sign = -1 if q > self.q_best else self._lex_sign()
            if sign < 0 or (sign == 0 and self.remaining):
                if not self.remaining:  # ub is the exact value at a leaf
                    self.incumbent, self.best, self.q_best = tuple(self.assigned), ub, q
                    self.goal = max(self.aspiration, q * VALUE_QUANTUM - 1e-3 * VALUE_QUANTUM)
                else:
                    self._dfs(child_dmin, child_theta)
            self.counts[t] -= 1
            self.assigned[v] = None
        for t in self.sets[v]:
            self.avail[t] += 1
        bisect.insort(self.remaining, v)

    def _lex_sign(self) -> int:
        """-1 / +1 if every completion of the current partial assignment is lexicographically
        smaller / greater than the incumbent, 0 if undecided (or equal)."""
        inc = self.incumbent
        if inc is None:
            return -1
        for i in self.active:
            a = self.assigned[i]
            if a is None:
                return 0
            c = inc[i]
            assert c is not None
            if a != c:
                return -1 if a < c else 1
        return 0

    def _pick_vehicle(self, theta: float) -> int:
        best_v, best_key = -1, (math.inf, math.inf)
        for v in self.remaining:
            row = self.margin[v]
            key = (sum(1 for t in self.sets[v] if row[t] >= theta), len(self.sets[v]))
            if key < best_key:
                best_v, best_key = v, key
        return best_v

    # -- helpers -----------------------------------------------------------------------
    def _children(
        self, v: int, dmin_now: float, theta: float
    ) -> list[tuple[float, int, float, float]]:
        """(bound or exact leaf value, target, new min margin, margin cut), best bound first.

        Options whose margin is below the node's cut ``theta`` cannot reach the goal and are
        not evaluated.
        """
        leaf = not self.remaining
        row = self.margin[v]
        out = []
        for t in self.sets[v]:
            d = row[t]
            if d < theta:
                continue
            dmin = d if d < dmin_now else dmin_now
            self.counts[t] += 1
            self.nodes += 1
            if leaf:
                self.assigned[v] = t
                value = assignment_value(self.assigned, self.margin, self.weights,
                                         self.epsilon, self.utilities)
                self.assigned[v] = None
                cut = theta
            else:
                value, cut = self._bound(dmin)
            self.counts[t] -= 1
            out.append((value, t, dmin, cut))
        out.sort(key=lambda c: (-c[0], c[1]))
        return out

    def _bound(self, dmin: float) -> tuple[float, float]:
        """Upper bound on V over the completions that could reach ``self.goal``, and the cut.

        First the profile bound on V' with the caps of all remaining options; then, if
        ``eps > 0``, options whose margin is too small to reach the goal even with that V'
        are dropped (a completion using one has ``V < goal``), the caps are recounted and the
        profile bound is taken again. Returns ``(-inf, .)`` when no completion can reach the
        goal, and the margin cut ``theta`` below which options are useless in this subtree.
        """
        remaining = len(self.remaining)
        vp = self._vprime_bound(self.avail, remaining)
        if vp == -math.inf:
            return -math.inf, math.inf
        eps = self.epsilon
        if eps == 0.0 or self.goal == -math.inf:
            margin_bound = min([dmin] + [self.best_margin[v] for v in self.remaining])
            return vp + eps * margin_bound, -math.inf
        theta = -math.inf
        for _ in range(2):
            theta = (self.goal - vp) / eps - _THETA_SLACK
            if dmin < theta:
                return -math.inf, math.inf
            avail = [0] * self.n_targets
            margin_bound = dmin
            for v in self.remaining:
                row = self.margin[v]
                best_d = -math.inf
                for t in self.sets[v]:
                    d = row[t]
                    if d >= theta:
                        avail[t] += 1
                        if d > best_d:
                            best_d = d
                if best_d == -math.inf:
                    return -math.inf, math.inf
                if best_d < margin_bound:
                    margin_bound = best_d
            new_vp = self._vprime_bound(avail, remaining)
            if new_vp == -math.inf:
                return -math.inf, math.inf
            if new_vp >= vp:
                break
            vp = new_vp
        return vp + eps * margin_bound, theta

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
        return best * (1.0 + _BOUND_RTOL) + 1e-13
