"""Simulated pop-up threat sensor (the paper's Sec. IV pop-ups).

A pop-up threat is unknown until a vehicle comes within its ``detect_radius_m``. In the SITL
world the sensor is fed by the vehicle's own telemetry (its position at time ``t_s``); in the
field the same reports arrive from any source on ``coop/<mission>/threats/**``. Pure: positions
in, detections out; each pop-up is reported once.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["Detection", "PopupSensor"]


@dataclass(frozen=True)
class Detection:
    threat_id: str
    position_m: tuple[float, float]
    lethal_radius_m: float
    t_s: float
    range_m: float


class PopupSensor:
    """Detects each pop-up once, when the vehicle first comes within its detection radius.

    Parameters
    ----------
    popups : iterable of (threat_id, (east_m, north_m), detect_radius_m, lethal_radius_m)
    """

    def __init__(self, popups: Iterable[tuple[str, tuple[float, float], float, float]]) -> None:
        self._pending = {pid: (pos, det, leth) for pid, pos, det, leth in popups}

    def update(self, t_s: float, east_m: float, north_m: float) -> list[Detection]:
        """Detections made at this position (empty almost always)."""
        found = []
        for pid, ((e, n), detect_m, lethal_m) in sorted(self._pending.items()):
            r = math.hypot(e - east_m, n - north_m)
            if r <= detect_m:
                found.append(Detection(pid, (e, n), lethal_m, t_s, r))
        for d in found:
            del self._pending[d.threat_id]
        return found

    def forget(self, threat_id: str) -> None:
        """Drop a pop-up already reported by someone else."""
        self._pending.pop(threat_id, None)

    @property
    def pending(self) -> list[str]:
        return sorted(self._pending)
