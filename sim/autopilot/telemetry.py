"""Telemetry the common autopilot sends, one encoder per MAVLink message.

Contract
--------
Each encoder takes the autopilot and the sim time ``t_s`` and returns one pymavlink message
object (packed later, in send order, by :meth:`sim.autopilot.core.Autopilot.take_outbox`).
``time_boot_ms`` is sim time; SYSTEM_TIME carries ``epoch + sim time``.  Frames: the vehicle
lives in ENU metres from home; MAVLink sees NED (LOCAL_POSITION_NED, origin = home),
WGS-84 lat/lon (:mod:`sim.geodesy`) and compass headings.  What differs between flavours
(HEARTBEAT autopilot and base_mode, AUTOPILOT_VERSION) comes from the flavour object.

:data:`ENCODERS` maps message id -> encoder: the messages SET_MESSAGE_INTERVAL and
REQUEST_MESSAGE accept.
"""

from __future__ import annotations

__all__ = ["ENCODERS", "POSITION_GROUP", "default_intervals_s", "encode_autopilot_version",
           "encode_home", "Stream"]  # fmt: skip

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.autopilot.base import compass_deg
from sim.vehicle import ground_velocity

if TYPE_CHECKING:
    from sim.autopilot.core import Autopilot

_M = mavlink
_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_GPS
    | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _M.MAV_SYS_STATUS_AHRS
)
_CAPABILITIES = (
    _M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
_G_MPS2 = 9.80665

#: the streams ``telemetry_hz`` and legacy REQUEST_DATA_STREAM set the rate of
POSITION_GROUP = (
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    _M.MAVLINK_MSG_ID_ATTITUDE,
)


@dataclass
class Stream:
    """One telemetry stream: its interval (sim seconds; <= 0 = off) and next due time."""

    interval_s: float
    next_t_s: float = 0.0


def default_intervals_s(telemetry_hz: float) -> dict[int, float]:
    """Message id -> default stream interval (sim seconds; -1 = off)."""
    tele = 1.0 / telemetry_hz if telemetry_hz > 0 else -1.0
    return {
        _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        _M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        _M.MAVLINK_MSG_ID_SYSTEM_TIME: 0.5,
        _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: tele,
        _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: tele,
        _M.MAVLINK_MSG_ID_ATTITUDE: tele,
        _M.MAVLINK_MSG_ID_VFR_HUD: 0.25,
        _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        _M.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
        _M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    }


def _encode_heartbeat(ap: Autopilot, t_s: float) -> Any:
    if ap.failsafe:
        status = _M.MAV_STATE_CRITICAL
    elif ap.armed and not ap.on_ground:
        status = _M.MAV_STATE_ACTIVE
    else:
        status = _M.MAV_STATE_STANDBY
    return ap.mav.heartbeat_encode(
        _M.MAV_TYPE_FIXED_WING, ap.flavour.mav_autopilot, ap.base_mode(), ap.custom_mode,
        status, 3,
    )  # fmt: skip


def _encode_sys_status(ap: Autopilot, t_s: float) -> Any:
    present = _SENSORS | _M.MAV_SYS_STATUS_PREARM_CHECK
    health = _SENSORS | (_M.MAV_SYS_STATUS_PREARM_CHECK if ap.prearm_ok(t_s) else 0)
    return ap.mav.sys_status_encode(present, present, health, 200, 12600, 500, 95, 0, 0, 0, 0, 0, 0)


def _encode_system_time(ap: Autopilot, t_s: float) -> Any:
    usec = int(round(ap.options.epoch_unix_s * 1e6)) + int(round(t_s * 1e6))
    return ap.mav.system_time_encode(usec, int(t_s * 1000.0))


def _encode_global_position(ap: Autopilot, t_s: float) -> Any:
    st = ap.reported_state()
    lat, lon, alt = ap.geodetic(st)
    ve, vn = ground_velocity(st, ap.params)
    hdg = int(round(compass_deg(st.heading_rad) * 100.0)) % 36000
    return ap.mav.global_position_int_encode(
        int(t_s * 1000.0),
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(alt * 1000.0)),
        int(round(st.up_m * 1000.0)),
        int(round(vn * 100.0)),
        int(round(ve * 100.0)),
        int(round(-st.climb_mps * 100.0)),
        hdg,
    )


