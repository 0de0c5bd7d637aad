"""Trajectory primitives: straight lines and constant-rate arcs of the unicycle (eq. 8).

Contract
--------
A :class:`Primitive` is one piece of a trajectory flown at the constant speed ``V`` of its
trajectory: its start arc length ``s0_m``, its ``length_m``, its start state
(``east_m``, ``north_m``, ``heading_rad``; ENU, heading in the math convention, not wrapped so
that headings stay continuous along a trajectory) and its signed ``turn_rate_rad_s``
(``u1`` of eq. (8): 0 on a straight, +c left / counter-clockwise, -c right).

Closed forms (``tau`` seconds into the primitive, ``w = u1``, ``h = h0 + w tau``)::

    straight: east = e0 + V tau cos h0,             north = n0 + V tau sin h0
    arc:      east = e0 + V/w (sin h - sin h0),     north = n0 - V/w (cos h - cos h0)

:func:`evaluate` samples many times at once (numpy); the real-time follower uses the same
formulas with the ``math`` module on precomputed tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Primitive",
    "TrackShape",
    "clearance",
    "clearance_arrays",
    "end_state",
    "evaluate",
    "make_primitive",
]


@dataclass(frozen=True, slots=True)
class Primitive:
    """A straight line (``turn_rate_rad_s == 0``) or a constant-rate arc.

    Attributes
    ----------
    s0_m : float
        Arc length along the trajectory at the start of the primitive, m.
    length_m : float
        Length, m (> 0).
    east_m, north_m : float
        Start position, ENU m.
    heading_rad : float
        Start heading, ENU math convention (0 = east, CCW positive), continuous (unwrapped).
    turn_rate_rad_s : float
        Signed turn rate u1, rad/s.
    speed_mps : float
        Speed V, m/s.
    source : str
        What the primitive belongs to: ``"loiter"``, ``"leg"``, ``"corner"``,
        ``"initial"`` (turn onto the first leg) or ``"bridge"`` (Dubins fallback).
    """

    s0_m: float
    length_m: float
    east_m: float
    north_m: float
    heading_rad: float
    turn_rate_rad_s: float
    speed_mps: float
    source: str

    @property
    def curvature_1pm(self) -> float:
        """Signed curvature u1 / V, 1/m."""
        return self.turn_rate_rad_s / self.speed_mps

    @property
    def end_s_m(self) -> float:
        """Arc length at the end of the primitive, m."""
        return self.s0_m + self.length_m


def _advance(
    e0: float, n0: float, h0: float, curvature: float, length: float
) -> tuple[float, float, float]:
    dh = curvature * length
    half = 0.5 * dh
    # Chord of the arc: length * sinc(dh/2) along the mean heading (exact, no cancellation).
    chord = length if abs(half) < 1e-12 else length * math.sin(half) / half
    mid = h0 + half
    return e0 + chord * math.cos(mid), n0 + chord * math.sin(mid), h0 + dh


def end_state(p: Primitive) -> tuple[float, float, float]:
    """State ``(east_m, north_m, heading_rad)`` at the end of ``p``."""
    return _advance(p.east_m, p.north_m, p.heading_rad, p.curvature_1pm, p.length_m)


def make_primitive(
    state: tuple[float, float, float],
    s0_m: float,
    length_m: float,
    turn_sign: int,
    speed_mps: float,
    turn_rate_rad_s: float,
    source: str,
) -> Primitive:
    """Primitive starting at ``state`` turning with ``turn_sign`` (+1, -1, 0) at rate c."""
    return Primitive(
        s0_m,
        length_m,
        state[0],
        state[1],
        state[2],
        float(turn_sign) * turn_rate_rad_s,
        speed_mps,
        source,
    )


def evaluate(
    prims: tuple[Primitive, ...], starts_m: NDArray[np.float64], s_m: NDArray[np.float64]
) -> dict[str, NDArray[np.float64]]:
    """Sample the primitives at the arc lengths ``s_m`` (vectorised).

    Parameters
    ----------
    prims : tuple of Primitive
        Contiguous primitives; ``starts_m`` their ``s0_m`` as an array.
    s_m : (k,) array
        Arc lengths, clipped to the trajectory.

    Returns
    -------
    dict
        ``east_m``, ``north_m``, ``heading_rad`` (continuous) and ``turn_rate_rad_s`` arrays.
    """
    idx = np.clip(np.searchsorted(starts_m, s_m, side="right") - 1, 0, len(prims) - 1)
    e0 = np.array([p.east_m for p in prims])[idx]
    n0 = np.array([p.north_m for p in prims])[idx]
    h0 = np.array([p.heading_rad for p in prims])[idx]
    k = np.array([p.curvature_1pm for p in prims])[idx]
    w = np.array([p.turn_rate_rad_s for p in prims])[idx]
    ds = np.clip(s_m - starts_m[idx], 0.0, np.array([p.length_m for p in prims])[idx])
    half = 0.5 * k * ds
    safe = np.where(np.abs(half) < 1e-12, 1.0, half)
    chord = np.where(np.abs(half) < 1e-12, ds, ds * np.sin(safe) / safe)
    mid = h0 + half
    return {
        "east_m": e0 + chord * np.cos(mid),
        "north_m": n0 + chord * np.sin(mid),
        "heading_rad": h0 + 2.0 * half,
        "turn_rate_rad_s": w,
    }


def clearance(prims: tuple[Primitive, ...], points_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Exact distance (m) from each of ``P`` points to the curve the primitives trace.

    Closed form per primitive (no sampling): a straight is a segment; an arc of radius ``r``
    about centre ``c`` is at ``| |q - c| - r |`` from a point ``q`` whose direction from ``c``
    lies within the arc's sweep, else at the distance of its nearer end.

    Parameters
    ----------
    prims : tuple of Primitive
        Contiguous primitives (at least one).
    points_m : (P, 2) array
        ENU metres.

    Returns
    -------
    (P,) array
        The smallest distance over every primitive.
    """
    starts = np.array([(p.east_m, p.north_m) for p in prims]).reshape(-1, 2)
    ends = np.array([end_state(p)[:2] for p in prims]).reshape(-1, 2)
    return clearance_arrays(
        starts,
        ends,
        np.array([p.heading_rad for p in prims]),
        np.array([p.curvature_1pm for p in prims]),
        np.array([p.length_m for p in prims]),
        points_m,
    )


