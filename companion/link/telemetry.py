"""Typed, timestamped telemetry states with units.

Contract
--------
Everything the link reads from the autopilot lands in one of these frozen msgspec Structs:

- :class:`VehicleState` -- pose and velocity, ENU metres from the *mission* home (WGS-84,
  :mod:`companion.geodesy`), ENU headings in radians (0 = east, counter-clockwise), speeds
  in m/s, stamped ``t_s`` on the :class:`~companion.link.clock.MissionClock` timescale (the
  autopilot's Unix time) from the message's own ``time_boot_ms``;
- :class:`AutopilotStatus` -- flavour, armed, mode (number and name), pre-arm health;
- :class:`ParamValue` -- one PARAM_VALUE: the parameter's name (param_id without its NUL
  padding), its value decoded for the flavour's encoding, type, index and arrival (host s);
- :class:`LinkCounters` -- what arrived, what was dropped and why.

The conversion functions are pure: a decoded pymavlink message's fields in, a Struct out.
"""

from __future__ import annotations

import math
from functools import lru_cache

import msgspec

from companion.geodesy import LocalFrame
from companion.link.flavour import Flavour, decode_param_value
from companion.link.guidance import ned_yaw_to_enu_heading

__all__ = [
    "AutopilotStatus",
    "Geodetic",
    "LinkCounters",
    "ParamValue",
    "VehicleState",
    "param_value_from_message",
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
    rx_filtered: int = 0  # valid packet (any system) of a type the link does not use:
    # dropped before decoding (only its header and CRC are read)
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
    heading_fallback_rad: float | None = None,
    airspeed_mps: float = math.nan,
    turn_rate_rad_s: float = math.nan,
) -> VehicleState:
    """A :class:`VehicleState` from GLOBAL_POSITION_INT fields (NED velocities, cm/s).

    Without a heading (``hdg`` 65535) the state's heading is ``heading_fallback_rad`` (the
    ATTITUDE yaw), else its course. ``airspeed_mps`` (VFR_HUD) and ``turn_rate_rad_s``
    (ATTITUDE) are carried as given. The ENU position is that of pymap3d's
    ``geodetic2enu`` (to well below a millimetre), computed in plain ``math`` about a frame
    kept per home: this runs for every position message.
    """
    lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3
    east, north, up = _frame(home).geodetic_to_enu(lat, lon, alt)
    v_north, v_east, v_up = vx_cms * 0.01, vy_cms * 0.01, -vz_cms * 0.01
    ground_speed = math.hypot(v_east, v_north)
    course = math.atan2(v_north, v_east)
    if hdg_cdeg == _UINT16_MAX:
        heading = course if heading_fallback_rad is None else heading_fallback_rad
    else:
        heading = ned_yaw_to_enu_heading(math.radians(hdg_cdeg * 0.01))
    return VehicleState(
        t_s=t_s,
        east_m=east,
        north_m=north,
        up_m=up,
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
        airspeed_mps=airspeed_mps,
        turn_rate_rad_s=turn_rate_rad_s,
    )


@lru_cache(maxsize=8)
def _frame(home: Geodetic) -> LocalFrame:
    return LocalFrame(home.lat_deg, home.lon_deg, home.alt_m)


def param_value_from_message(*, param_id: str | bytes, param_value: float, param_type: int,
                             param_index: int, param_count: int, flavour: Flavour,
                             host_s: float) -> ParamValue:
    """A :class:`ParamValue` from PARAM_VALUE fields: ``param_id`` without its NUL padding
    (NUL-terminated below 16 characters, bare at 16), the value decoded for ``flavour``."""
    name = param_id if isinstance(param_id, str) else bytes(param_id).decode("ascii", "replace")
    return ParamValue(
        name=name.split("\x00", 1)[0],
        value=decode_param_value(flavour, float(param_value), int(param_type)),
        param_type=int(param_type),
        index=int(param_index),
        count=int(param_count),
        host_s=host_s,
    )
