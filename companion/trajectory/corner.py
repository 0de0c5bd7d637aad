"""The kappa family of corner manoeuvres between two straight legs (paper Sec. III-D).

Contract
--------
A corner is the waypoint ``W`` where a straight leg of heading ``psi_in`` meets the next leg of
heading ``psi_out``; ``theta = wrap(psi_out - psi_in)`` is the signed turn angle,
``0 < |theta| <= pi``. The vehicle is the unicycle of eq. (8) at constant speed ``V`` with
``|u1| <= c``, so every arc below has the minimum radius ``R = V / c``.

Every member of the family is symmetric about the corner's bisector and made of three arcs of
radius ``R`` (Algorithm 2 of the paper, generalised):

1. leave the incoming leg at the distance ``footprint`` before ``W``, turning *away* from the
   corner (``u1 = -sign(theta) c``) through ``beta``;
2. fly the inscribed circle ``C`` (radius ``R``, centre on the interior bisector at the
   distance ``D = R + d`` from ``W``) through ``gamma = |theta| + 2 beta``
   (``u1 = +sign(theta) c``); its point nearest to ``W`` is at the distance ``d``;
3. turn away again through ``beta`` and join the outgoing leg at ``footprint`` after ``W``.

With ``h = D cos(|theta|/2)`` (the distance of C's centre from either leg):
``cos beta = (R + h) / (2 R)``, ``footprint = D sin(|theta|/2) + 2 R sin beta``, and the
manoeuvre's length minus the length of the two leg pieces it replaces is
``excess = R (|theta| + 4 beta) - 2 footprint``.

``kappa = d / d1`` with ``d1 = R (sec(|theta|/2) - 1)`` (the paper's parameterisation):
``kappa = 1`` is Algorithm 1 (``beta = 0``: the tangent fillet, the minimum-time transition,
``excess = R |theta| - 2 R tan(|theta|/2)``) and ``kappa = 0`` is Algorithm 2 (C passes
through the waypoint). ``excess`` is strictly decreasing in ``D`` (in ``beta`` form its
derivative is ``4 (1 - cos beta + tan(|theta|/2) sin beta) >= 0``), so the length-matched
member (Anderson & Beard 2002) is the unique root of ``excess(D) = 0`` on ``[R, R + d1]``,
found by ``scipy.optimize.brentq``. For a reversal (``|theta| = pi``) ``d1`` is infinite, the
root is still finite (``D = (7 pi / 6 - sqrt 3) R``) and ``kappa`` is reported as 0.

``footprint(D)`` is unimodal on ``[R, R + d1]`` with its maximum at
``D_m = (2 R sin(|theta|/2) - R) / cos(|theta|/2)`` (when that lies inside), so the members
whose footprint fits a limit form at most two intervals of ``D``; see :func:`feasible_ranges`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from scipy.optimize import brentq

__all__ = [
    "CornerFamily",
    "corner_family",
    "feasible_ranges",
]

_XTOL_REL = 1e-13


@dataclass(frozen=True, slots=True)
class CornerFamily:
    """The kappa family of one corner of unsigned turn angle ``theta_rad`` and radius ``R``.

    Parameters
    ----------
    theta_rad : float
        Unsigned turn angle, in (0, pi].
    radius_m : float
        Minimum turn radius ``R = V / c``.

    Notes
    -----
    ``d_min_m = R`` (kappa = 0) and ``d_max_m = R sec(theta/2)`` (kappa = 1, infinite for a
    reversal) bound the centre distance ``D``.
    """

    theta_rad: float
    radius_m: float
    # cos and sin of theta / 2, once: the TG's solves evaluate the excess ~10^5 times an epoch
    _half_cos: float = field(init=False, repr=False, compare=False)
    _half_sin: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_half_cos", math.cos(self.theta_rad / 2.0))
        object.__setattr__(self, "_half_sin", math.sin(self.theta_rad / 2.0))

    @property
    def d_min_m(self) -> float:
        """Centre distance of Algorithm 2 (kappa = 0), m."""
        return self.radius_m

    @property
    def d_max_m(self) -> float:
        """Centre distance of Algorithm 1 (kappa = 1), m; ``inf`` for a reversal."""
        c = self._half_cos
        return self.radius_m / c if c > 1e-15 else math.inf

    def beta_rad(self, d_m: float) -> float:
        """Angle of each turn-away arc for the centre distance ``d_m``."""
        r = self.radius_m
        cos_beta = (r + d_m * self._half_cos) / (2.0 * r)
        return math.acos(min(1.0, max(-1.0, cos_beta)))

    def footprint_m(self, d_m: float) -> float:
        """Distance from the waypoint at which the manoeuvre leaves (and joins) the legs."""
        if math.isinf(d_m):
            return math.inf
        return self._footprint(d_m, self.beta_rad(d_m))

    def _footprint(self, d_m: float, beta: float) -> float:
        return d_m * self._half_sin + 2.0 * self.radius_m * math.sin(beta)

    def excess_m(self, d_m: float) -> float:
        """Manoeuvre length minus the length of the two leg pieces it replaces, m."""
        if math.isinf(d_m):
            return -math.inf
        # beta_rad and _footprint written out (the same operations): the solves' inner loop
        r = self.radius_m
        beta = math.acos(min(1.0, max(-1.0, (r + d_m * self._half_cos) / (2.0 * r))))
        return r * (self.theta_rad + 4.0 * beta) - 2.0 * (
            d_m * self._half_sin + 2.0 * r * math.sin(beta)
        )

    def kappa(self, d_m: float) -> float:
        """The paper's kappa = d / d1 of the centre distance ``d_m`` (0 for a reversal)."""
        span = self.d_max_m - self.d_min_m
        if math.isinf(span):
            return 0.0
        if span <= 0.0:
            return 1.0
        return min(1.0, max(0.0, (d_m - self.d_min_m) / span))

    def d_of_kappa(self, kappa: float) -> float:
        """Centre distance of a given kappa in [0, 1] (``inf`` for kappa > 0 at a reversal)."""
        span = self.d_max_m - self.d_min_m
        if kappa <= 0.0:
            return self.d_min_m
        return self.d_min_m + kappa * span

    def min_footprint_m(self) -> float:
        """Smallest footprint of any family member (the footprint is unimodal in ``D``), m."""
        return min(self.footprint_m(self.d_min_m), self.footprint_m(self.d_max_m))

    def d_upper_m(self) -> float:
        """A finite upper bound of the centre distances worth searching, m.

        Beyond ``R (theta + 4 beta0) / (2 sin(theta/2))`` the excess is negative whatever
        ``beta``, so no length match lies further out; this caps the reversal's infinite range.
        """
        s = self._half_sin
        bound = (
            self.radius_m * (self.theta_rad + 4.0 * self.beta_rad(self.d_min_m)) / (2.0 * s)
            + self.radius_m
        )
        return min(self.d_max_m, bound)

    def d_peak_m(self) -> float:
        """Centre distance of the largest footprint within ``[d_min, d_max]``."""
        c, s = self._half_cos, self._half_sin
        if c <= 1e-15:
            return math.inf
        d_peak = self.radius_m * (2.0 * s - 1.0) / c
        return min(self.d_max_m, max(self.d_min_m, d_peak))

    def solve_d(self, excess_target_m: float, lo_m: float, hi_m: float) -> float:
        """Centre distance in ``[lo_m, hi_m]`` whose excess is ``excess_target_m``.

        The excess is decreasing in ``D``; the target is clamped to the interval's range.
        """
        f_lo = self.excess_m(lo_m) - excess_target_m
        if f_lo <= 0.0:
            return lo_m
        hi = min(hi_m, self.d_upper_m()) if math.isinf(hi_m) else hi_m
        f_hi = self.excess_m(hi) - excess_target_m
        if f_hi >= 0.0:
            return hi
        return float(
            brentq(
                lambda d: self.excess_m(d) - excess_target_m,
                lo_m,
                hi,
                xtol=_XTOL_REL * self.radius_m,
                rtol=8.9e-16,
            )
        )

    def matched_d_m(self) -> float:
        """Centre distance of the member as long as the waypoint path (excess 0)."""
        return self.solve_d(0.0, self.d_min_m, self.d_upper_m())


