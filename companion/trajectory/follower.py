"""Real-time interface of the trajectory generator: one setpoint per call, restartable.

Contract
--------
:class:`TrajectoryFollower` walks a :class:`~companion.trajectory.Trajectory` in time:
``step(dt_s)`` advances its clock and returns the next :class:`Setpoint`; ``at(t_s)`` jumps
to any time (bisection). Both evaluate the primitive's closed form with the ``math`` module on
precomputed lists (no numpy per call): the cost is a few trigonometric calls, so one core
serves hundreds of vehicles at 50 Hz. The follower holds no clock of its own: the caller
passes time (SITL speed-up aware).

Replanning: :meth:`TrajectoryFollower.replan` builds a new trajectory from the follower's
current setpoint (position as first waypoint, heading as ``initial_heading_rad``) and switches
to it, so the reference neither jumps in position nor in heading;
:meth:`TrajectoryFollower.restart` switches to a trajectory built elsewhere and checks that
continuity.
"""

from __future__ import annotations

import bisect
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from companion.trajectory.build import build_trajectory
from companion.trajectory.trajectory import Setpoint, Trajectory, sample_table

__all__ = ["TrajectoryFollower"]


class TrajectoryFollower:
    """Stateful setpoint source over a trajectory.

    Parameters
    ----------
    trajectory : Trajectory
        The trajectory to fly.
    t_s : float
        Initial time on it, s (default 0).

    Examples
    --------
    >>> from companion.trajectory import build_trajectory
    >>> tr = build_trajectory([[0, 0], [100, 0]], speed_mps=10.0, turn_rate_rad_s=0.2)
    >>> f = TrajectoryFollower(tr)
    >>> sp = f.step(2.0)
    >>> round(sp.east_m, 9), sp.t_s
    (20.0, 2.0)
    """

    __slots__ = ("_i", "_last", "_sp", "_t", "_tab", "_traj")

    def __init__(self, trajectory: Trajectory, *, t_s: float = 0.0) -> None:
        self._load(trajectory)
        self._sp = self.at(t_s)

    def _load(self, trajectory: Trajectory) -> None:
        self._traj = trajectory
        self._tab = trajectory.table
        self._last = len(self._tab.t0) - 1
        self._i = 0
        self._t = 0.0

    @property
    def trajectory(self) -> Trajectory:
        """The trajectory being flown."""
        return self._traj

    @property
    def t_s(self) -> float:
        """Current time on the trajectory, s."""
        return self._t

    @property
    def current(self) -> Setpoint:
        """The last setpoint returned."""
        return self._sp

    @property
    def finished(self) -> bool:
        """True once the time is past the trajectory's duration (now flying straight on)."""
        return self._t >= self._traj.duration_s

    def at(self, t_s: float) -> Setpoint:
        """Setpoint at time ``t_s`` (s from the trajectory's start); sets the clock there."""
        t0 = self._tab.t0
        t = self._traj.table_time(t_s) if t_s > 0.0 else 0.0
        i = self._i
        if not (t0[i] <= t and (i == self._last or t < t0[i + 1])):
            i = max(0, bisect.bisect_right(t0, t) - 1)
            self._i = i
        self._t = t_s
        sp = self._traj.at_speed(sample_table(self._tab, i, t), t_s)
        self._sp = sp if t_s >= 0.0 else sp._replace(t_s=t_s)
        return self._sp

    def step(self, dt_s: float) -> Setpoint:
        """Advance the clock by ``dt_s`` seconds and return the setpoint there."""
        t_s = self._t + dt_s
        if t_s < 0.0:
            return self.at(t_s)
        t = t_s if self._traj.ramp is None else self._traj.table_time(t_s)
        t0 = self._tab.t0
        i = self._i
        last = self._last
        while i < last and t >= t0[i + 1]:
            i += 1
        if t < t0[i]:
            i = max(0, bisect.bisect_right(t0, t) - 1)
        self._i = i
        self._t = t_s
        sp = sample_table(self._tab, i, t)
        self._sp = sp if self._traj.ramp is None else self._traj.at_speed(sp, t_s)
        return self._sp

    def restart(
        self,
        trajectory: Trajectory,
        *,
        t_s: float = 0.0,
        tolerance_m: float = 1e-6,
        tolerance_rad: float = 1e-9,
    ) -> Setpoint:
        """Switch to ``trajectory`` at its time ``t_s``, checking there is no jump.

        Raises
        ------
        ValueError
            If the new trajectory's setpoint at ``t_s`` is farther than ``tolerance_m`` from
            the current setpoint, or its heading differs by more than ``tolerance_rad``.
        """
        sp = trajectory.sample(t_s)
        old = self._sp
        jump = math.hypot(sp.east_m - old.east_m, sp.north_m - old.north_m)
        turn = abs(math.remainder(sp.heading_rad - old.heading_rad, 2.0 * math.pi))
        if jump > tolerance_m or turn > tolerance_rad:
            raise ValueError(f"restart would jump by {jump:.3g} m and {turn:.3g} rad")
        self._load(trajectory)
        return self.at(t_s)

    def replan(self, waypoints_m: ArrayLike, *, snap_m: float | None = None,
               **kwargs: Any) -> Trajectory:
        """Build a trajectory from the current setpoint through ``waypoints_m`` and switch.

        The current setpoint's position becomes the first waypoint: it replaces
        ``waypoints_m[0]`` when that is within ``snap_m`` of it (default half the turn radius:
        a path planned from the vehicle's measured position, a tracking error away), else it
        is prepended. The current heading is the new ``initial_heading_rad``; other keyword
        arguments go to :func:`~companion.trajectory.build_trajectory` (``speed_mps`` and
        ``turn_rate_rad_s`` are required there).

        Returns
        -------
        Trajectory
            The new trajectory, now being followed from its start.
        """
        sp = self._sp
        w = np.asarray(waypoints_m, dtype=float).reshape(-1, 2)
        here = np.array([[sp.east_m, sp.north_m]])
        if snap_m is None:
            snap_m = 0.5 * float(kwargs["speed_mps"]) / float(kwargs["turn_rate_rad_s"])
        if len(w) and math.hypot(*(w[0] - here[0])) <= snap_m:
            w = w[1:]
        traj = build_trajectory(np.vstack([here, w]), initial_heading_rad=sp.heading_rad,
                                **kwargs)
        self.restart(traj)
        return traj
