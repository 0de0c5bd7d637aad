"""The ArduPlane flavour of the SITL's autopilot (ArduPlane 4.x as measured on its SITL).

Contract
--------
HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = ArduPlane mode number
(MANUAL 0, CIRCLE 1, STABILIZE 2, FBWA 5, FBWB 6, CRUISE 7, AUTO 10, RTL 11, LOITER 12,
TAKEOFF 13, GUIDED 15), base_mode as GCS_MAVLINK_Plane::base_mode(); boots in MANUAL.
A mode it does not have => FAILED.

- Take-off (:class:`~sim.autopilot.modes.Takeoff`): mode TAKEOFF, arm => roll, climb to
  the autopilot's own ``TKOFF_ALT`` (stock 50 m, whatever the vehicle's mission altitude),
  then circle there until the user selects GUIDED and commands the altitude
  (MAV_CMD_GUIDED_CHANGE_ALTITUDE, 43001).  MAV_CMD_NAV_TAKEOFF is refused (FAILED) as on a
  non-VTOL ArduPlane.
- GUIDED (:class:`Guided`): the plane circles its guided waypoint (``WP_LOITER_RAD``);
  the lat/lon of SET_POSITION_TARGET_GLOBAL_INT are IGNORED (altitude only);
  SET_POSITION_TARGET_LOCAL_NED is ignored; MAV_CMD_DO_REPOSITION only as COMMAND_INT
  (COMMAND_LONG => UNSUPPORTED) moves the guided waypoint (fly there, then circle it);
  MAV_CMD_GUIDED_CHANGE_SPEED/ALTITUDE/HEADING (43000/43001/43002) only as COMMAND_INT,
  only in GUIDED (else FAILED), held until the next DO_REPOSITION; a speed outside
  ``AIRSPEED_MIN``..``AIRSPEED_MAX`` => FAILED.
- GUIDED flies like ArduPlane's L1/TECS (:class:`RollLoop`, :func:`tecs_speed_mps`), unless
  the vehicle's time constants are 0: the bank angle follows its demand with
  ``VehicleParams.roll_time_constant_s`` (0.5 s, ArduPlane's ``RLL2SRV_TCONST``) and the
  turn rate is the coordinated turn
  ``g tan(bank) / V``; a heading command (43002) demands ``bank = 0.87 rad/rad x heading
  error`` (ArduPlane's guidedHeading P of 5000 cd/rad) within ``ROLL_LIMIT_DEG`` and within
  ``atan(param3 / g)``, param3 (lateral acceleration limit, m/s^2) floored at 0.05 as
  ArduPlane does (so a 43002 with param3 = 0 barely turns: 0.3 deg of bank); circling the
  guided waypoint demands the bank of its turn rate within ``ROLL_LIMIT_DEG``.  The
  airspeed follows its target in GUIDED (43000's, else the cruise speed) first order with
  ``VehicleParams.speed_time_constant_s`` (4 s), within the vehicle's acceleration limit.
- SET_ATTITUDE_TARGET in GUIDED only (else ignored), read as ArduPlane's
  ``handle_set_attitude_target``: with the type_mask inverted, the roll of ``q`` is forced
  when the attitude or the roll-rate bit is clear (pitch and yaw, which this SITL does not
  model apart, when the attitude bit is); a forced roll is the bank demand for 3 s (sim
  time) from its arrival, within ``ROLL_LIMIT_DEG``, and overrides a 43002 course and the
  circling of the guided waypoint; then the plane falls back to them.  A new mode forgets it.
- SITL safety feature (NOT ArduPlane behaviour: real position targets never time out):
  once guidance commands have flowed in GUIDED, a gap longer than ``SITL_GUID_TMO``
  (default ``guided_timeout_s``, 3 s sim time, 0 disables) switches to LOITER around
  the current position with a STATUSTEXT.
- MAV_CMD_DO_CHANGE_SPEED only in GUIDED-like modes (GUIDED, LOITER, CIRCLE, AUTO); it
  sets ``AIRSPEED_CRUISE``.

Parameters (PARAM protocol; values as floats, integers C-cast as ArduPilot does), with
the defaults of *this* vehicle so a companion reading them sees its truth:
``SYSID_THISMAV`` (INT16, the system id), ``AIRSPEED_MIN`` / ``AIRSPEED_CRUISE`` /
``AIRSPEED_MAX`` (m/s, the vehicle's speed envelope), ``ROLL_LIMIT_DEG`` (deg, the bank of
the turn-rate limit at the top speed: tan(phi) = V_max omega_max / g), ``WP_LOITER_RAD`` (m),
``TKOFF_ALT`` (m, stock 50), ``SITL_GUID_TMO`` (s, the SITL's own).  The names before
ArduPlane 4.5 answer too, as aliases: ``ARSPD_FBW_MIN`` / ``ARSPD_FBW_MAX`` (m/s, INT16),
``TRIM_ARSPD_CM`` (cm/s, INT32), ``LIM_ROLL_CD`` (centidegrees, INT16).
"""

