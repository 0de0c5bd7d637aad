"""The PX4 fixed-wing flavour of the SITL's autopilot.

Contract
--------
HEARTBEAT autopilot MAV_AUTOPILOT_PX4, custom_mode = main_mode << 16 | sub_mode << 24
(MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4 with sub TAKEOFF 2 / LOITER 3 / MISSION 4 / RTL 5,
OFFBOARD 6, STABILIZED 7); boots in POSCTL.  A mode it does not have => DENIED.

- OFFBOARD (:class:`Offboard`) is accepted only after position setpoints have flowed at
  more than 2 Hz (no gap > 0.5 s) for more than 1 s (else TEMPORARILY_REJECTED +
  STATUSTEXT); in OFFBOARD a gap longer than ``COM_OF_LOSS_T`` => AUTO.LOITER around the
  current position + STATUSTEXT.
- Take-off: MAV_CMD_NAV_TAKEOFF (param7 = altitude above home, sets ``MIS_TAKEOFF_ALT``)
  or mode AUTO.TAKEOFF while armed => roll, climb to ``MIS_TAKEOFF_ALT``, then AUTO.LOITER.
- SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED, origin = home) and _GLOBAL_INT:
  position + velocity (+ yaw rate as feed-forward turn rate; yaw when the velocity is
  ~0) => a reference unicycle tracked with :func:`sim.control.tracking_control`,
  propagated at constant speed and turn rate from the setpoint's ``time_boot_ms`` (our
  sim clock; used if within ``stamp_window_s`` of it either way, else the arrival time)
  until the next one; a setpoint stamped in our future (a companion whose clock ran ahead
  of ours) waits in a queue until its time comes, while the current one is flown on (one
  propagated backwards from the future would carry a turn the vehicle has not reached);
  position only => circle that point at ``NAV_LOITER_RAD``; velocity
  only => hold that course and speed.
- MAV_CMD_DO_REPOSITION (LONG or INT) => AUTO.LOITER around the point.

Parameters (PARAM protocol; integers INT32, sent bytewise as PX4 does): ``MAV_SYS_ID``,
``FW_AIRSPD_MIN`` / ``_TRIM`` / ``_MAX`` (m/s, the vehicle's envelope), ``FW_R_LIM`` (deg,
the bank of the vehicle's turn-rate limit at cruise), ``NAV_LOITER_RAD`` (m),
``MIS_TAKEOFF_ALT`` (m, the vehicle's altitude), ``COM_OF_LOSS_T`` (s).
"""

from __future__ import annotations

__all__ = ["PX4_MODES", "px4_custom_mode", "Px4", "Offboard"]

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.autopilot.base import (
    ACCEPTED,
    DENIED,
    TEMP_REJECTED,
    Command,
    CommandHandler,
    Flavour,
    Mode,
    finite,
)
from sim.autopilot.modes import Hold, Loiter, ReturnHome, Takeoff
from sim.autopilot.params import Param, ParamTable
from sim.control import Reference, course_control, orbit_control, tracking_control
from sim.vehicle import bank_limit_deg

if TYPE_CHECKING:
    from sim.autopilot.core import Autopilot

_M = mavlink
_MAX_PENDING = 512  # queued future setpoints (a companion 2.5 s ahead at 200 Hz)


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 HEARTBEAT custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main_mode & 0xFF) << 16 | (sub_mode & 0xFF) << 24


PX4_MODES: dict[str, int] = {
    "MANUAL": px4_custom_mode(1),
    "ALTCTL": px4_custom_mode(2),
    "POSCTL": px4_custom_mode(3),
    "AUTO.TAKEOFF": px4_custom_mode(4, 2),
    "AUTO.LOITER": px4_custom_mode(4, 3),
    "AUTO.MISSION": px4_custom_mode(4, 4),
    "AUTO.RTL": px4_custom_mode(4, 5),
    "OFFBOARD": px4_custom_mode(6),
    "STABILIZED": px4_custom_mode(7),
}


