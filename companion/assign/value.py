"""Team value of an assignment: MaxForce x MaxSpread (eq. (7)) plus the epsilon tie-breaker.

Contract
--------
``V(G) = W(Gamma) * prod_{T in Gamma} U(m(T)) + eps * min_i [mu_A_i(G_i) - mu_R_i(G_i)]``

* ``U(m) = 1 / (1 + exp(-3 (m - 2)))``: the MaxForce sigmoid of a team of ``m`` vehicles.
* ``Gamma``: targets with at least one vehicle. Vehicles left unassigned (``None``: no target
  reachable) are in no team and not in the minimum; an assignment with nobody assigned has
  ``V = 0``.
* ``W(Gamma)``, the MaxSpread factor, is the paper's ``|Gamma|`` generalised with target
  priorities ``p_j > 0``: ``W = sum_{T in Gamma} p_T / mean_j(p_j)``, the mean over all N
  targets of the instance. It reduces to ``|Gamma|`` exactly when all priorities are equal (the
  weights are then set to exactly 1.0, so no rounding enters); it is strictly increasing in
  each covered target's priority (a high-priority target is worth covering first, the problem
  statement's preference), invariant to the priorities' scale (units do not matter) and keeps
  the mean covered target worth 1, so it stays on the scale of ``|Gamma|`` against which the
  paper tuned the sigmoid and ``eps``.

Every value is computed by :func:`assignment_value` in one canonical order (team sizes sorted,
targets ascending), so two methods that evaluate the same assignment get the same float.
"""

from __future__ import annotations

__all__ = [
    "priority_weights",
    "team_configuration_values",
    "team_utility",
    "assignment_value",
    "integer_partitions",
]

import math
from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray


def team_utility(m: int) -> float:
    """MaxForce sigmoid ``U(m) = 1 / (1 + exp(-3 (m - 2)))`` for a team of ``m`` vehicles."""
    return 1.0 / (1.0 + math.exp(-3.0 * (m - 2)))


def priority_weights(priority: ArrayLike, n_targets: int) -> tuple[float, ...]:
    """Per-target weights ``p_j / mean(p)``; exactly 1.0 each when all priorities are equal.

    Raises
    ------
    ValueError
        Wrong length, or a priority that is not finite and positive.
    """
    p = np.asarray(priority, dtype=float).ravel()
    if p.size != n_targets:
        raise ValueError(f"priority has {p.size} entries for {n_targets} targets")
    if not np.all(np.isfinite(p) & (p > 0.0)):
        raise ValueError("priorities must be finite and > 0")
    if p.size == 0 or np.all(p == p[0]):
        return (1.0,) * p.size
    w = p / float(np.mean(p))
    return tuple(float(x) for x in w)


def assignment_value(
    assignment: Sequence[int | None],
    margin: Sequence[Sequence[float]] | NDArray[np.float64],
    weights: Sequence[float],
    epsilon: float,
    utilities: Sequence[float],
) -> float:
    """V(G) of one assignment, computed canonically.

    Parameters
    ----------
    assignment : target index (or None) per vehicle
    margin : (M, N) array of ``mu_A - mu_R``
    weights : per-target weights from :func:`priority_weights`
    epsilon : weight of the min-margin tie-breaker
    utilities : ``utilities[m] = U(m)`` for ``m = 0..M``
    """
    counts: dict[int, int] = {}
    dmin = math.inf
    for i, t in enumerate(assignment):
        if t is None:
            continue
        counts[t] = counts.get(t, 0) + 1
        d = float(margin[i][t])
        if d < dmin:
            dmin = d
    if not counts:
        return 0.0
    return _v_prime(counts, weights, utilities) + epsilon * dmin


def _v_prime(counts: dict[int, int], weights: Sequence[float], utilities: Sequence[float]) -> float:
    w = 0.0
    for t in sorted(counts):
        w += weights[t]
    prod = 1.0
    for m in sorted(counts.values(), reverse=True):
        prod *= utilities[m]
    return w * prod


def integer_partitions(n: int, largest: int | None = None) -> Iterator[tuple[int, ...]]:
    """Partitions of ``n`` as non-increasing tuples, largest part first."""
    largest = n if largest is None else largest
    if n == 0:
        yield ()
        return
    for first in range(min(n, largest), 0, -1):
        for rest in integer_partitions(n - first, first):
            yield (first, *rest)


def team_configuration_values(n_vehicles: int) -> list[tuple[tuple[int, ...], float]]:
    """V' of eq. (7) for every team configuration of ``n_vehicles`` (the paper's Fig. 4).

    Returns ``(configuration, value)`` pairs, best first (ties: larger first team first).
    """
    rows = []
    for part in integer_partitions(n_vehicles):
        prod = 1.0
        for m in part:
            prod *= team_utility(m)
        rows.append((part, len(part) * prod))
    rows.sort(key=lambda r: -r[1])
    return rows
