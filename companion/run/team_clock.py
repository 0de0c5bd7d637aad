"""How far apart the members' mission clocks are: one time base for a team's TOT.

Contract
--------
Every ``companion fly`` keeps its TOT on its own mission clock
(:class:`companion.link.clock.MissionClock`: its autopilot's Unix time, GPS time on a real
vehicle, plus ``--clock-offset-s``). A team's intercept is simultaneous only if those clocks
agree. Each fly's status file carries one reading ``{"host_s", "mission_s"}`` (host
monotonic seconds, the same clock for every process of a host, and its mission time at that
host instant), about once a second. :class:`ClockWatch` keeps those readings per member and
:func:`max_disagreement_s` compares the members at common host instants: at each reading of
one member, the others' clocks are interpolated linearly between their readings around it
(never extrapolated); the disagreement at that instant is the largest minus the smallest
reading, and the result is the largest over the run. Pure: no I/O, no clock of its own.
Interpolation assumes each clock ran at a steady rate between two readings; a bundled SITL
pacing on its companions (sim time held still for a moment) breaks that by up to the
hold times the speed-up, so its figure then resolves a few tenths of a second at best.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["ClockWatch", "max_disagreement_s"]


def max_disagreement_s(readings: Mapping[str, Sequence[tuple[float, float]]]) -> float | None:
    """Largest spread of the members' clocks at one host instant (module docstring).

    Parameters
    ----------
    readings
        ``{member: [(host_s, mission_s), ...]}``, each list in increasing ``host_s``.

    Returns
    -------
    float or None
        Seconds; None when no host instant is covered by two members' readings.
    """
    members = [sorted(r) for r in readings.values() if r]
    worst: float | None = None
    for i, own in enumerate(members):
        for host_s, mission_s in own:
            values = [mission_s]
            for j, other in enumerate(members):
                if j != i and (v := _interpolate(other, host_s)) is not None:
                    values.append(v)
            if len(values) >= 2:
                spread = max(values) - min(values)
                worst = spread if worst is None else max(worst, spread)
    return worst


def _interpolate(samples: Sequence[tuple[float, float]], host_s: float) -> float | None:
    k = bisect.bisect_left(samples, (host_s, -math.inf))
    if k < len(samples) and samples[k][0] == host_s:
        return samples[k][1]
    if k == 0 or k == len(samples):
        return None
    (h0, m0), (h1, m1) = samples[k - 1], samples[k]
    return m0 + (m1 - m0) * (host_s - h0) / (h1 - h0)


class ClockWatch:
    """The members' clock readings, taken from their status documents as they come."""

    def __init__(self) -> None:
        self.readings: dict[str, list[tuple[float, float]]] = {}

    def add(self, uav: str, status: Mapping[str, Any]) -> None:
        """Keep ``status["clock"]`` of ``uav`` if it is a new, finite reading."""
        clock = status.get("clock")
        if not isinstance(clock, Mapping):
            return
        try:
            host_s, mission_s = float(clock["host_s"]), float(clock["mission_s"])
        except (KeyError, TypeError, ValueError):
            return
        if not (math.isfinite(host_s) and math.isfinite(mission_s)):
            return
        got = self.readings.setdefault(uav, [])
        if not got or host_s > got[-1][0]:
            got.append((host_s, mission_s))

    def report(self, offsets_s: Mapping[str, float] | None, time_base: str) -> dict[str, Any]:
        """The report's ``clock`` section.

        ``max_disagreement_s`` (None when the members' readings never overlapped),
        ``readings`` per member, the ``offsets_s`` given to the flies and the ``time_base``.
        """
        return {
            "time_base": time_base,
            "max_disagreement_s": max_disagreement_s(self.readings),
            "readings": {uav: len(r) for uav, r in self.readings.items()},
            "offsets_s": dict(offsets_s) if offsets_s is not None else None,
        }
