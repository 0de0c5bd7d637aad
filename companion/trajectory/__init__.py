"""Trajectory generator (TG) of Beard et al. 2002, Sec. III-D: pure core, no I/O.

Contract
--------
``build_trajectory(waypoints_m, *, speed_mps, turn_rate_rad_s, initial_heading_rad=None,
loiter_turns=0, loiter_direction=+1, mode="matched", kappa=None, turn_radius_m=None,
initial_speed_mps=None, accel_mps2=None) -> Trajectory`` turns a
waypoint path (ENU metres) into straights and constant-rate arcs of the unicycle of eq. (8)
(ENU math heading: ``X' = V cos psi``, ``Y' = V sin psi``, ``psi' = u1``, ``|u1| <= c``,
``R = V / c``) whose length equals the path's (kappa solved per corner, Algorithms 1 and 2 and
the family between them); ``Trajectory.sample(t_s)`` / ``sample_array(dt_s)`` sample it
offline, ``TrajectoryFollower`` in real time (``step(dt_s)``, ``at(t_s)``, ``replan``).
"""

from companion.trajectory.build import BuildCache, build_trajectories, build_trajectory
from companion.trajectory.corner import CornerFamily, corner_family
from companion.trajectory.follower import TrajectoryFollower
from companion.trajectory.primitives import Primitive
from companion.trajectory.trajectory import CornerReport, Setpoint, SpeedRamp, Trajectory

__all__ = [
    "BuildCache",
    "CornerFamily",
    "CornerReport",
    "Primitive",
    "Setpoint",
    "SpeedRamp",
    "Trajectory",
    "TrajectoryFollower",
    "build_trajectories",
    "build_trajectory",
    "corner_family",
]
