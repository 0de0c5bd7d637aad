"""The vehicle's reference over mission time: what the trajectory generator commands now.

A :class:`Reference` is a schedule of motion pieces, each valid from its start time until the
next one starts: a straight leg (before the first plan, or after a trajectory ends), a TG
trajectory (companion.trajectory, sampled at ``t - t_start``), or a hold orbit (no target left,
or nothing reachable). Replanning appends a piece that starts where the reference will be at
the new epoch's start, so the commanded state never jumps (continuous position and heading).

Pure: no I/O, no clock reads; the caller passes mission time ``t_s``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Protocol

from companion.trajectory import Setpoint

__all__ = ["Orbit", "Piece", "Reference", "Straight"]


class Piece(Protocol):
    """Anything that gives a setpoint ``dt_s`` seconds after it starts."""

    @property
    def duration_s(self) -> float: ...

    def sample(self, t_s: float) -> Setpoint: ...


@dataclass(frozen=True)
class Straight:
    """Constant heading and speed from a point (ENU metres, ENU heading in radians)."""

    east_m: float
    north_m: float
    heading_rad: float
    speed_mps: float
    duration_s: float = math.inf

    def sample(self, t_s: float) -> Setpoint:
        d = self.speed_mps * t_s
        return Setpoint(
            t_s=t_s,
            east_m=self.east_m + d * math.cos(self.heading_rad),
            north_m=self.north_m + d * math.sin(self.heading_rad),
            heading_rad=self.heading_rad,
            speed_mps=self.speed_mps,
            turn_rate_rad_s=0.0,
        )


@dataclass(frozen=True)
class Orbit:
    """A hold circle entered tangentially from a state: turn rate ``+-turn_rate_rad_s``."""

    east_m: float
    north_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_rad_s: float  # signed: > 0 counter-clockwise (left turn)
    duration_s: float = math.inf

    def sample(self, t_s: float) -> Setpoint:
        w = self.turn_rate_rad_s
        r = self.speed_mps / w
        psi = self.heading_rad + w * t_s
        # Centre is r to the left of the entry heading (right when w < 0, as r < 0 then).
        ce = self.east_m - r * math.sin(self.heading_rad)
        cn = self.north_m + r * math.cos(self.heading_rad)
        return Setpoint(
            t_s=t_s,
            east_m=ce + r * math.sin(psi),
            north_m=cn - r * math.cos(psi),
            heading_rad=math.atan2(math.sin(psi), math.cos(psi)),
            speed_mps=self.speed_mps,
            turn_rate_rad_s=w,
        )


class Reference:
    """A schedule of pieces over mission time.

    Examples
    --------
    >>> ref = Reference(0.0, Straight(0.0, 0.0, 0.0, 100.0))
    >>> round(ref.at(2.0).east_m, 6)
    200.0
    """

    def __init__(self, t_start_s: float, piece: Piece) -> None:
        self._starts: list[float] = [t_start_s]
        self._pieces: list[Piece] = [piece]

    def switch(self, t_start_s: float, piece: Piece) -> None:
        """Fly ``piece`` from ``t_start_s`` on; later pieces already scheduled are dropped."""
        i = bisect.bisect_left(self._starts, t_start_s)
        del self._starts[i:], self._pieces[i:]
        self._starts.append(t_start_s)
        self._pieces.append(piece)

    def piece_at(self, t_s: float) -> tuple[float, Piece]:
        i = max(0, bisect.bisect_right(self._starts, t_s) - 1)
        return self._starts[i], self._pieces[i]

    def at(self, t_s: float) -> Setpoint:
        """The commanded state at mission time ``t_s`` (past a piece's end: straight on)."""
        t0, piece = self.piece_at(t_s)
        dt = t_s - t0
        if dt <= piece.duration_s:
            sp = piece.sample(max(dt, 0.0))
        else:
            end = piece.sample(piece.duration_s)
            sp = Straight(end.east_m, end.north_m, end.heading_rad, end.speed_mps).sample(
                dt - piece.duration_s
            )
        return Setpoint(
            t_s=t_s,
            east_m=sp.east_m,
            north_m=sp.north_m,
            heading_rad=sp.heading_rad,
            speed_mps=sp.speed_mps,
            turn_rate_rad_s=sp.turn_rate_rad_s,
        )