from __future__ import annotations

__all__ = ["ARDUPLANE_MODES", "STOCK_TKOFF_ALT_M", "ArduPlane", "Guided", "RollLoop",
           "tecs_speed_mps"]  # fmt: skip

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
from sim.vehicle import G_MPS2, VehicleParams, VehicleState, bank_limit_deg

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
#: ArduPlane's stock TKOFF_ALT (m): the take-off levels off there
STOCK_TKOFF_ALT_M = 50.0
#: ArduPlane's guidedHeading P (5000 centidegrees of bank per radian of heading error),
#: in radians of bank per radian
GUIDED_HEADING_P = math.radians(50.0)
#: ArduPlane floors 43002's lateral-acceleration limit (param3) at this (m/s^2)
MIN_HEADING_ACCEL_MPS2 = 0.05
#: ArduPlane holds a SET_ATTITUDE_TARGET roll this long (its mode_guided.cpp: 3000 ms)
FORCED_ROLL_HOLD_S = 3.0


class RollLoop:
    """The bank angle of a coordinated turn following its demand, first order.

    ``turn_rate(state, params, bank_demand_rad, dt_s)`` advances the bank by one step
    (time constant ``params.roll_time_constant_s``) and returns the turn rate it flies,
    ``g tan(bank) / V`` (rad/s, ENU: positive = left).
    """

    def __init__(self, state: VehicleState) -> None:
        v = max(state.speed_mps, 1.0)
        self.bank_rad = math.atan(v * state.turn_rate_rad_s / G_MPS2)

    def turn_rate(self, state: VehicleState, params: VehicleParams, bank_demand_rad: float,
                  dt_s: float) -> float:  # fmt: skip
        gain = 1.0 - math.exp(-dt_s / params.roll_time_constant_s)
        self.bank_rad += gain * (bank_demand_rad - self.bank_rad)
        return G_MPS2 * math.tan(self.bank_rad) / max(state.speed_mps, 1.0)


def tecs_speed_mps(state: VehicleState, params: VehicleParams, target_mps: float,
                   dt_s: float) -> float:  # fmt: skip
    """Airspeed command of one step: the target approached first order (TECS-like)."""
    tau = params.speed_time_constant_s
    if tau <= 0.0:
        return target_mps
    return state.speed_mps + (1.0 - math.exp(-dt_s / tau)) * (target_mps - state.speed_mps)