@dataclass
class _SetpointStream:
    first_t_s: float = -math.inf
    last_t_s: float = -math.inf

    def note(self, t_s: float) -> None:
        if t_s - self.last_t_s > 0.5:  # below 2 Hz: a new stream starts
            self.first_t_s = t_s
        self.last_t_s = t_s

    def flowing(self, t_s: float) -> bool:
        """PX4's rule: setpoints at > 2 Hz for > 1 s before OFFBOARD is accepted."""
        return t_s - self.last_t_s <= 0.5 and self.last_t_s - self.first_t_s > 1.0


@dataclass
class _Target:
    """What the vehicle flies to in OFFBOARD."""

    kind: str = "none"  # "track" | "goto" | "course"
    ref: Reference | None = None
    ref_t_s: float = 0.0
    east_m: float = 0.0
    north_m: float = 0.0
    course_rad: float = 0.0
    speed_mps: float = 0.0


class Offboard(Mode):
    """OFFBOARD: fly the companion's latest setpoint (the flavour's target)."""

    follows_companion = True

    def __init__(self, custom_mode: int, name: str, flavour: Px4) -> None:
        super().__init__(custom_mode, name)
        self.flavour = flavour

    def refusal(self, ap: Autopilot, t_s: float) -> int | None:
        if self.flavour.stream.flowing(t_s):
            return None
        ap.statustext(_M.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
        return TEMP_REJECTED

    def enter(self, ap: Autopilot, t_s: float) -> None:
        f, st = self.flavour, ap.state
        f.target = (
            replace(f.target)
            if f.target.kind != "none"
            else _Target("goto", east_m=st.east_m, north_m=st.north_m)
        )

    def update(self, ap: Autopilot, t_s: float, dt_s: float) -> Command:
        st, p, tg = ap.state, ap.params, self.flavour.current_target(t_s)
        if tg.kind == "track" and tg.ref is not None:
            ref = tg.ref.propagate(t_s - tg.ref_t_s)
            v, w = tracking_control(st, ref, ap.gains)
            return v, w, ap.target_up_m
        if tg.kind == "course":
            return tg.speed_mps, course_control(st, tg.course_rad, p), ap.target_up_m
        turn = orbit_control(st, tg.east_m, tg.north_m, ap.loiter_radius_m(), p)
        return ap.speed_cmd_mps, turn, ap.target_up_m

    def lost(self, ap: Autopilot, t_s: float) -> str | None:
        limit = float(ap.params_table.get("COM_OF_LOSS_T", 1.0))
        if t_s - self.flavour.stream.last_t_s > limit:
            return "Failsafe: offboard setpoints lost, AUTO.LOITER"
        return None


class _Px4Takeoff(Takeoff):
    """AUTO.TAKEOFF: climb to MIS_TAKEOFF_ALT, then AUTO.LOITER there."""

    def completed(self, ap: Autopilot) -> None:
        ap.switch(ap.flavour.mode_named("AUTO.LOITER"), 0.0)


_MODE_CLASSES: dict[str, type[Mode]] = {
    "MANUAL": Hold,
    "ALTCTL": Hold,
    "POSCTL": Hold,
    "STABILIZED": Hold,
    "AUTO.TAKEOFF": _Px4Takeoff,
    "AUTO.LOITER": Loiter,
    "AUTO.MISSION": Loiter,
    "AUTO.RTL": ReturnHome,
}
_NAMES = {v: k for k, v in PX4_MODES.items()}
_G_MPS2 = 9.80665


class Px4(Flavour):
    """PX4 fixed-wing (see the module docstring); holds the OFFBOARD target and stream."""

    name = "px4"
    mav_autopilot = _M.MAV_AUTOPILOT_PX4
    flight_sw_version = 1 << 24 | 15 << 16 | 255
    capabilities = _M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    unknown_mode_result = DENIED
    takeoff_alt_param = "MIS_TAKEOFF_ALT"
    loiter_radius_param = "NAV_LOITER_RAD"
    cruise_speed_param = "FW_AIRSPD_TRIM"
    initial_mode = "POSCTL"
    loiter_mode = "AUTO.LOITER"
    rtl_mode = "AUTO.RTL"

    def __init__(self) -> None:
        self.stream = _SetpointStream()
        self.target = _Target()
        self.pending: list[_Target] = []  # "track" targets stamped in the future, by time

    def current_target(self, t_s: float) -> _Target:
        """The target to fly at ``t_s``: the latest queued one whose time has come."""
        while self.pending and self.pending[0].ref_t_s <= t_s:
            self.target = self.pending.pop(0)
        return self.target

    def _set_target(self, target: _Target, t_s: float) -> None:
        if target.kind == "track" and target.ref_t_s > t_s and self.target.kind == "track":
            # newer news supersedes whatever was queued for its time or later
            self.pending = [p for p in self.pending if p.ref_t_s < target.ref_t_s]
            if len(self.pending) < _MAX_PENDING:
                self.pending.append(target)
            return
        self.pending.clear()
        self.target = target

    def modes(self) -> dict[str, int]:
        return PX4_MODES

    def make_mode(self, custom_mode: int) -> Mode | None:
        name = _NAMES.get(custom_mode)
        if name is None:
            return None
        if name == "OFFBOARD":
            return Offboard(custom_mode, name, self)
        return _MODE_CLASSES[name](custom_mode, name)

    def custom_mode_of(self, main_mode: int, sub_mode: int) -> int:
        return px4_custom_mode(main_mode, sub_mode)

    def base_mode(self, mode: Mode) -> int:
        flags = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if not mode.autonomous:
            return flags | _M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        return flags | _M.MAV_MODE_FLAG_AUTO_ENABLED | _M.MAV_MODE_FLAG_GUIDED_ENABLED

    def params(self, ap: Autopilot) -> ParamTable:
        p, o = ap.params, ap.options
        int32 = _M.MAV_PARAM_TYPE_INT32
        table = {
            "MAV_SYS_ID": Param(o.sysid, int32),
            "FW_AIRSPD_TRIM": Param(p.speed_cruise_mps),
            "FW_AIRSPD_MIN": Param(p.speed_min_mps),
            "FW_AIRSPD_MAX": Param(p.speed_max_mps),
            "FW_R_LIM": Param(bank_limit_deg(p)),
            "NAV_LOITER_RAD": Param(ap.auto_loiter_radius_m()),
            "MIS_TAKEOFF_ALT": Param(p.altitude_m),
            "COM_OF_LOSS_T": Param(o.offboard_loss_timeout_s),
        }
        return ParamTable(table, bytewise=True)

    def commands(self) -> dict[int, CommandHandler]:
        return {
            _M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            _M.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
        }

    # ------------------------------------------------------------------ commands
    def _cmd_takeoff(self, ap: Autopilot, msg: Any, p: list[float], frame: int | None,
                     t_s: float) -> int:  # fmt: skip
        alt = p[6]
        if math.isfinite(alt):
            if not 5.0 <= alt <= 10000.0:
                return DENIED
            ap.params_table["MIS_TAKEOFF_ALT"] = alt
            ap.target_up_m = alt
            if isinstance(ap.mode, Takeoff):  # a take-off under way climbs to the new one
                ap.mode.alt_m = alt
        return ap.set_mode(PX4_MODES["AUTO.TAKEOFF"], t_s)

    def _cmd_reposition(self, ap: Autopilot, msg: Any, p: list[float], frame: int | None,
                        t_s: float) -> int:  # fmt: skip
        got = ap.global_to_enu(p[4], p[5], p[6], frame, command_long=frame is None)
        if got is None:
            return DENIED
        east, north, up = got
        ap.loiter_at((east, north), t_s)
        if up is not None:
            ap.target_up_m = up
        return ACCEPTED

    # ------------------------------------------------------------------ setpoints
    def on_local_ned(self, ap: Autopilot, msg: Any, t_s: float) -> None:
        if msg.coordinate_frame != _M.MAV_FRAME_LOCAL_NED:
            ap.counters.setpoints_malformed += 1
            return
        self._setpoint(ap, msg, (msg.y, msg.x, -msg.z), t_s)

    def on_global_int(self, ap: Autopilot, msg: Any, t_s: float) -> None:
        up = math.nan
        if not msg.type_mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            got = ap.alt_to_up(msg.alt, msg.coordinate_frame)
            if got is None:
                ap.counters.setpoints_malformed += 1
                return
            up = got
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            ap.counters.setpoints_malformed += 1
            return
        e, n, _ = ap.frame.geodetic_to_enu(lat, lon, ap.options.home_alt_m)
        self._setpoint(ap, msg, (float(e), float(n), up), t_s)

    def _setpoint(self, ap: Autopilot, msg: Any, enu: tuple[float, float, float],
                  t_s: float) -> None:  # fmt: skip
        """A position/velocity/yaw setpoint (ENU position, NED velocities)."""
        mask = msg.type_mask
        has_pos = not mask & (
            _M.POSITION_TARGET_TYPEMASK_X_IGNORE | _M.POSITION_TARGET_TYPEMASK_Y_IGNORE
        )
        has_vel = not mask & (
            _M.POSITION_TARGET_TYPEMASK_VX_IGNORE | _M.POSITION_TARGET_TYPEMASK_VY_IGNORE
        )
        has_yaw = not mask & _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        has_rate = not mask & _M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        east, north, up = enu
        ve, vn = msg.vy, msg.vx
        bad = (
            (has_pos and not (finite(east, north) and abs(east) < 1e7 and abs(north) < 1e7))
            or (has_vel and not (finite(ve, vn) and math.hypot(ve, vn) < 1000.0))
            or (has_yaw and not math.isfinite(msg.yaw))
            or (has_rate and not (math.isfinite(msg.yaw_rate) and abs(msg.yaw_rate) < 10.0))
        )
        if bad or not (has_pos or has_vel):
            ap.counters.setpoints_malformed += 1
            return
        self._note_gap(ap, t_s)
        if math.isfinite(up) and not mask & _M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            ap.target_up_m = min(max(up, 5.0), 10000.0)
        speed = math.hypot(ve, vn) if has_vel else 0.0
        if has_vel and speed > 0.5:
            heading = math.atan2(vn, ve)
        elif has_yaw:
            heading = math.remainder(math.pi / 2.0 - msg.yaw, math.tau)
        else:
            heading = math.nan
        turn = -msg.yaw_rate if has_rate else 0.0
        if has_pos and math.isfinite(heading):
            v = speed if speed > 0.5 else ap.cruise_speed_mps()
            ref = Reference(east, north, heading, v, turn)
            self._set_target(_Target("track", ref, self._ref_time(ap, msg, t_s)), t_s)
        elif has_pos:
            self._set_target(_Target("goto", east_m=east, north_m=north), t_s)
        else:
            self._set_target(_Target("course", course_rad=heading, speed_mps=speed), t_s)

    def _note_gap(self, ap: Autopilot, t_s: float) -> None:
        if self.stream.last_t_s > -math.inf and isinstance(ap.mode, Offboard):
            gap = t_s - self.stream.last_t_s
            c = ap.counters
            c.setpoint_gap_max_s = max(c.setpoint_gap_max_s, gap)
            if gap > 1.0:
                c.setpoint_gaps.append((round(t_s, 1), round(gap, 2)))
        self.stream.note(t_s)

    def _ref_time(self, ap: Autopilot, msg: Any, t_s: float) -> float:
        tb = msg.time_boot_ms * 1e-3
        if tb > 0.0 and abs(t_s - tb) < ap.options.stamp_window_s:
            # stamped with our clock (a companion whose clock comes from SYSTEM_TIME):
            # the reference is valid at tb, so latency (or a lead) is compensated. The
            # window is wide both ways because a sped-up SITL stalled by its host falls
            # behind the companion's estimate of its clock by a few sim seconds (a stamp
            # 4 s ahead taken as valid on arrival pulls the vehicle 4 s ahead of its
            # reference).
            return tb
        ap.counters.setpoints_unstamped += 1
        return t_s
