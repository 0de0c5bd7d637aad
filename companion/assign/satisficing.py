"""Individually satisficing target sets: median costs, eq. (5) and eq. (6).

Contract
--------
Inputs are plain numbers from the path planner (Sec. III-A): for every vehicle ``i`` and target
``j`` the lengths (m) and threat costs (eq. (1), unit m when alpha is in m^4) of its k-best
candidate paths. Outputs are numpy arrays and a frozen dataclass; nothing here does I/O.

* :func:`median_costs` -- the median length ``J_length(V_i, T_j)`` and median threat
  ``J_threat(V_i, T_j)`` over the k candidates (the paper: "the median operator throws away
  targets that have only one good path"); ``+inf`` where no path reaches a target.
* :func:`satisficing` -- acceptability ``mu_A`` and rejectability ``mu_R`` of eq. (5), each
  normalised per vehicle over its reachable targets, and the individually satisficing set
  ``S_Vi = {T : mu_A(T) > b_i mu_R(T)}`` of eq. (6) (the text's ``mu_B`` is ``mu_R``).

Degenerate cases (the paper is silent; these are our rules)
------------------------------------------------------------
* Unreachable target (median ``+inf`` or NaN): never satisficing; it does not take part in the
  max/min of eq. (5); its ``mu_A`` is reported as 0 and its ``mu_R`` as 1 (the worst values).
* ``max == min`` over the reachable targets (one reachable target, or equal costs): every
  reachable target is "the closest" (``mu_A = 1``) or "the least exposed" (``mu_R = 0``).
* A vehicle with no reachable target has an empty set; the search leaves it unassigned.

Selectivity rule (the paper: "b_i can be adjusted to ensure that S_Vi is nonempty")
-------------------------------------------------------------------------------------
``b`` (the mission's ``[assignment] selectivity``, default 1.0: the paper's reading "the
ShortPath objective contributes more than AvoidThreats") is used as given whenever ``S_Vi(b)``
is non-empty. It is lowered for a vehicle only when its set would be empty, and only as far as
needed: with the strict ``>`` of eq. (6) the set ``{b' : S(b') != {}}`` is the open interval
``(-inf, b*)`` with ``b* = max_T mu_A(T) / mu_R(T)`` (over targets with ``mu_R > 0``), so there
is no largest admissible ``b'``. We report ``b_i = b*`` (the supremum) and take ``S_Vi`` as the
limit of ``S(b')`` for ``b' -> b*`` from below, i.e. the targets whose ratio attains ``b*``
(compared by cross-multiplication, exactly, without division). This equals ``S(b')`` for every
``b'`` between the second largest ratio and ``b*``.

When can the set be empty at all? The closest target has ``mu_A = 1`` and the least exposed
target ``mu_R = 0``; the latter is satisficing whenever ``mu_A > 0`` there. Hence ``S(b)`` is
empty only if the least exposed target is also the farthest and ``b >= 1 / mu_R(closest)``, so
never for ``b < 1``, and ``b* >= 1`` whenever lowering happens.
"""

from __future__ import annotations

__all__ = ["DEFAULT_SELECTIVITY", "Satisficing", "median_costs", "satisficing"]

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

DEFAULT_SELECTIVITY = 1.0


@dataclass(frozen=True, eq=False)
class Satisficing:
    """Eq. (5)-(6) for a team of M vehicles and N targets.

    Attributes
    ----------
    mu_a : (M, N) float array
        Acceptability, 1 for the closest reachable target, 0 for the farthest.
    mu_r : (M, N) float array
        Rejectability (normalised median threat), 1 for the most exposed, 0 for the least.
    sets : tuple of M tuples of int
        ``S_Vi``: ascending target indices; empty when no target is reachable.
    selectivity_used : (M,) float array
        ``b_i`` actually used (the requested ``b`` unless it had to be lowered).
    reachable : (M, N) bool array
        Finite median length and threat.
    """

    mu_a: NDArray[np.float64]
    mu_r: NDArray[np.float64]
    sets: tuple[tuple[int, ...], ...]
    selectivity_used: NDArray[np.float64]
    reachable: NDArray[np.bool_]

    @property
    def n_vehicles(self) -> int:
        """M."""
        return int(self.mu_a.shape[0])

    @property
    def n_targets(self) -> int:
        """N."""
        return int(self.mu_a.shape[1])

    @property
    def margin(self) -> NDArray[np.float64]:
        """``mu_A - mu_R`` per (vehicle, target), the epsilon term of V."""
        return self.mu_a - self.mu_r