def _encode_gps_raw(ap: Autopilot, t_s: float) -> Any:
    st = ap.reported_state()
    lat, lon, alt = ap.geodetic(st)
    ve, vn = ground_velocity(st, ap.params)
    cog = math.degrees(math.atan2(ve, vn)) % 360.0
    return ap.mav.gps_raw_int_encode(
        int(t_s * 1e6), _M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
        int(round(alt * 1000.0)), 80, 120, int(round(math.hypot(ve, vn) * 100.0)),
        int(round(cog * 100.0)) % 36000, 14,
    )  # fmt: skip


def _encode_local_position(ap: Autopilot, t_s: float) -> Any:
    st = ap.reported_state()
    ve, vn = ground_velocity(st, ap.params)
    return ap.mav.local_position_ned_encode(
        int(t_s * 1000.0), st.north_m, st.east_m, -st.up_m, vn, ve, -st.climb_mps
    )


def _encode_attitude(ap: Autopilot, t_s: float) -> Any:
    st = ap.state
    # coordinated turn: NED roll = atan(V * yaw rate / g), NED yaw rate = -ENU turn rate
    roll = math.atan2(st.speed_mps * -st.turn_rate_rad_s, _G_MPS2) if not ap.on_ground else 0.0
    pitch = math.atan2(st.climb_mps, max(st.speed_mps, 1.0))
    yaw = math.remainder(math.pi / 2.0 - st.heading_rad, math.tau)
    return ap.mav.attitude_encode(
        int(t_s * 1000.0), roll, pitch, yaw, 0.0, 0.0, -st.turn_rate_rad_s
    )


def _encode_vfr_hud(ap: Autopilot, t_s: float) -> Any:
    st = ap.state
    ve, vn = ground_velocity(st, ap.params)
    throttle = 0 if not ap.armed else int(100 * st.speed_mps / ap.params.speed_max_mps)
    return ap.mav.vfr_hud_encode(
        st.speed_mps,
        math.hypot(ve, vn),
        int(compass_deg(st.heading_rad)) % 360,
        throttle,
        ap.options.home_alt_m + st.up_m,
        st.climb_mps,
    )


def _encode_scaled_pressure(ap: Autopilot, t_s: float) -> Any:
    """The static pressure of the simulated air, which is sea-level standard air at every
    altitude (the airspeed VFR_HUD reports is the true airspeed: the air does not thin with
    height): 1013.25 hPa and 15 degC, so a companion taking the density from it finds a true
    over equivalent airspeed of 1, as it is here."""
    return ap.mav.scaled_pressure_encode(int(t_s * 1000.0), 1013.25, 0.0, 1500)


def _encode_extended_sys_state(ap: Autopilot, t_s: float) -> Any:
    landed = _M.MAV_LANDED_STATE_ON_GROUND if ap.on_ground else _M.MAV_LANDED_STATE_IN_AIR
    return ap.mav.extended_sys_state_encode(_M.MAV_VTOL_STATE_FW, landed)


def encode_home(ap: Autopilot, t_s: float) -> Any:
    """HOME_POSITION (home at the ENU origin)."""
    o = ap.options
    return ap.mav.home_position_encode(
        int(round(o.home_lat_deg * 1e7)),
        int(round(o.home_lon_deg * 1e7)),
        int(round(o.home_alt_m * 1000.0)),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(t_s * 1e6),
    )


def encode_autopilot_version(ap: Autopilot, t_s: float) -> Any:
    """AUTOPILOT_VERSION: the flavour's firmware version and capabilities."""
    f = ap.flavour
    return ap.mav.autopilot_version_encode(
        _CAPABILITIES | f.capabilities, f.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8,
        [0] * 8, 0, 0, ap.sysid,
    )  # fmt: skip


ENCODERS: dict[int, Callable[[Autopilot, float], Any]] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: _encode_heartbeat,
    _M.MAVLINK_MSG_ID_SYS_STATUS: _encode_sys_status,
    _M.MAVLINK_MSG_ID_SYSTEM_TIME: _encode_system_time,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _encode_global_position,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _encode_local_position,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: _encode_gps_raw,
    _M.MAVLINK_MSG_ID_ATTITUDE: _encode_attitude,
    _M.MAVLINK_MSG_ID_VFR_HUD: _encode_vfr_hud,
    _M.MAVLINK_MSG_ID_SCALED_PRESSURE: _encode_scaled_pressure,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _encode_extended_sys_state,
    _M.MAVLINK_MSG_ID_HOME_POSITION: encode_home,
    _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: encode_autopilot_version,
}
