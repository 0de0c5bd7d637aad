"""Small geometry helpers and frame conversions shared by every block.

Frames
------
The core works in ENU metres ``(east_m, north_m)`` from the mission's ``home``; headings in
the core are ``heading_rad`` in the ENU math convention (0 = east, counter-clockwise
positive), so the paper's eq. (8) reads ``X' = V cos psi`` (east), ``Y' = V sin psi`` (north).
Mission files and operators use compass degrees (0 = north, clockwise); geodetic latitude,
longitude and altitude only appear at the MAVLink edge (``companion/link``, ``sim/``), through
:func:`enu_to_geodetic` / :func:`geodetic_to_enu` (pymap3d, WGS-84).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pymap3d

__all__ = [
    "circle_entry_time",
    "clear_heading_deg",
    "compass_deg_to_heading_rad",
    "enu_to_geodetic",
    "geodetic_to_enu",
    "heading_rad_to_compass_deg",
    "point_polyline_distance",
    "polyline_clearance",
    "polyline_length",
    "run_clearance_m",
    "truncate_all_at_circle",
    "truncate_all_at_circles",
    "truncate_at_circle",
    "wrap_pi",
]


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to ``[-pi, pi)``."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def compass_deg_to_heading_rad(compass_deg: float) -> float:
    """Compass heading (deg from north, clockwise) to ENU math heading (rad from east, CCW)."""
    return wrap_pi(math.radians(90.0 - compass_deg))


def heading_rad_to_compass_deg(heading_rad: float) -> float:
    """ENU math heading (rad) to compass heading in ``[0, 360)`` degrees."""
    return (90.0 - math.degrees(heading_rad)) % 360.0


def polyline_length(waypoints_m: np.ndarray) -> float:
    """Length in metres of a polyline given as an ``(n, 2)`` array of ENU points."""
    pts = np.asarray(waypoints_m, dtype=float)
    if len(pts) < 2:
        return 0.0
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def truncate_at_circle(
    waypoints_m: np.ndarray, center_m: np.ndarray, radius_m: float
) -> np.ndarray:
    """Cut a polyline where it first enters a circle.

    Used to end every path on a target's radar-detection boundary: the paper's vehicles must
    arrive *on that boundary* together, so lengths and times are measured to it.

    Parameters
    ----------
    waypoints_m : (n, 2) array
        ENU polyline, usually ending at the circle's centre.
    center_m : (2,) array
        Circle centre (the target).
    radius_m : float
        Circle radius; ``0`` returns the polyline unchanged.

    Returns
    -------
    (m, 2) array
        The polyline up to and including its first point on the circle. If the polyline starts
        inside the circle, the first point alone is returned (the vehicle is already there).
        If it never reaches the circle, it is returned unchanged.
    """
    pts = np.asarray(waypoints_m, dtype=float)
    c = np.asarray(center_m, dtype=float)
    if radius_m <= 0.0 or len(pts) == 0:
        return pts.copy()
    if np.hypot(*(pts[0] - c)) <= radius_m:
        return pts[:1].copy()
    ce, cn = float(c[0]), float(c[1])
    r2 = float(radius_m) * float(radius_m)
    xy = pts.tolist()  # a few legs: plain floats beat numpy's per-call overhead
    for i in range(len(xy) - 1):
        (ae, an), (be, bn) = xy[i], xy[i + 1]
        de, dn = be - ae, bn - an
        fe, fn = ae - ce, an - cn
        qa = de * de + dn * dn
        if qa == 0.0:
            continue
        qb = 2.0 * (fe * de + fn * dn)
        disc = qb * qb - 4.0 * qa * (fe * fe + fn * fn - r2)
        if disc < 0.0:
            continue
        s = (-qb - math.sqrt(disc)) / (2.0 * qa)
        if 0.0 <= s <= 1.0:
            return np.vstack([pts[: i + 1], [ae + s * de, an + s * dn]])
    return pts.copy()


def truncate_all_at_circle(
    polylines: Sequence[np.ndarray], center_m: np.ndarray, radius_m: float
) -> list[np.ndarray]:
    """:func:`truncate_at_circle` of every polyline, their legs intersected at once.

    The same arrays, bit for bit, as ``[truncate_at_circle(w, center_m, radius_m) for w in
    polylines]`` (the same operations in the same order, elementwise); one pass over the
    legs of all polylines instead of one per polyline (a target's 15 to 60 candidates).
    """
    c = np.asarray(center_m, dtype=float).reshape(2)
    n = len(polylines)
    return truncate_all_at_circles(polylines, np.tile(c, (n, 1)), np.full(n, float(radius_m)))


def truncate_all_at_circles(
    polylines: Sequence[np.ndarray], centers_m: np.ndarray, radii_m: np.ndarray
) -> list[np.ndarray]:
    """:func:`truncate_at_circle` of polyline ``i`` at circle ``i`` (``centers_m`` ``(n, 2)``,
    ``radii_m`` ``(n,)``), every leg intersected at once: a table's 30 targets in one pass.

    Bit for bit ``[truncate_at_circle(w, c, r) for w, c, r in zip(polylines, centers_m,
    radii_m)]`` (the same operations in the same order, elementwise).
    """
    pts = [np.asarray(w, dtype=float) for w in polylines]
    centers = np.asarray(centers_m, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii_m, dtype=float).reshape(-1)
    out: list[np.ndarray | None] = [None] * len(pts)
    legs: list[int] = []  # polylines that start outside their circle and have legs
    some = [i for i, w in enumerate(pts) if len(w) and radii[i] > 0.0]
    for i, w in enumerate(pts):
        if not (len(w) and radii[i] > 0.0):
            out[i] = w.copy()
    first_pts = np.array([pts[i][0] for i in some]).reshape(-1, 2) - centers[some]
    starts_in = (np.hypot(first_pts[:, 0], first_pts[:, 1]) <= radii[some]).tolist()
    for i, start_in in zip(some, starts_in, strict=True):
        w = pts[i]
        if start_in:
            out[i] = w[:1].copy()
        elif len(w) == 1:
            out[i] = w.copy()
        else:
            legs.append(i)
    if legs:
        allp = np.vstack([pts[i] for i in legs])
        sizes = [len(pts[i]) for i in legs]
        ends = np.cumsum(sizes)
        a, b = allp[:-1], allp[1:]
        inside = np.ones(len(a), dtype=bool)  # pairs of points of one polyline
        inside[ends[:-1] - 1] = False
        circle = np.repeat(legs, sizes)[:-1]  # each leg's polyline, so its circle
        ce, cn = centers[circle, 0], centers[circle, 1]
        r = radii[circle]
        r2 = r * r
        de, dn = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        fe, fn = a[:, 0] - ce, a[:, 1] - cn
        qa = de * de + dn * dn
        qb = 2.0 * (fe * de + fn * dn)
        disc = qb * qb - 4.0 * qa * (fe * fe + fn * fn - r2)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = (-qb - np.sqrt(disc)) / (2.0 * qa)
        hit = np.flatnonzero(inside & (qa != 0.0) & (disc >= 0.0) & (s >= 0.0) & (s <= 1.0))
        owner = np.searchsorted(ends - 1, hit, side="right")  # polyline of each hit leg
        first = np.ones(len(hit), dtype=bool)
        first[1:] = owner[1:] != owner[:-1]
        hit, owner = hit[first], owner[first]
        cut_e = (a[hit, 0] + s[hit] * de[hit]).tolist()
        cut_n = (a[hit, 1] + s[hit] * dn[hit]).tolist()
        starts = [0, *ends[:-1].tolist()]
        for i in legs:
            out[i] = pts[i].copy()
        for g, k, pe, pn in zip(hit.tolist(), owner.tolist(), cut_e, cut_n, strict=True):
            keep = g - starts[k] + 1
            w = np.empty((keep + 1, 2))
            w[:keep] = pts[legs[k]][:keep]
            w[keep] = (pe, pn)
            out[legs[k]] = w
    assert all(w is not None for w in out)
    return [w for w in out if w is not None]


def point_polyline_distance(point_m: np.ndarray, waypoints_m: np.ndarray) -> float:
    """Shortest distance in metres from a point to a polyline (vectorised over segments)."""
    p = np.asarray(point_m, dtype=float)
    pts = np.asarray(waypoints_m, dtype=float)
    if len(pts) == 1:
        return float(np.hypot(*(p - pts[0])))
    a, b = pts[:-1], pts[1:]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    s = np.clip(np.einsum("ij,ij->i", p - a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    closest = a + s[:, None] * d
    return float(np.hypot(*(closest - p).T).min())


def polyline_clearance(waypoints_m: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``P`` points to a polyline: ``(P,)``, vectorised.

    ``waypoints_m`` is ``(n, 2)``; ``points_m`` is ``(P, 2)`` (``(0, 2)`` gives ``(0,)``).
    """
    pts = np.asarray(waypoints_m, dtype=float).reshape(-1, 2)
    q = np.asarray(points_m, dtype=float).reshape(-1, 2)
    if len(pts) == 1:
        return np.hypot(*(q - pts[0]).T)
    a, d = pts[:-1], np.diff(pts, axis=0)  # (S, 2)
    dd = np.einsum("ij,ij->i", d, d)
    rel = q[:, None, :] - a[None, :, :]  # (P, S, 2)
    s = np.clip(np.einsum("psk,sk->ps", rel, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    gap = rel - s[..., None] * d[None, :, :]
    return np.sqrt(np.einsum("psk,psk->ps", gap, gap).min(axis=1))


def run_clearance_m(
    origin_m: Sequence[float],
    compass_deg: float | np.ndarray,
    run_m: float,
    centers_m: np.ndarray,
    radii_m: np.ndarray,
) -> np.ndarray:
    """How far a straight run stays outside circles: ``(H, N)`` metres (< 0: it enters).

    The run goes ``run_m`` from ``origin_m`` on each compass heading of ``compass_deg`` (a
    scalar or ``(H,)``); entry ``[h, i]`` is the distance from circle ``i``'s centre to run
    ``h`` minus its radius ``radii_m[i]``.
    """
    h = np.radians(np.atleast_1d(np.asarray(compass_deg, dtype=float)))
    o = np.asarray(origin_m, dtype=float).reshape(2)
    ends = o + run_m * np.column_stack([np.sin(h), np.cos(h)])  # (H, 2) east, north
    c = np.asarray(centers_m, dtype=float).reshape(-1, 2)
    gaps = [polyline_clearance(np.stack([o, end]), c) for end in ends]
    return np.array(gaps).reshape(len(ends), len(c)) - np.asarray(radii_m, dtype=float)


def clear_heading_deg(
    origin_m: Sequence[float],
    compass_deg: float,
    run_m: float,
    centers_m: np.ndarray,
    radii_m: np.ndarray,
    step_deg: float = 5.0,
) -> float | None:
    """The compass heading nearest ``compass_deg`` whose straight run of ``run_m`` from
    ``origin_m`` stays outside every circle (a take-off run clear of every keep-out).

    ``compass_deg`` itself when its run is clear; otherwise the clear heading ``compass_deg
    +- j * step_deg`` with the smallest ``j`` (clockwise first on a tie), in ``[0, 360)``;
    None when no heading is clear (the origin inside a circle).
    """
    offsets = np.arange(1, int(180.0 / step_deg) + 1) * step_deg
    cand = np.concatenate([[0.0], np.column_stack([offsets, -offsets]).ravel()])
    heads = (compass_deg + cand) % 360.0
    if len(np.asarray(radii_m).reshape(-1)) == 0:
        return float(compass_deg % 360.0)
    ok = np.all(run_clearance_m(origin_m, heads, run_m, centers_m, radii_m) > 0.0, axis=1)
    return float(heads[np.argmax(ok)]) if ok.any() else None


def enu_to_geodetic(
    east_m: float, north_m: float, up_m: float, home: tuple[float, float, float]
) -> tuple[float, float, float]:
    """ENU metres from ``home = (lat_deg, lon_deg, alt_m)`` to ``(lat_deg, lon_deg, alt_m)``."""
    lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, *home)
    return float(lat), float(lon), float(alt)


def geodetic_to_enu(
    lat_deg: float, lon_deg: float, alt_m: float, home: tuple[float, float, float]
) -> tuple[float, float, float]:
    """``(lat_deg, lon_deg, alt_m)`` to ENU metres ``(east, north, up)`` from ``home``."""
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, *home)
    return float(e), float(n), float(u)


def circle_entry_time(
    t0_s: float,
    p0_m: tuple[float, float],
    v0_mps: tuple[float, float],
    t1_s: float,
    p1_m: tuple[float, float],
    v1_mps: tuple[float, float],
    centre_m: tuple[float, float],
    radius_m: float,
) -> float:
    """When a vehicle sampled outside a circle at ``t0_s`` and inside at ``t1_s`` entered it.

    The path between the two samples is the cubic Hermite curve through both positions with
    both velocities (ENU metres, m/s), so the crossing stays exact for a straight, constant
    speed flight however far apart the samples are, and within milliseconds on a turn at a
    few samples per second; the entry is found by bisection on that curve.

    Parameters
    ----------
    t0_s, p0_m, v0_mps : float, (2,), (2,)
        The sample before the crossing (outside the circle or on it).
    t1_s, p1_m, v1_mps : float, (2,), (2,)
        The sample after it (inside or on it); ``t1_s >= t0_s``.
    centre_m, radius_m : (2,), float
        The circle.

    Returns
    -------
    float
        The entry time in ``[t0_s, t1_s]`` (``t1_s`` when the first sample is inside).

    Examples
    --------
    >>> circle_entry_time(0.0, (-300.0, 0.0), (100.0, 0.0), 2.0, (-100.0, 0.0), (100.0, 0.0),
    ...                   (0.0, 0.0), 150.0)
    1.5
    """
    h = t1_s - t0_s
    cx, cy = centre_m
    r2 = radius_m * radius_m

    def outside(tau: float) -> bool:
        a, b = tau * tau * (2.0 * tau - 3.0) + 1.0, tau * (tau - 1.0) ** 2 * h
        c, d = tau * tau * (3.0 - 2.0 * tau), tau * tau * (tau - 1.0) * h
        x = a * p0_m[0] + b * v0_mps[0] + c * p1_m[0] + d * v1_mps[0] - cx
        y = a * p0_m[1] + b * v0_mps[1] + c * p1_m[1] + d * v1_mps[1] - cy
        return x * x + y * y > r2

    if not outside(0.0) or h <= 0.0:
        return t1_s
    lo, hi = 0.0, 1.0
    for _ in range(60):  # 2^-60 of the interval: exact in double precision
        mid = 0.5 * (lo + hi)
        if outside(mid):
            lo = mid
        else:
            hi = mid
    return t0_s + hi * h