def median_costs(
    lengths_m: Sequence[Sequence[ArrayLike]],
    threats: Sequence[Sequence[ArrayLike]],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Median length and median threat cost over each (vehicle, target)'s candidate paths.

    Parameters
    ----------
    lengths_m : list over M vehicles of lists over N targets of 1-D arrays
        Lengths (m) of the k-best candidates; an empty array means no path.
    threats : same shape
        Threat costs (eq. (1)) of the same candidates.

    Returns
    -------
    median_length_m, median_threat : (M, N) float arrays
        ``+inf`` where a target has no path (or only non-finite ones).

    Raises
    ------
    ValueError
        Ragged input or a length/threat count mismatch.
    """
    m = len(lengths_m)
    if len(threats) != m:
        raise ValueError("lengths_m and threats must have the same number of vehicles")
    n = len(lengths_m[0]) if m else 0
    med_len = np.full((m, n), np.inf)
    med_thr = np.full((m, n), np.inf)
    for i in range(m):
        if len(lengths_m[i]) != n or len(threats[i]) != n:
            raise ValueError(f"vehicle {i}: expected {n} targets")
        for j in range(n):
            lens = np.asarray(lengths_m[i][j], dtype=float).ravel()
            thrs = np.asarray(threats[i][j], dtype=float).ravel()
            if lens.shape != thrs.shape:
                raise ValueError(
                    f"vehicle {i}, target {j}: {lens.size} lengths, {thrs.size} threats"
                )
            ok = np.isfinite(lens) & np.isfinite(thrs)
            if ok.any():
                med_len[i, j] = float(np.median(lens[ok]))
                med_thr[i, j] = float(np.median(thrs[ok]))
    return med_len, med_thr


def satisficing(
    median_length_m: ArrayLike,
    median_threat: ArrayLike,
    *,
    selectivity: float = DEFAULT_SELECTIVITY,
) -> Satisficing:
    """Acceptability, rejectability (eq. (5)) and satisficing sets (eq. (6)).

    Parameters
    ----------
    median_length_m, median_threat : (M, N) array_like
        From :func:`median_costs`; non-finite entries mark unreachable targets.
    selectivity : float
        ``b >= 0`` of eq. (6); lowered per vehicle only when its set would be empty (see the
        module docstring for the exact rule).

    Returns
    -------
    Satisficing

    Raises
    ------
    ValueError
        Shapes differ, or ``selectivity`` is negative or not finite.

    Examples
    --------
    >>> s = satisficing([[10.0, 20.0, 30.0]], [[3.0, 1.0, 2.0]], selectivity=1.0)
    >>> s.sets
    ((0, 1),)
    """
    lengths = np.atleast_2d(np.asarray(median_length_m, dtype=float))
    threat = np.atleast_2d(np.asarray(median_threat, dtype=float))
    if lengths.shape != threat.shape or lengths.ndim != 2:
        raise ValueError(f"shapes differ: {lengths.shape} vs {threat.shape}")
    if not (np.isfinite(selectivity) and selectivity >= 0.0):
        raise ValueError(f"selectivity must be finite and >= 0, got {selectivity!r}")
    reachable = np.isfinite(lengths) & np.isfinite(threat)
    mu_a = np.zeros(lengths.shape)
    mu_r = np.ones(lengths.shape)
    sets: list[tuple[int, ...]] = []
    used = np.full(lengths.shape[0], float(selectivity))
    for i in range(lengths.shape[0]):
        ok = reachable[i]
        mu_a[i, ok] = _normalise(lengths[i, ok], descending=True)
        mu_r[i, ok] = _normalise(threat[i, ok], descending=False)
        members, used[i] = _satisficing_row(mu_a[i], mu_r[i], ok, float(selectivity))
        sets.append(members)
    return Satisficing(
        mu_a=mu_a, mu_r=mu_r, sets=tuple(sets), selectivity_used=used, reachable=reachable
    )


def _normalise(values: NDArray[np.float64], *, descending: bool) -> NDArray[np.float64]:
    """Eq. (5): (max - x)/(max - min) if descending else (x - min)/(max - min)."""
    if values.size == 0:
        return values
    lo, hi = float(values.min()), float(values.max())
    if hi == lo:
        return np.full(values.shape, 1.0 if descending else 0.0)
    span = hi - lo
    return (hi - values) / span if descending else (values - lo) / span


def _satisficing_row(
    mu_a: NDArray[np.float64], mu_r: NDArray[np.float64], ok: NDArray[np.bool_], b: float
) -> tuple[tuple[int, ...], float]:
    """S_Vi of one vehicle and the selectivity used (module docstring: selectivity rule)."""
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return (), b
    members = tuple(int(j) for j in idx if mu_a[j] > b * mu_r[j])
    if members:
        return members, b
    # Empty: every reachable target has mu_r > 0 here (mu_r == 0 would need mu_a <= 0, but then
    # that target is the farthest and the closest one, mu_a == 1, has mu_r > 0 and ratio >= 1).
    cand = [int(j) for j in idx if mu_r[j] > 0.0]
    best = cand[0]
    for j in cand[1:]:
        if mu_a[j] * mu_r[best] > mu_a[best] * mu_r[j]:
            best = j
    top = tuple(j for j in cand if mu_a[j] * mu_r[best] == mu_a[best] * mu_r[j])
    return top, float(mu_a[best] / mu_r[best])
