"""The companion's MAVLink link to one autopilot (the only pymavlink importer in companion/).

Facade (see :mod:`companion.link.link` for the full contract)::

    from companion.link import Link, Geodetic, LinkConfig

    config = LinkConfig(guidance=GuidanceConfig(speed_min_mps=18.0, speed_max_mps=28.0,
                                                turn_rate_max_rad_s=math.radians(10.0)))
    link = Link.open("udpout:127.0.0.1:14550", 1, home=Geodetic(lat, lon, alt),
                     config=config)
    flavour = link.wait_ready()                 # HEARTBEAT, clock (rate, Unix time), position
    t0 = link.clock.now()
    link.arm_and_start(traj.sample, altitude_m=100.0, time_origin_s=t0)  # take-off, hand-over
    link.state                                  # VehicleState, ENU m from home, rad, m/s
    link.clock.now()                            # autopilot (mission) time, s
    link.events.get()                           # LinkEvent(kind=EventKind.LINK_LOST, ...)
    link.close()                                # LOITER hand-back, threads joined

Modules: :mod:`~companion.link.link` (the link), :mod:`~companion.link.clock` (mission
clock), :mod:`~companion.link.flavour` (ArduPilot / PX4 / generic numbers),
:mod:`~companion.link.guidance` (pure ENU->NED and ArduPlane course/speed law),
:mod:`~companion.link.telemetry` (typed states), :mod:`~companion.link.events`,
:mod:`~companion.link.signing` (key files), :mod:`~companion.link.transport` (sockets).
"""

from companion.link.clock import MissionClock
from companion.link.events import EventKind, LinkEvent
from companion.link.flavour import MODES, Flavour, ModeSpec, detect_flavour, mode_name
from companion.link.guidance import (
    CourseSpeed,
    GuidanceConfig,
    LocalNedTarget,
    SetpointLike,
    course_speed_command,
    local_ned_target,
)
from companion.link.link import Link, LinkConfig, LinkError, SetpointSource, TrackingError
from companion.link.signing import SigningKeyError, load_signing_key
from companion.link.telemetry import AutopilotStatus, Geodetic, LinkCounters, VehicleState
from companion.link.transport import Transport, open_transport

__all__ = [
    "MODES",
    "AutopilotStatus",
    "CourseSpeed",
    "EventKind",
    "Flavour",
    "Geodetic",
    "GuidanceConfig",
    "Link",
    "LinkConfig",
    "LinkCounters",
    "LinkError",
    "LinkEvent",
    "LocalNedTarget",
    "MissionClock",
    "ModeSpec",
    "SetpointLike",
    "SetpointSource",
    "SigningKeyError",
    "TrackingError",
    "Transport",
    "VehicleState",
    "course_speed_command",
    "detect_flavour",
    "load_signing_key",
    "local_ned_target",
    "mode_name",
    "open_transport",
]
