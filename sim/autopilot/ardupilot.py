"""The ArduPlane flavour of the SITL's autopilot (ArduPlane 4.x as measured on its SITL).

Contract
--------
HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = ArduPlane mode number
(MANUAL 0, CIRCLE 1, STABILIZE 2, FBWA 5, FBWB 6, CRUISE 7, AUTO 10, RTL 11, LOITER 12,
TAKEOFF 13, GUIDED 15), base_mode as GCS_MAVLINK_Plane::base_mode(); boots in MANUAL.
A mode it does not have => FAILED.

- Take-off (:class:`Takeoff`): mode TAKEOFF, arm => roll, climb to ``TKOFF_ALT``, then
  circle there until the user selects GUIDED.  MAV_CMD_NAV_TAKEOFF is refused (FAILED) as
  on a non-VTOL ArduPlane.
- GUIDED (:class:`Guided`): the plane circles its guided waypoint (``WP_LOITER_RAD``);
  the lat/lon of SET_POSITION_TARGET_GLOBAL_INT are IGNORED (altitude only);
  SET_POSITION_TARGET_LOCAL_NED is ignored; MAV_CMD_DO_REPOSITION only as COMMAND_INT
  (COMMAND_LONG => UNSUPPORTED) moves the guided waypoint (fly there, then circle it);
  MAV_CMD_GUIDED_CHANGE_SPEED/ALTITUDE/HEADING (43000/43001/43002) only as COMMAND_INT,
  only in GUIDED (else FAILED), held until the next DO_REPOSITION.
- SITL safety feature (NOT ArduPlane behaviour: real position targets never time out):
  once guidance commands have flowed in GUIDED, a gap longer than ``SITL_GUID_TMO``
  (default ``guided_timeout_s``, 3 s sim time, 0 disables) switches to LOITER around
  the current position with a STATUSTEXT.
- MAV_CMD_DO_CHANGE_SPEED only in GUIDED-like modes (GUIDED, LOITER, CIRCLE, AUTO); it
  sets ``AIRSPEED_CRUISE``.

Parameters (PARAM protocol, REAL32): ``SYSID_THISMAV``, ``AIRSPEED_CRUISE`` /
``AIRSPEED_MIN`` / ``AIRSPEED_MAX`` (m/s, the vehicle's envelope), ``WP_LOITER_RAD`` (m),
``TKOFF_ALT`` (m), ``SITL_GUID_TMO`` (s).
"""

from __future__ import annotations

__all__ = ["ARDUPLANE_MODES", "ArduPlane", "Guided"]

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.autopilot.base import (
    ACCEPTED,
    DENIED,
    FAILED,
    UNSUPPORTED,
    Command,
    CommandHandler,
    Flavour,
    Mode,
    finite,
    heading_from_compass_deg,
)
from sim.autopilot.modes import Hold, Loiter, ReturnHome, Takeoff
from sim.autopilot.params import Param, ParamTable
from sim.control import course_control, orbit_control

if TYPE_CHECKING:
    from sim.autopilot.core import Autopilot

_M = mavlink

ARDUPLANE_MODES: dict[str, int] = {
    "MANUAL": 0,
    "CIRCLE": 1,
    "STABILIZE": 2,
    "FBWA": 5,
    "FBWB": 6,
    "CRUISE": 7,
    "AUTO": 10,
    "RTL": 11,
    "LOITER": 12,
    "TAKEOFF": 13,
    "GUIDED": 15,
}


