"""The flight modes several flavours share: hold, loiter, return home, take-off.

Contract
--------
Each class is a :class:`~sim.autopilot.base.Mode` (``enter``, ``update``, ``after_step``,
...); a flavour maps its mode numbers onto them (ArduPlane's LOITER, CIRCLE and AUTO and
PX4's AUTO.LOITER are all :class:`Loiter`).  Commands are ENU: airspeed (m/s), turn rate
(rad/s, counter-clockwise positive), altitude above home (m).
"""

from __future__ import annotations

__all__ = ["Hold", "Loiter", "ReturnHome", "Takeoff"]

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.autopilot.base import Command, Mode
from sim.control import course_control, orbit_control

if TYPE_CHECKING:
    from sim.autopilot.core import Autopilot

M = mavlink


class Hold(Mode):
    """Pilot-flown modes (MANUAL, STABILIZE, POSCTL, ...): hold the course of entry."""

    autonomous = False

    def __init__(self, custom_mode: int, name: str) -> None:
        super().__init__(custom_mode, name)
        self.course_rad = 0.0

    def enter(self, ap: Autopilot, t_s: float) -> None:
        self.course_rad = ap.state.heading_rad

    def update(self, ap: Autopilot, t_s: float, dt_s: float) -> Command:
        turn = course_control(ap.state, self.course_rad, ap.params)
        return ap.speed_cmd_mps, turn, ap.target_up_m


class Loiter(Mode):
    """Circle a centre (the position of entry unless set) at the loiter radius."""

    def __init__(self, custom_mode: int, name: str) -> None:
        super().__init__(custom_mode, name)
        self.center_m = (0.0, 0.0)
        self.ccw = False

    def enter(self, ap: Autopilot, t_s: float) -> None:
        self.center_m = (ap.state.east_m, ap.state.north_m)
        self.ccw = False

    def update(self, ap: Autopilot, t_s: float, dt_s: float) -> Command:
        e, n = self.center_m
        turn = orbit_control(
            ap.state, e, n, ap.loiter_radius_m(), ap.params, clockwise=not self.ccw
        )
        return ap.speed_cmd_mps, turn, ap.target_up_m


class ReturnHome(Mode):
    """RTL: fly home and circle it at the loiter radius."""

    def update(self, ap: Autopilot, t_s: float, dt_s: float) -> Command:
        turn = orbit_control(ap.state, 0.0, 0.0, ap.loiter_radius_m(), ap.params)
        return ap.speed_cmd_mps, turn, ap.target_up_m


class Takeoff(Mode):
    """Roll, climb on the course of entry at full speed to the take-off altitude, circle.

    The take-off altitude is the flavour's parameter :attr:`Flavour.takeoff_alt_param`,
    read on entry.  Subclasses say what happens once it is reached (:meth:`completed`).
    """

    launches = True

    def __init__(self, custom_mode: int, name: str) -> None:
        super().__init__(custom_mode, name)
        self.alt_m = 0.0
        self.done = False
        self.course_rad = 0.0
        self.center_m = (0.0, 0.0)

    def enter(self, ap: Autopilot, t_s: float) -> None:
        st = ap.state
        self.alt_m = float(ap.params_table.get(ap.flavour.takeoff_alt_param, self.alt_m))
        ap.target_up_m = self.alt_m
        self.done = not ap.on_ground and st.up_m >= self.alt_m - 1.0
        self.course_rad = st.heading_rad
        self.center_m = (st.east_m, st.north_m)

    def update(self, ap: Autopilot, t_s: float, dt_s: float) -> Command:
        st, p = ap.state, ap.params
        if not self.done:
            return p.speed_max_mps, course_control(st, self.course_rad, p), self.alt_m
        e, n = self.center_m
        return ap.speed_cmd_mps, orbit_control(st, e, n, ap.loiter_radius_m(), p), self.alt_m

    def after_step(self, ap: Autopilot, t_s: float) -> None:
        st = ap.state
        if self.done or st.up_m < self.alt_m - 1.0:
            return
        self.done = True
        ap.statustext(M.MAV_SEVERITY_INFO, "Takeoff complete")
        self.center_m = (st.east_m, st.north_m)
        self.completed(ap)

    def completed(self, ap: Autopilot) -> None:
        """The take-off altitude was reached (default: circle here, in this mode)."""

    def disarmed(self, ap: Autopilot) -> None:
        self.done = False
