"""Simulated pop-up threat sensor (the paper's Sec. IV pop-ups).

A pop-up threat is unknown until a vehicle comes within its ``detect_radius_m``. The sensor
knows the mission's hidden pop-ups (the simulated world's truth) and is fed the vehicles'
positions; it runs beside the SITL (``companion sensor``, :mod:`companion.run.sensor`), never
inside a companion, which only hears the reports on ``coop/<mission>/threats/**``.

Pure: positions in, detections out; each pop-up is reported once, whoever finds it.

- :func:`segment_entry`: where a straight segment first enters a circle (fraction in [0, 1]).
- :meth:`PopupSensor.update_segment`: detections along the segment between two consecutive
  samples of a vehicle (time and vehicle position interpolated at the entry point), so what
  is detected, and when, does not depend on the sample rate (a vehicle that crosses a
  detection circle between two samples is still seen, at the time it entered).
- :meth:`PopupSensor.observe`: the same, per named vehicle, from its stream of samples (its
  first sample is a point test; a sample not later than the previous one is ignored).
- :meth:`PopupSensor.update`: a point test at one sample (no history).

Units: ENU metres from the mission home, mission seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["Detection", "PopupSensor", "segment_entry"]

Point = tuple[float, float]


@dataclass(frozen=True)
class Detection:
    """A pop-up found: its id, position (m), lethal radius (m), when (mission s), range (m).

    ``vehicle_m`` is where the detecting vehicle was at ``t_s`` (ENU m), ``observer`` its id
    (``None`` when the caller did not name it).
    """

    threat_id: str
    position_m: Point
    lethal_radius_m: float
    t_s: float
    range_m: float
    vehicle_m: Point | None = None
    observer: str | None = None


def segment_entry(p0: Point, p1: Point, centre: Point, radius_m: float) -> float | None:
    """Smallest fraction ``u`` in [0, 1] with ``|p0 + u (p1 - p0) - centre| <= radius_m``.

    0 when ``p0`` is already inside (or on) the circle; ``None`` when the closed segment
    stays outside it. A zero-length segment is a point test.

    Examples
    --------
    >>> segment_entry((-10.0, 0.0), (10.0, 0.0), (0.0, 0.0), 5.0)
    0.25
    >>> segment_entry((-10.0, 6.0), (10.0, 6.0), (0.0, 0.0), 5.0) is None
    True
    """
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    fx, fy = p0[0] - centre[0], p0[1] - centre[1]
    c = fx * fx + fy * fy - radius_m * radius_m
    if c <= 0.0:
        return 0.0
    a = dx * dx + dy * dy
    b = 2.0 * (fx * dx + fy * dy)
    disc = b * b - 4.0 * a * c
    if a == 0.0 or b >= 0.0 or disc < 0.0:  # a point outside, moving away, or missing
        return None
    # the nearer root, in the cancellation-free form (b < 0 here)
    u = 2.0 * c / (-b + math.sqrt(disc))
    return u if u <= 1.0 else None


class PopupSensor:
    """Detects each pop-up once, when a vehicle first comes within its detection radius.

    Parameters
    ----------
    popups : iterable of (threat_id, (east_m, north_m), detect_radius_m, lethal_radius_m)

    Notes
    -----
    With several vehicles, "first" is in the order the samples are given: a pop-up two
    vehicles enter within one sample period of each other is credited to the one whose
    segment was given first. Cost: O(pending pop-ups) per sample.
    """

    def __init__(self, popups: Iterable[tuple[str, Point, float, float]]) -> None:
        self._pending = {pid: (pos, det, leth) for pid, pos, det, leth in popups}
        self._last: dict[str, tuple[float, Point]] = {}

    def update(self, t_s: float, east_m: float, north_m: float) -> list[Detection]:
        """Detections made at this position (empty almost always)."""
        p = (float(east_m), float(north_m))
        return self.update_segment(t_s, p, t_s, p)

    def update_segment(
        self,
        t0_s: float,
        p0_m: Point,
        t1_s: float,
        p1_m: Point,
        observer: str | None = None,
    ) -> list[Detection]:
        """Detections along the segment ``p0_m`` (at ``t0_s``) -> ``p1_m`` (at ``t1_s``).

        Each at the first point where the segment enters the pop-up's detection circle, with
        its time interpolated linearly; sorted by time (then id).
        """
        found = []
        for pid, ((e, n), detect_m, lethal_m) in sorted(self._pending.items()):
            u = segment_entry(p0_m, p1_m, (e, n), detect_m)
            if u is None:
                continue
            at = (p0_m[0] + u * (p1_m[0] - p0_m[0]), p0_m[1] + u * (p1_m[1] - p0_m[1]))
            t = t0_s + u * (t1_s - t0_s)
            r = math.hypot(e - at[0], n - at[1])
            found.append(Detection(pid, (e, n), lethal_m, t, r, at, observer))
        for d in found:
            del self._pending[d.threat_id]
        return sorted(found, key=lambda d: (d.t_s, d.threat_id))

    def observe(self, observer: str, t_s: float, east_m: float, north_m: float) -> list[Detection]:
        """Feed one sample of vehicle ``observer``: detections since its previous sample.

        The first sample of a vehicle is a point test; a sample not later than the previous
        one (a duplicate, or out of order), or with a non-finite time or position, is ignored.
        """
        p = (float(east_m), float(north_m))
        if not all(math.isfinite(x) for x in (t_s, *p)):
            return []
        last = self._last.get(observer)
        if last is not None and not t_s > last[0]:
            return []
        self._last[observer] = (float(t_s), p)
        t0, p0 = last if last is not None else (float(t_s), p)
        return self.update_segment(t0, p0, float(t_s), p, observer)

    def forget(self, threat_id: str) -> None:
        """Drop a pop-up already reported by someone else."""
        self._pending.pop(threat_id, None)

    @property
    def pending(self) -> list[str]:
        return sorted(self._pending)
