"""What a vehicle keeps of its flight for the report: events, track, epochs, teams.

Contract
--------
:class:`VehicleRecord` is appended to by the agent and read once, at the end, into the
per-vehicle report (schema in ``companion/run/report.py``). It holds no flight logic:

- ``events``: every event of the vehicle's life, ``{"t_s", "kind", "uav", ...}`` (mission
  time; ``nan`` before the clock is synchronised);
- the track: the flown telemetry every ``track_period_s`` of mission time and the
  reference at the same instants (what the flight proofs read: arrival, turn rate, tracking);
- ``epochs`` and ``teams``: one entry per epoch planned and per team flown;
- the link's cross-track samples, for the tracking summary.

"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Track", "VehicleRecord"]


@dataclass
class Track:
    t_s: list[float] = field(default_factory=list)
    east_m: list[float] = field(default_factory=list)
    north_m: list[float] = field(default_factory=list)
    heading_rad: list[float] = field(default_factory=list)
    ref_east_m: list[float] = field(default_factory=list)  # the reference at the same times
    ref_north_m: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, list[float]]:
        return {
            "t_s": self.t_s,
            "east_m": self.east_m,
            "north_m": self.north_m,
            "heading_rad": self.heading_rad,
            "ref_east_m": self.ref_east_m,
            "ref_north_m": self.ref_north_m,
        }


@dataclass
class VehicleRecord:
    uav: str
    track_period_s: float = 0.5
    events: list[dict[str, Any]] = field(default_factory=list)
    epochs: list[dict[str, Any]] = field(default_factory=list)
    teams: list[dict[str, Any]] = field(default_factory=list)
    track: Track = field(default_factory=Track)
    cross_track_m: list[float] = field(default_factory=list)
    max_cmd_turn_rate_rad_s: float = 0.0
    _last_track_t: float = -math.inf

    def event(self, kind: str, t_s: float, **fields: Any) -> dict[str, Any]:
        entry = {"t_s": float(t_s), "kind": kind, "uav": self.uav, **fields}
        self.events.append(entry)
        return entry

    def sample_due(self, t_s: float) -> bool:
        return t_s - self._last_track_t >= self.track_period_s

    def keep_next_sample(self) -> None:
        """The next sample is kept whatever its time (an arrival inside the circle)."""
        self._last_track_t = -math.inf

    def sample(
        self, t_s: float, east_m: float, north_m: float, heading_rad: float, ref: Any
    ) -> None:
        """One track sample: the flown state and the reference ``ref`` (or None) then."""
        tr = self.track
        tr.t_s.append(t_s)
        tr.east_m.append(east_m)
        tr.north_m.append(north_m)
        tr.heading_rad.append(heading_rad)
        if ref is not None:
            tr.ref_east_m.append(ref.east_m)
            tr.ref_north_m.append(ref.north_m)
        self._last_track_t = t_s

    def tracking(self) -> dict[str, float]:
        xte = self.cross_track_m
        return {
            "cross_track_max_m": max(xte, default=0.0),
            "cross_track_rms_m": float(np.sqrt(np.mean(np.square(xte)))) if xte else 0.0,
        }