def clearance_arrays(
    starts_m: NDArray[np.float64],
    ends_m: NDArray[np.float64],
    heading_rad: NDArray[np.float64],
    curvature_1pm: NDArray[np.float64],
    length_m: NDArray[np.float64],
    points_m: NDArray[np.float64],
) -> NDArray[np.float64]:
    """:func:`clearance` on the primitives' columns: start and end points ``(S, 2)``, start
    heading, signed curvature and length ``(S,)`` each."""
    return TrackShape.of(starts_m, ends_m, heading_rad, curvature_1pm, length_m).clearance(
        points_m
    )


@dataclass(frozen=True, eq=False)
class TrackShape:
    """What :func:`clearance` needs of a track's primitives, computed once per track: a
    trajectory asks for the distances of several sets of points (its keep-outs, its target's
    centre), and on tracks of a few dozen primitives the per-call numpy work is most of the
    cost (:func:`clearance_arrays` is one shape used once; ``Trajectory.clearance_m`` keeps
    its trajectory's)."""

    starts_m: NDArray[np.float64]  # (S, 2)
    ends_m: NDArray[np.float64]  # (S, 2)
    chord_m: NDArray[np.float64]  # (S, 2) end - start
    chord_sq_m2: NDArray[np.float64]  # (S,) |chord|^2, 1 where the chord is empty
    arc: NDArray[np.bool_]  # (S,) a turn (curvature != 0)
    centre_m: NDArray[np.float64]  # (S, 2) an arc's centre (a straight's start)
    radius_m: NDArray[np.float64]  # (S,) |radius| of an arc (0 on a straight)
    phi0_rad: NDArray[np.float64]  # (S,) direction of the arc's start from its centre
    turn: NDArray[np.float64]  # (S,) sign of the curvature
    sweep_rad: NDArray[np.float64]  # (S,) |curvature| * length

    @classmethod
    def of(
        cls,
        starts_m: NDArray[np.float64],
        ends_m: NDArray[np.float64],
        heading_rad: NDArray[np.float64],
        curvature_1pm: NDArray[np.float64],
        length_m: NDArray[np.float64],
    ) -> TrackShape:
        """From the primitives' columns (as :func:`clearance_arrays` takes them)."""
        a = np.asarray(starts_m, dtype=float).reshape(-1, 2)
        ends = np.asarray(ends_m, dtype=float).reshape(-1, 2)
        h0 = np.asarray(heading_rad, dtype=float)
        k = np.asarray(curvature_1pm, dtype=float)
        d = ends - a
        dd = np.einsum("ij,ij->i", d, d)
        arc = k != 0.0
        rs = np.where(arc, 1.0 / np.where(arc, k, 1.0), 0.0)  # signed radius
        centre = np.column_stack([a[:, 0] - rs * np.sin(h0), a[:, 1] + rs * np.cos(h0)])
        turn = np.sign(k)
        return cls(
            a, ends, d, np.where(dd > 0, dd, 1.0), arc, centre, np.abs(rs),
            h0 - turn * 0.5 * math.pi, turn, np.abs(k * np.asarray(length_m, dtype=float)),
        )

    def clearance(self, points_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Exact distance (m) from each of ``P`` points ``(P, 2)`` to the track: ``(P,)``."""
        q = np.asarray(points_m, dtype=float).reshape(-1, 2)
        a, d = self.starts_m, self.chord_m
        # Straights: segment distance (for arcs too, from the ends: used outside the sweep).
        rel = q[:, None, :] - a[None, :, :]
        s = np.clip(np.einsum("psk,sk->ps", rel, d) / self.chord_sq_m2, 0.0, 1.0)
        gap = rel - s[..., None] * d[None, :, :]
        seg = np.sqrt(np.einsum("psk,psk->ps", gap, gap))
        if not self.arc.any():
            return np.asarray(seg.min(axis=1), dtype=float)
        to_start = np.hypot(rel[..., 0], rel[..., 1])
        to_end = np.hypot(*(q[:, None, :] - self.ends_m[None, :, :]).transpose(2, 0, 1))
        rel_c = q[:, None, :] - self.centre_m[None, :, :]
        dist_c = np.hypot(rel_c[..., 0], rel_c[..., 1])
        psi = np.arctan2(rel_c[..., 1], rel_c[..., 0])
        # angle from the start direction, in the sense of travel, in [0, 2 pi)
        along = np.remainder(self.turn * (psi - self.phi0_rad), 2.0 * math.pi)
        inside = (along <= self.sweep_rad) | (self.sweep_rad >= 2.0 * math.pi)
        arc_d = np.where(inside, np.abs(dist_c - self.radius_m), np.minimum(to_start, to_end))
        out = np.where(self.arc[None, :], arc_d, seg)
        return np.asarray(out.min(axis=1), dtype=float)
