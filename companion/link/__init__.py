"""The companion's MAVLink link to one autopilot (the only pymavlink importer in companion/).

Facade (see :mod:`companion.link.link` for the full contract)::

    from companion.link import FlightLink, Geodetic, LinkConfig, check_limits

    config = LinkConfig(guidance=GuidanceConfig(speed_min_mps=18.0, speed_max_mps=28.0,
                                                turn_rate_max_rad_s=math.radians(10.0)))
    link = FlightLink.open("udpout:127.0.0.1:14550", home=Geodetic(lat, lon, alt),
                           config=config)      # sysid: adopt the autopilot's (or sysid=N)
    flavour = link.wait_ready()                 # HEARTBEAT, clock (rate, Unix time), position
    warnings = check_limits(link.read_limits(), uav)  # LimitsError on a mission it can't fly
    t0 = link.clock.now()
    link.arm_and_start(traj.sample, altitude_m=100.0, time_origin_s=t0)  # take-off, hand-over
    link.state                                  # VehicleState, ENU m from home, rad, m/s
    link.clock.now()                            # autopilot (mission) time, s
    link.events.get()                           # LinkEvent(kind=EventKind.LINK_LOST, ...)
    link.close()                                # LOITER hand-back, threads joined

The same without the facade: ``Link.open(...)``, ``params.read_limits(link)``,
``sequences.start(link, source, altitude_m=...)``.

Modules, imported downwards only (each states its contract in its docstring):

- top, the flavour sequences: :mod:`~companion.link.flight` (:class:`FlightLink`, the
  facade), :mod:`~companion.link.sequences` (take-off or adoption, hand-over),
  :mod:`~companion.link.params` (parameter reads, autopilot limits, the mission check);
- middle: :mod:`~companion.link.link` (:class:`Link`: connection, identity, telemetry,
  clock, stream host, commands);
- bottom: :mod:`~companion.link.identity` (which autopilot the link speaks for),
  :mod:`~companion.link.streaming` (the setpoint thread),
  :mod:`~companion.link.telemetry` (typed states), :mod:`~companion.link.clock` (mission
  clock), :mod:`~companion.link.transport` (sockets), :mod:`~companion.link.flavour`
  (ArduPilot / PX4 / generic numbers), :mod:`~companion.link.guidance` (pure ENU->NED and
  ArduPlane course/speed law), :mod:`~companion.link.config`, :mod:`~companion.link.events`,
  :mod:`~companion.link.signing` (key files).
"""

from companion.link.clock import MissionClock
from companion.link.events import EventKind, LinkEvent
from companion.link.flavour import MODES, Flavour, ModeSpec, detect_flavour, mode_name
from companion.link.flight import FlightLink
from companion.link.guidance import (
    CourseSpeed,
    GuidanceConfig,
    LocalNedTarget,
    SetpointLike,
    course_speed_command,
    local_ned_target,
)
from companion.link.link import (
    Link,
    LinkConfig,
    LinkError,
    SetpointSource,
    TrackingError,
    telemetry_intervals_s,
)
from companion.link.params import (
    AutopilotLimits,
    LimitsError,
    check_limits,
    read_limits,
    read_params,
)
from companion.link.sequences import Started, is_airborne, start
from companion.link.signing import SigningKeyError, load_signing_key
from companion.link.telemetry import (
    AutopilotStatus,
    Geodetic,
    LinkCounters,
    ParamValue,
    VehicleState,
)
from companion.link.transport import Transport, open_transport

__all__ = [
    "MODES",
    "AutopilotLimits",
    "AutopilotStatus",
    "CourseSpeed",
    "EventKind",
    "FlightLink",
    "Flavour",
    "Geodetic",
    "GuidanceConfig",
    "Link",
    "LinkConfig",
    "LinkCounters",
    "LimitsError",
    "LinkError",
    "LinkEvent",
    "LocalNedTarget",
    "MissionClock",
    "ModeSpec",
    "ParamValue",
    "SetpointLike",
    "SetpointSource",
    "SigningKeyError",
    "Started",
    "TrackingError",
    "Transport",
    "VehicleState",
    "check_limits",
    "course_speed_command",
    "detect_flavour",
    "is_airborne",
    "load_signing_key",
    "local_ned_target",
    "mode_name",
    "open_transport",
    "read_limits",
    "read_params",
    "start",
    "telemetry_intervals_s",
]
