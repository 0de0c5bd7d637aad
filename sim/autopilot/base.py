"""What every flavour is built of: the flight-mode and flavour interfaces, MAV_RESULTs.

Contract
--------
A *flight mode* (:class:`Mode`) is one small object, as in ArduPlane's ``mode_*.cpp``;
the autopilot (:mod:`sim.autopilot.core`) only switches between them and calls

- ``refusal(ap, t_s) -> MAV_RESULT | None``: why the mode cannot be entered now (None: it can);
- ``enter(ap, t_s)``: set up on entry (the previous mode has exited);
- ``update(ap, t_s, dt_s) -> Command``: airspeed (m/s), ENU turn rate (rad/s) and altitude
  above home (m) commanded for one physics step in flight;
- ``after_step(ap, t_s)``: once the vehicle has moved (a take-off noticing its altitude);
- ``lost(ap, t_s) -> str | None``: a reason to fail safe now (a setpoint stream lost);
- ``disarmed(ap)``: the vehicle was disarmed while in the mode;
- ``exit(ap)``: clean up.

A mode owns the state only it uses (a loiter centre, a held course); what outlives modes
(the altitude target, the commanded speed) lives on the autopilot.

The modes several flavours share (hold, loiter, return home, take-off) are
:mod:`sim.autopilot.modes`.

A *flavour* (:class:`Flavour`) makes the common autopilot an ArduPlane, a PX4, ...: its mode
table and mode objects, HEARTBEAT identity and ``base_mode``, parameters, its own commands
and setpoint messages.  A new flavour is a new module with a subclass of :class:`Flavour`
and one line in :data:`sim.autopilot.flavours.FLAVOURS`.

Frames: ENU metres from home, ENU math heading (0 = east, counter-clockwise positive).
"""

from __future__ import annotations

__all__ = [
    "Command",
    "CommandHandler",
    "MessageHandler",
    "Mode",
    "Flavour",
    "finite",
    "compass_deg",
    "heading_from_compass_deg",
]

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.autopilot.params import ParamTable

if TYPE_CHECKING:
    from sim.autopilot.core import Autopilot

M = mavlink
ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMP_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED

#: (airspeed_mps, turn_rate_rad_s, up_m) commanded for one physics step
Command = tuple[float, float, float]
#: a MAV_CMD handler: (autopilot, message, params 1-7, frame or None for LONG, t_s) -> MAV_RESULT
CommandHandler = Callable[["Autopilot", Any, list[float], "int | None", float], int]
#: a message handler: (autopilot, message, t_s)
MessageHandler = Callable[["Autopilot", Any, float], None]


def finite(*xs: float) -> bool:
    """True when every value is finite (no NaN, no inf)."""
    return all(math.isfinite(x) for x in xs)


def compass_deg(heading_rad: float) -> float:
    """Compass degrees (0 = north, clockwise) of an ENU math heading."""
    return math.degrees(math.pi / 2.0 - heading_rad) % 360.0


def heading_from_compass_deg(deg: float) -> float:
    """ENU math heading (rad, wrapped to [-pi, pi]) of a compass bearing in degrees."""
    return math.remainder(math.pi / 2.0 - math.radians(deg), math.tau)