class Guided(Mode):
    """GUIDED: circle the guided waypoint, or hold a commanded course and speed.

    Entered with the waypoint at the current position (as ArduPlane does).
    """

    def __init__(self, custom_mode: int, name: str) -> None:
        super().__init__(custom_mode, name)
        self.east_m = 0.0
        self.north_m = 0.0
        self.radius_m = 0.0
        self.ccw = False
        self.course_rad: float | None = None
        self.speed_mps: float | None = None
        self.stream_started = False
        self.last_cmd_t_s = -math.inf

    def enter(self, ap: Autopilot, t_s: float) -> None:
        self.east_m, self.north_m = ap.state.east_m, ap.state.north_m
        self.radius_m = ap.loiter_radius_m()

    def update(self, ap: Autopilot, t_s: float, dt_s: float) -> Command:
        st, p = ap.state, ap.params
        speed = self.speed_mps if self.speed_mps is not None else ap.speed_cmd_mps
        if self.course_rad is not None:
            return speed, course_control(st, self.course_rad, p), ap.target_up_m
        radius = self.radius_m or ap.loiter_radius_m()
        turn = orbit_control(st, self.east_m, self.north_m, radius, p, clockwise=not self.ccw)
        return speed, turn, ap.target_up_m

    def lost(self, ap: Autopilot, t_s: float) -> str | None:
        if not self.stream_started:
            return None
        limit = float(ap.params_table.get("SITL_GUID_TMO", 0.0))
        if limit > 0.0 and t_s - self.last_cmd_t_s > limit:
            return "SITL failsafe: guidance stream lost, LOITER"
        return None

    def received(self, t_s: float) -> None:
        """A guidance command came in at ``t_s`` (the SITL's stream timeout starts)."""
        self.stream_started = True
        self.last_cmd_t_s = t_s


_MODE_CLASSES: dict[str, type[Mode]] = {
    "MANUAL": Hold,
    "CIRCLE": Loiter,
    "STABILIZE": Hold,
    "FBWA": Hold,
    "FBWB": Hold,
    "CRUISE": Hold,
    "AUTO": Loiter,
    "RTL": ReturnHome,
    "LOITER": Loiter,
    "TAKEOFF": Takeoff,
    "GUIDED": Guided,
}
_NAMES = {v: k for k, v in ARDUPLANE_MODES.items()}


class ArduPlane(Flavour):
    """ArduPlane (see the module docstring)."""

    name = "ardupilot"
    mav_autopilot = _M.MAV_AUTOPILOT_ARDUPILOTMEGA
    flight_sw_version = 4 << 24 | 6 << 16 | 0 << 8 | 255
    unknown_mode_result = FAILED
    takeoff_alt_param = "TKOFF_ALT"
    loiter_radius_param = "WP_LOITER_RAD"
    cruise_speed_param = "AIRSPEED_CRUISE"
    initial_mode = "MANUAL"
    loiter_mode = "LOITER"
    rtl_mode = "RTL"

    def modes(self) -> dict[str, int]:
        return ARDUPLANE_MODES

    def make_mode(self, custom_mode: int) -> Mode | None:
        name = _NAMES.get(custom_mode)
        return None if name is None else _MODE_CLASSES[name](custom_mode, name)

    def base_mode(self, mode: Mode) -> int:
        flags = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode.name == "MANUAL":
            return flags | _M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if not mode.autonomous:
            return flags | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        return flags | _M.MAV_MODE_FLAG_GUIDED_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED

    def params(self, ap: Autopilot) -> ParamTable:
        p, o = ap.params, ap.options
        table = {
            "SYSID_THISMAV": Param(o.sysid),
            "AIRSPEED_CRUISE": Param(p.speed_cruise_mps),
            "AIRSPEED_MIN": Param(p.speed_min_mps),
            "AIRSPEED_MAX": Param(p.speed_max_mps),
            "WP_LOITER_RAD": Param(ap.auto_loiter_radius_m()),
            "TKOFF_ALT": Param(p.altitude_m),
            "SITL_GUID_TMO": Param(o.guided_timeout_s),
        }
        return ParamTable(table)

    def commands(self) -> dict[int, CommandHandler]:
        return {
            _M.MAV_CMD_NAV_TAKEOFF: _refuse_takeoff,
            _M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
            _M.MAV_CMD_GUIDED_CHANGE_SPEED: _cmd_guided_change,
            _M.MAV_CMD_GUIDED_CHANGE_ALTITUDE: _cmd_guided_change,
            _M.MAV_CMD_GUIDED_CHANGE_HEADING: _cmd_guided_change,
            _M.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        }

    def on_local_ned(self, ap: Autopilot, msg: Any, t_s: float) -> None:
        ap.counters.setpoints_ignored += 1  # ArduPlane does not handle LOCAL_NED

    def on_global_int(self, ap: Autopilot, msg: Any, t_s: float) -> None:
        up = None
        if not msg.type_mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            up = ap.alt_to_up(msg.alt, msg.coordinate_frame)
            if up is None:
                ap.counters.setpoints_malformed += 1
                return
        # ArduPlane GUIDED: latitude/longitude are IGNORED, only the altitude is used
        if not isinstance(ap.mode, Guided):
            ap.counters.setpoints_ignored += 1
            return
        if up is not None:
            ap.target_up_m = up
        ap.mode.received(t_s)


