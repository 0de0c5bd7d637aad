"""Typed, timestamped telemetry states with units.

Contract
--------
Everything the link reads from the autopilot lands in one of these frozen msgspec Structs:

- :class:`VehicleState` -- pose and velocity, ENU metres from the *mission* home (pymap3d,
  WGS-84), ENU headings in radians (0 = east, counter-clockwise), speeds in m/s, stamped
  ``t_s`` on the :class:`~companion.link.clock.MissionClock` timescale (the autopilot's Unix
  time) from the message's own ``time_boot_ms``;
- :class:`AutopilotStatus` -- flavour, armed, mode (number and name), pre-arm health;
- :class:`ParamValue` -- one PARAM_VALUE: the parameter's name (param_id without its NUL
  padding), its value decoded for the flavour's encoding, type, index and arrival (host s);
- :class:`LinkCounters` -- what arrived, what was dropped and why.

The conversion functions are pure: a decoded pymavlink message's fields in, a Struct out.
"""

from __future__ import annotations

import math

import msgspec
import pymap3d

from companion.link.flavour import Flavour
from companion.link.guidance import ned_yaw_to_enu_heading

__all__ = [
    "AutopilotStatus",
    "Geodetic",
    "LinkCounters",
    "ParamValue",
    "VehicleState",
    "vehicle_state_from_global_position",
]

_UINT16_MAX = 65535


class Geodetic(msgspec.Struct, frozen=True):
    """A WGS-84 point: degrees and metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


class VehicleState(msgspec.Struct, frozen=True):
    """The vehicle's pose at ``t_s`` (autopilot time, s), ENU from the mission home."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    altitude_rel_m: float  # above the autopilot's home (GLOBAL_POSITION_INT.relative_alt)
    heading_rad: float  # ENU yaw; course_rad when the autopilot reports no heading
    course_rad: float  # ENU direction of the ground velocity
    ground_speed_mps: float
    vel_east_mps: float
    vel_north_mps: float
    vel_up_mps: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    airspeed_mps: float = math.nan  # VFR_HUD
    turn_rate_rad_s: float = math.nan  # ATTITUDE yawspeed, ENU sign (CCW +)


class AutopilotStatus(msgspec.Struct, frozen=True):
    """What the autopilot's HEARTBEAT and SYS_STATUS say, stamped in host seconds."""

    host_s: float
    flavour: Flavour
    autopilot: int
    vehicle_type: int
    armed: bool
    custom_mode: int
    mode: str
    system_status: int
    prearm_ok: bool | None = None  # None until a SYS_STATUS arrived


class ParamValue(msgspec.Struct, frozen=True):
    """One PARAM_VALUE from the autopilot (value already decoded: see ``decode_param_value``)."""

    name: str
    value: float
    param_type: int  # MAV_PARAM_TYPE
    index: int  # param_index (65535: not part of the indexed list)
    count: int  # param_count
    host_s: float  # host monotonic seconds at arrival


class LinkCounters(msgspec.Struct):
    """Packet accounting (mutable; the link hands out copies)."""

    rx_messages: int = 0  # accepted from the autopilot
    rx_foreign: int = 0  # valid MAVLink from another system or component: dropped
    rx_corrupt: int = 0  # bad CRC, bad prefix, bad length, undecodable: dropped
    rx_unsigned_refused: int = 0  # unsigned or badly signed while signing is on: dropped
    rx_unknown: int = 0  # valid framing, message id not in the dialect: dropped
    tx_messages: int = 0
    tx_setpoints: int = 0
    acks_refused: int = 0  # COMMAND_ACK with a result other than ACCEPTED / IN_PROGRESS


def vehicle_state_from_global_position(
    *,
    t_s: float,
    lat_e7: int,
    lon_e7: int,
    alt_mm: int,
    relative_alt_mm: int,
    vx_cms: int,
    vy_cms: int,
    vz_cms: int,
    hdg_cdeg: int,
    home: Geodetic,
) -> VehicleState:
    """A :class:`VehicleState` from GLOBAL_POSITION_INT fields (NED velocities, cm/s)."""
    lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3
    east, north, up = pymap3d.geodetic2enu(lat, lon, alt, home.lat_deg, home.lon_deg, home.alt_m)
    v_north, v_east, v_up = vx_cms * 0.01, vy_cms * 0.01, -vz_cms * 0.01
    ground_speed = math.hypot(v_east, v_north)
    course = math.atan2(v_north, v_east)
    if hdg_cdeg == _UINT16_MAX:
        heading = course
    else:
        heading = ned_yaw_to_enu_heading(math.radians(hdg_cdeg * 0.01))
    return VehicleState(
        t_s=t_s,
        east_m=float(east),
        north_m=float(north),
        up_m=float(up),
        altitude_rel_m=relative_alt_mm * 1e-3,
        heading_rad=heading,
        course_rad=course,
        ground_speed_mps=ground_speed,
        vel_east_mps=v_east,
        vel_north_mps=v_north,
        vel_up_mps=v_up,
        lat_deg=lat,
        lon_deg=lon,
        alt_msl_m=alt,
    )