class Mode:
    """One flight mode; the defaults hold the current course at the commanded speed.

    Parameters
    ----------
    custom_mode : int
        HEARTBEAT custom_mode of the mode in its flavour.
    name : str
        The flavour's name of the mode (``mode_name()``).
    """

    #: the vehicle is flown by the autopilot (not a pilot): AUTO/GUIDED base_mode flags
    autonomous: ClassVar[bool] = True
    #: armed on the ground in this mode, the vehicle rolls and takes off
    launches: ClassVar[bool] = False
    #: the vehicle flies a companion's setpoint stream (PX4 OFFBOARD, ArduPlane GUIDED):
    #: what the SITL's companion pacing waits for (``SitlConfig.pace_max_wait_wall_s``)
    follows_companion: ClassVar[bool] = False

    def __init__(self, custom_mode: int, name: str) -> None:
        self.custom_mode = custom_mode
        self.name = name

    def refusal(self, ap: Autopilot, t_s: float) -> int | None:
        """MAV_RESULT refusing entry now, or None when the mode may be entered."""
        return None

    def enter(self, ap: Autopilot, t_s: float) -> None:
        """Set up on entry."""

    def update(self, ap: Autopilot, t_s: float, dt_s: float) -> Command:
        """Commands for one physics step in flight."""
        raise NotImplementedError

    def after_step(self, ap: Autopilot, t_s: float) -> None:
        """Called once the vehicle has moved by a step in flight."""

    def lost(self, ap: Autopilot, t_s: float) -> str | None:
        """A reason to fail safe at ``t_s`` (None: all well)."""
        return None

    def disarmed(self, ap: Autopilot) -> None:
        """The vehicle was disarmed while in this mode."""

    def exit(self, ap: Autopilot) -> None:
        """Clean up on leaving."""


class Flavour:
    """The interface a flavour implements; one instance per autopilot (it may hold state).

    Class attributes name the flavour's identity and its parameter names; the methods
    build its modes and parameters and handle what only it handles.
    """

    name: ClassVar[str] = ""
    #: HEARTBEAT autopilot (MAV_AUTOPILOT_*)
    mav_autopilot: ClassVar[int] = M.MAV_AUTOPILOT_GENERIC
    #: AUTOPILOT_VERSION flight_sw_version (major << 24 | minor << 16 | patch << 8 | type)
    flight_sw_version: ClassVar[int] = 0
    #: extra MAV_PROTOCOL_CAPABILITY_* bits of this flavour
    capabilities: ClassVar[int] = 0
    #: the result of a mode change to a mode the flavour does not have
    unknown_mode_result: ClassVar[int] = DENIED
    takeoff_alt_param: ClassVar[str] = ""
    loiter_radius_param: ClassVar[str] = ""
    cruise_speed_param: ClassVar[str] = ""
    #: mode names the common code switches to
    initial_mode: ClassVar[str] = ""
    loiter_mode: ClassVar[str] = ""
    rtl_mode: ClassVar[str] = ""

    def modes(self) -> dict[str, int]:
        """Mode name -> HEARTBEAT custom_mode."""
        raise NotImplementedError

    def make_mode(self, custom_mode: int) -> Mode | None:
        """A fresh mode object for ``custom_mode`` (None: no such mode)."""
        raise NotImplementedError

    def mode_named(self, name: str) -> Mode:
        """A fresh mode object by name (a name of :meth:`modes`)."""
        mode = self.make_mode(self.modes()[name])
        assert mode is not None
        return mode

    def custom_mode_of(self, main_mode: int, sub_mode: int) -> int:
        """custom_mode of MAV_CMD_DO_SET_MODE's param2 (main) and param3 (sub)."""
        return main_mode

    def base_mode(self, mode: Mode) -> int:
        """HEARTBEAT base_mode flags of ``mode`` (without SAFETY_ARMED)."""
        raise NotImplementedError

    def params(self, ap: Autopilot) -> ParamTable:
        """The parameter table at boot, from the vehicle and the options."""
        raise NotImplementedError

    def commands(self) -> dict[int, CommandHandler]:
        """MAV_CMD handlers of this flavour (they take precedence over the common ones)."""
        return {}

    def on_local_ned(self, ap: Autopilot, msg: Any, t_s: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (already counted); default: ignored."""
        ap.counters.setpoints_ignored += 1

    def on_global_int(self, ap: Autopilot, msg: Any, t_s: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (already counted); default: ignored."""
        ap.counters.setpoints_ignored += 1

    def on_attitude_target(self, ap: Autopilot, msg: Any, t_s: float) -> None:
        """SET_ATTITUDE_TARGET (already counted); default: ignored."""
        ap.counters.setpoints_ignored += 1

    def airborne_start(self, ap: Autopilot) -> None:
        """Hook once the vehicle was put in the air at boot (``options.airborne``)."""