# ---------------------------------------------------------------------- commands
def _refuse_takeoff(ap: Autopilot, msg: Any, p: list[float], frame: int | None,
                    t_s: float) -> int:  # fmt: skip
    return FAILED  # ArduPlane (not VTOL): take off with mode TAKEOFF instead


def _cmd_reposition(ap: Autopilot, msg: Any, p: list[float], frame: int | None,
                    t_s: float) -> int:  # fmt: skip
    if frame is None:
        return UNSUPPORTED  # ArduPlane: DO_REPOSITION only as COMMAND_INT
    got = ap.global_to_enu(p[4], p[5], p[6], frame, command_long=False)
    if got is None:
        return DENIED
    east, north, up = got
    flags = int(p[1]) if math.isfinite(p[1]) else 0
    if not (flags & _M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE or isinstance(ap.mode, Guided)):
        return FAILED
    if not isinstance(ap.mode, Guided):
        ap.switch(ap.flavour.mode_named("GUIDED"), t_s)
    g = ap.mode
    assert isinstance(g, Guided)
    g.east_m, g.north_m = east, north
    g.radius_m = p[2] if math.isfinite(p[2]) and p[2] > 0 else ap.loiter_radius_m()
    g.ccw = math.isfinite(p[3]) and p[3] != 0.0
    g.course_rad = None
    g.speed_mps = None
    g.received(t_s)
    if up is not None:
        ap.target_up_m = up
    return ACCEPTED


def _cmd_guided_change(ap: Autopilot, msg: Any, p: list[float], frame: int | None,
                       t_s: float) -> int:  # fmt: skip
    if frame is None:
        return UNSUPPORTED  # COMMAND_INT only
    g = ap.mode
    if not isinstance(g, Guided):
        return FAILED
    cmd = msg.command
    if cmd == _M.MAV_CMD_GUIDED_CHANGE_SPEED:
        result = _change_speed(ap, g, p)
    elif cmd == _M.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
        result = _change_altitude(ap, p, frame)
    else:
        result = _change_heading(g, p)
    if result == ACCEPTED:
        g.received(t_s)
    return result


def _change_speed(ap: Autopilot, g: Guided, p: list[float]) -> int:
    if int(p[0]) != _M.SPEED_TYPE_AIRSPEED if math.isfinite(p[0]) else True:
        return DENIED
    lo, hi = ap.params.speed_min_mps, ap.params.speed_max_mps
    if not math.isfinite(p[1]) or not lo <= p[1] <= hi:
        return FAILED
    g.speed_mps = p[1]
    return ACCEPTED


def _change_altitude(ap: Autopilot, p: list[float], frame: int) -> int:
    z = p[6]
    if not math.isfinite(z) or z in (-1.0, 0.0):
        return DENIED
    if frame in (_M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
        ap.target_up_m = z
    elif frame in (_M.MAV_FRAME_GLOBAL_INT, _M.MAV_FRAME_GLOBAL):
        ap.target_up_m = z - ap.options.home_alt_m
    else:
        return DENIED
    return ACCEPTED


def _change_heading(g: Guided, p: list[float]) -> int:
    if not finite(p[0], p[1]) or not 0.0 <= p[1] < 360.0:
        return DENIED
    kind = int(p[0])
    if kind == _M.HEADING_TYPE_DEFAULT:
        g.course_rad = None
    elif kind in (_M.HEADING_TYPE_COURSE_OVER_GROUND, _M.HEADING_TYPE_HEADING):
        g.course_rad = heading_from_compass_deg(p[1])
    else:
        return DENIED
    return ACCEPTED


def _cmd_change_speed(ap: Autopilot, msg: Any, p: list[float], frame: int | None,
                      t_s: float) -> int:  # fmt: skip
    if not isinstance(ap.mode, (Guided, Loiter)):
        return FAILED  # ArduPlane: only in GUIDED-like modes and AUTO
    speed = p[1]
    result = ap._cmd_change_speed(msg, p, frame, t_s)
    if result == ACCEPTED and math.isfinite(speed) and speed >= 0:
        ap.params_table["AIRSPEED_CRUISE"] = speed
    return result
