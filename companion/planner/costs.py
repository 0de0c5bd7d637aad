"""Edge costs of the threat Voronoi graph: eq. (1)-(3) of Beard et al. (2002), Sec. III-A.

Contract
--------
Inputs are ENU metres: segment end points ``p0_m``, ``p1_m`` of shape ``(E, 2)`` and threat
positions ``threats_m`` of shape ``(P, 2)``; ``alpha`` is the threat scale in m^4.

- :func:`edge_threat_costs` is eq. (1): ``J_threat,i = alpha * L_i / 3 * sum_j (d_{1/6}^-4 +
  d_{1/2}^-4 + d_{5/6}^-4)``, the three-point rule for ``alpha * integral of d^-4 along the
  edge``. With alpha in m^4 the result has the unit of a length (m).
- eq. (2) is the edge length ``L_i`` (m) and eq. (3) the weighted sum
  ``J_i = kappa * L_i + (1 - kappa) * J_threat,i`` (:func:`edge_costs`).
- :func:`polyline_threat_cost` sums eq. (1) over the segments of a waypoint path.

Vectorised over edges x threats with numpy broadcasting (chunked over edges to bound memory);
no Python loop over threats. A sample point exactly on a threat gives ``inf``; a zero-length
edge costs 0.

Accuracy of the three-point rule (measured against an adaptive quadrature of alpha/d^4 in
tests/test_planner_costs.py): for a threat abreast of the edge (the case of the two threats
that generate a Voronoi edge) at a perpendicular offset of at least 0.6 L the error is below
2 % (the paper's "near threats"; typically 0.2-1.5 %); a threat anywhere at least 2 L from
every point of the edge is within 2 %, and at 5 L within a few tenths of a percent. The rule
breaks down when the threat is close compared with the sample spacing L/3: 4-10 % abreast at
0.4 L, 10-17 % at 0.3 L, a factor 2 or more at 0.1 L; and off the edge's end, where the end
segment L/6 is unsampled: 5.6 % for a threat on the edge's line L beyond its end, 17 % at L/2.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["edge_costs", "edge_threat_costs", "polyline_threat_cost"]

_SAMPLE_FRACTIONS = np.array([1.0 / 6.0, 0.5, 5.0 / 6.0])
_CHUNK_ELEMENTS = 1 << 20  # edges * 3 * threats per block: bounds temporary memory (~8 MB)


def edge_threat_costs(
    p0_m: ArrayLike, p1_m: ArrayLike, threats_m: ArrayLike, alpha: float
) -> NDArray[np.float64]:
    """Threat cost of each straight edge, eq. (1).

    Parameters
    ----------
    p0_m, p1_m : array_like, shape (E, 2)
        Edge end points, ENU metres.
    threats_m : array_like, shape (P, 2)
        Threat positions, ENU metres (P may be 0).
    alpha : float
        Threat scale factor, m^4.

    Returns
    -------
    numpy.ndarray, shape (E,)
        ``alpha * L / 3 * sum over threats and the points L/6, L/2, 5L/6 of d^-4`` (m).
    """
    p0 = np.asarray(p0_m, dtype=float).reshape(-1, 2)
    p1 = np.asarray(p1_m, dtype=float).reshape(-1, 2)
    threats = np.asarray(threats_m, dtype=float).reshape(-1, 2)
    if p0.shape != p1.shape:
        raise ValueError(f"p0_m {p0.shape} and p1_m {p1.shape} must have the same shape")
    n_edges = p0.shape[0]
    out = np.zeros(n_edges)
    if n_edges == 0 or threats.shape[0] == 0:
        return out
    length = np.hypot(*(p1 - p0).T)
    chunk = max(1, _CHUNK_ELEMENTS // (3 * threats.shape[0]))
    for lo in range(0, n_edges, chunk):
        hi = min(n_edges, lo + chunk)
        out[lo:hi] = _inverse_quartic_sums(p0[lo:hi], p1[lo:hi], threats)
    with np.errstate(invalid="ignore", over="ignore"):
        cost = alpha * length / 3.0 * out
    cost[length == 0.0] = 0.0
    return cost


def edge_costs(length_m: ArrayLike, threat_cost: ArrayLike, kappa: float) -> NDArray[np.float64]:
    """Total edge cost, eq. (3): ``kappa * L + (1 - kappa) * J_threat``."""
    return kappa * np.asarray(length_m, dtype=float) + (1.0 - kappa) * np.asarray(
        threat_cost, dtype=float
    )


def polyline_threat_cost(waypoints_m: ArrayLike, threats_m: ArrayLike, alpha: float) -> float:
    """Threat cost of a waypoint path: eq. (1) summed over its segments.

    Parameters
    ----------
    waypoints_m : array_like, shape (n, 2)
        The path, ENU metres; fewer than two points cost 0.
    threats_m : array_like, shape (P, 2)
        Threat positions, ENU metres.
    alpha : float
        Threat scale factor, m^4.
    """
    w = np.asarray(waypoints_m, dtype=float).reshape(-1, 2)
    if w.shape[0] < 2:
        return 0.0
    return float(edge_threat_costs(w[:-1], w[1:], threats_m, alpha).sum())


def _inverse_quartic_sums(
    p0: NDArray[np.float64], p1: NDArray[np.float64], threats: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Sum over the three sample points and all threats of d^-4, per edge (broadcast)."""
    pts = p0[:, None, :] + _SAMPLE_FRACTIONS[None, :, None] * (p1 - p0)[:, None, :]  # (E,3,2)
    pts = pts.reshape(-1, 2)
    d2 = np.subtract.outer(pts[:, 0], threats[:, 0])  # (3E, P)
    np.multiply(d2, d2, out=d2)
    dy = np.subtract.outer(pts[:, 1], threats[:, 1])
    np.multiply(dy, dy, out=dy)
    d2 += dy
    np.multiply(d2, d2, out=d2)
    with np.errstate(divide="ignore", over="ignore"):  # d^4 == 0 or subnormal: infinite cost
        np.reciprocal(d2, out=d2)
    return d2.sum(axis=1).reshape(-1, 3).sum(axis=1)