def _clip(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


class Guided(Mode):
    """GUIDED: circle the guided waypoint, or hold a commanded course and speed.

    Entered with the waypoint at the current position (as ArduPlane does).
    """

    follows_companion = True

    def __init__(self, custom_mode: int, name: str) -> None:
        super().__init__(custom_mode, name)
        self.east_m = 0.0
        self.north_m = 0.0
        self.radius_m = 0.0
        self.ccw = False
        self.course_rad: float | None = None
        self.speed_mps: float | None = None
        self.heading_accel_mps2 = MIN_HEADING_ACCEL_MPS2
        self.stream_started = False
        self.last_cmd_t_s = -math.inf
        self.roll: RollLoop | None = None
        self.forced_roll_rad = 0.0  # SET_ATTITUDE_TARGET's, MAVLink sign (+ = right)
        self.forced_roll_t_s = -math.inf
        self.t_s = -math.inf  # of the last update

    def enter(self, ap: Autopilot, t_s: float) -> None:
        self.east_m, self.north_m = ap.state.east_m, ap.state.north_m
        self.radius_m = ap.loiter_radius_m()
        self.roll = RollLoop(ap.state)

    def update(self, ap: Autopilot, t_s: float, dt_s: float) -> Command:
        st, p = ap.state, ap.params
        self.t_s = t_s
        target = self.speed_mps if self.speed_mps is not None else ap.speed_cmd_mps
        speed = tecs_speed_mps(st, p, target, dt_s)
        if p.roll_time_constant_s <= 0.0 or self.roll is None:
            return speed, self._turn_rate_demand(ap), ap.target_up_m
        return speed, self.roll.turn_rate(st, p, self._bank_demand(ap), dt_s), ap.target_up_m

    def forced_bank_rad(self, ap: Autopilot) -> float | None:
        """The SET_ATTITUDE_TARGET bank in force (ENU: + = left), within the roll limit."""
        if not self.t_s - self.forced_roll_t_s < FORCED_ROLL_HOLD_S:
            return None
        roll_limit = math.radians(ap.params_table.get("ROLL_LIMIT_DEG", 45.0))
        return _clip(-self.forced_roll_rad, roll_limit)

    def _turn_rate_demand(self, ap: Autopilot) -> float:
        st, p = ap.state, ap.params
        forced = self.forced_bank_rad(ap)
        if forced is not None:
            return G_MPS2 * math.tan(forced) / max(st.speed_mps, 1.0)
        if self.course_rad is not None:
            return course_control(st, self.course_rad, p)
        radius = self.radius_m or ap.loiter_radius_m()
        return orbit_control(st, self.east_m, self.north_m, radius, p, clockwise=not self.ccw)

    def _bank_demand(self, ap: Autopilot) -> float:
        """Bank (rad, ENU: positive = left turn) L1 asks for, within the limits."""
        forced = self.forced_bank_rad(ap)
        if forced is not None:
            return forced
        roll_limit = math.radians(ap.params_table.get("ROLL_LIMIT_DEG", 45.0))
        if self.course_rad is None:
            v = max(ap.state.speed_mps, 1.0)
            return _clip(math.atan(v * self._turn_rate_demand(ap) / G_MPS2), roll_limit)
        error = math.remainder(self.course_rad - ap.state.heading_rad, math.tau)
        limit = min(roll_limit, math.atan(self.heading_accel_mps2 / G_MPS2))
        return _clip(GUIDED_HEADING_P * error, limit)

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
_INT16 = _M.MAV_PARAM_TYPE_INT16
# names before ArduPlane 4.5: alias -> (entry, scale, type)
_ALIASES = {
    "ARSPD_FBW_MIN": ("AIRSPEED_MIN", 1.0, _INT16),
    "ARSPD_FBW_MAX": ("AIRSPEED_MAX", 1.0, _INT16),
    "TRIM_ARSPD_CM": ("AIRSPEED_CRUISE", 100.0, _M.MAV_PARAM_TYPE_INT32),
    "LIM_ROLL_CD": ("ROLL_LIMIT_DEG", 100.0, _INT16),
}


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
            "SYSID_THISMAV": Param(o.sysid, _INT16),
            "AIRSPEED_CRUISE": Param(p.speed_cruise_mps),
            "AIRSPEED_MIN": Param(p.speed_min_mps),
            "AIRSPEED_MAX": Param(p.speed_max_mps),
            "ROLL_LIMIT_DEG": Param(bank_limit_deg(p)),
            "WP_LOITER_RAD": Param(ap.auto_loiter_radius_m()),
            "TKOFF_ALT": Param(STOCK_TKOFF_ALT_M),
            "SITL_GUID_TMO": Param(o.guided_timeout_s),
        }
        return ParamTable(table, _ALIASES)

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


    def on_attitude_target(self, ap: Autopilot, msg: Any, t_s: float) -> None:
        g = ap.mode
        if not isinstance(g, Guided):
            ap.counters.setpoints_ignored += 1  # ArduPlane: GUIDED only
            return
        used = ~int(msg.type_mask) & 0xFF  # ArduPlane inverts the mask: set bits are used
        attitude = used & 0b10000111
        if attitude & 0b10000001 or attitude == 0b10000000:
            q0, q1, q2, q3 = (float(x) for x in msg.q)
            roll = math.atan2(2.0 * (q0 * q1 + q2 * q3), 1.0 - 2.0 * (q1 * q1 + q2 * q2))
            if not math.isfinite(roll):
                ap.counters.setpoints_malformed += 1
                return
            g.forced_roll_rad, g.forced_roll_t_s = roll, t_s
            g.received(t_s)
        else:
            ap.counters.setpoints_ignored += 1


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
    lo = ap.params_table.get("AIRSPEED_MIN", ap.params.speed_min_mps)
    hi = ap.params_table.get("AIRSPEED_MAX", ap.params.speed_max_mps)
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
        accel = p[2] if math.isfinite(p[2]) else 0.0
        g.heading_accel_mps2 = max(accel, MIN_HEADING_ACCEL_MPS2)
    else:
        return DENIED
    return ACCEPTED


def _cmd_change_speed(ap: Autopilot, msg: Any, p: list[float], frame: int | None,
                      t_s: float) -> int:  # fmt: skip
    if not isinstance(ap.mode, (Guided, Loiter)):
        return FAILED  # ArduPlane: only in GUIDED-like modes and AUTO
    speed = p[1]
    result = ap.cmd_change_speed(msg, p, frame, t_s)
    if result == ACCEPTED and math.isfinite(speed) and speed >= 0:
        ap.params_table["AIRSPEED_CRUISE"] = speed
    return result