def corner_family(theta_rad: float, radius_m: float) -> CornerFamily:
    """The kappa family of a corner of unsigned turn angle ``theta_rad`` (0 < theta <= pi).

    Examples
    --------
    >>> fam = corner_family(math.pi / 2, 100.0)
    >>> round(fam.excess_m(fam.d_max_m), 6) == round(100.0 * (math.pi / 2 - 2.0), 6)
    True
    >>> abs(fam.excess_m(fam.matched_d_m())) < 1e-6
    True
    """
    if not 0.0 < theta_rad <= math.pi + 1e-12:
        raise ValueError(f"turn angle must be in (0, pi], got {theta_rad!r}")
    if not radius_m > 0.0:
        raise ValueError(f"radius must be positive, got {radius_m!r}")
    return CornerFamily(min(theta_rad, math.pi), radius_m)


def feasible_ranges(fam: CornerFamily, limit_m: float) -> list[tuple[float, float]]:
    """The intervals of centre distance whose footprint is at most ``limit_m``.

    Returns
    -------
    list of (d_lo_m, d_hi_m)
        Zero, one or two disjoint intervals in increasing order within ``[d_min, d_max]``;
        ``d_hi_m`` may be ``inf`` only for a reversal (it never is, since the footprint grows
        without bound there).
    """
    d_lo, d_hi = fam.d_min_m, fam.d_max_m
    d_pk = fam.d_peak_m()

    def fp(d: float) -> float:
        return fam.footprint_m(d) - limit_m

    tol = _XTOL_REL * fam.radius_m
    out: list[tuple[float, float]] = []
    # Rising part [d_lo, d_pk]: feasible from d_lo up to the crossing.
    if fp(d_lo) <= 0.0:
        if math.isinf(d_pk):
            hi = fam.d_upper_m() * 4.0 + 10.0 * fam.radius_m
            while fp(hi) <= 0.0:
                hi *= 2.0
            out.append((d_lo, float(brentq(fp, d_lo, hi, xtol=tol))))
            return out
        if fp(d_pk) <= 0.0:
            # The whole interval fits (the footprint falls after the peak).
            return [(d_lo, d_hi)]
        out.append((d_lo, float(brentq(fp, d_lo, d_pk, xtol=tol))))
    # Falling part [d_pk, d_hi]: feasible from the crossing to d_hi.
    if not math.isinf(d_hi) and fp(d_hi) <= 0.0:
        if fp(d_pk) <= 0.0:
            out.append((d_pk, d_hi))
        else:
            out.append((float(brentq(fp, d_pk, d_hi, xtol=tol)), d_hi))
    return out
