"""Flavour sequences: adopt an airborne vehicle or take off, then hand over to the stream.

Contract
--------
On top of :class:`~companion.link.link.Link` and :mod:`~companion.link.params` (imports
them; neither imports this module). :func:`start` takes an open :class:`Link` and a setpoint
source and returns, as a :class:`Started`, once the autopilot is in the companion's control
mode with the stream running. It raises :class:`~companion.link.config.LinkError` when a
stage is refused or does not finish within ``timeout_s`` host seconds.

Airborne: adopted, no take-off
    A vehicle that is armed and either ``AIRBORNE_ALT_M`` (5 m) above its home
    (GLOBAL_POSITION_INT ``relative_alt``) or reports HEARTBEAT ``system_status`` ACTIVE with
    an airspeed (VFR_HUD) of at least ``AIRBORNE_AIRSPEED_MPS`` (8 m/s) is flying: whatever
    its mode, it goes straight to the control mode (steps 2-3 below).
ArduPilot (ArduPlane)
    Its TAKEOFF mode (13) climbs to the autopilot's own ``TKOFF_ALT`` (50 m by default),
    whatever the companion wants, and loiters there (``mode_takeoff.cpp`` ends the climb
    within 2 m of it). So:

    1. on the ground: wait for ``MAV_SYS_STATUS_PREARM_CHECK`` healthy in SYS_STATUS; read
       ``TKOFF_ALT`` (from ``limits`` or a PARAM_REQUEST_READ); mode TAKEOFF; arm; wait until
       the climb is over (:func:`wait_takeoff`): within ``TAKEOFF_DONE_M`` (3 m) of
       ``TKOFF_ALT``, or the climb stopped (less than ``LEVEL_CLIMB_M`` gained in
       ``LEVEL_WINDOW_S`` autopilot seconds, above ``AIRBORNE_ALT_M``), so an unknown
       ``TKOFF_ALT``, or one the airframe cannot reach, ends it too;
    2. mode GUIDED (15); MAV_CMD_GUIDED_CHANGE_ALTITUDE (43001, COMMAND_INT, frame
       GLOBAL_RELATIVE_ALT_INT) to ``altitude_m``: ArduPlane climbs or descends from
       ``TKOFF_ALT`` to the mission altitude (the stream re-sends 43001 periodically);
    3. stream (course + speed commands, which ArduPlane accepts only in GUIDED).
PX4 and generic
    1. on the ground: read ``MIS_TAKEOFF_ALT``; arm; mode AUTO.TAKEOFF; wait as in step 1,
       but within 10 m (PX4's climb-out ends within ``FW_CLMBOUT_DIFF``, 10 m by default);
    2. stream SET_POSITION_TARGET_LOCAL_NED (at ``altitude_m``: the climb or descent to the
       mission altitude is in the setpoints) and wait until setpoints have flowed for more
       than ``OFFBOARD_PRESTREAM_S`` of autopilot time at the stream rate (> 2 Hz): PX4's
       OFFBOARD precondition;
    3. arm if still disarmed; mode OFFBOARD.

The companion never sets the take-off altitude: the autopilot's configuration is its
owner's. :func:`engage` is step 2-3 alone, for a stream already running.
"""

from __future__ import annotations

import logging

import msgspec
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link.config import LinkError
from companion.link.flavour import Flavour
from companion.link.link import Link
from companion.link.params import LIMIT_PARAMS, AutopilotLimits, read_params
from companion.link.streaming import SetpointSource

__all__ = [
    "AIRBORNE_AIRSPEED_MPS",
    "AIRBORNE_ALT_M",
    "OFFBOARD_PRESTREAM_S",
    "TAKEOFF_RUN_M",
    "Started",
    "engage",
    "is_airborne",
    "start",
    "wait_takeoff",
]

log = logging.getLogger(__name__)

#: Autopilot seconds of setpoints before OFFBOARD is requested (PX4 needs > 1 s).
OFFBOARD_PRESTREAM_S = 1.2
#: Armed and this high above home (m): flying.
AIRBORNE_ALT_M = 5.0
#: Armed, system_status ACTIVE and this fast through the air (m/s): flying.
AIRBORNE_AIRSPEED_MPS = 8.0
#: The take-off is over this close below the autopilot's take-off altitude (m): ArduPlane
#: ends its climb 2 m below TKOFF_ALT (mode_takeoff.cpp); PX4 fixed-wing ends its climb-out
#: within FW_CLMBOUT_DIFF (10 m by default) of MIS_TAKEOFF_ALT.
TAKEOFF_DONE_M = {Flavour.ARDUPILOT: 3.0, Flavour.PX4: 10.0, Flavour.GENERIC: 10.0}
#: How far a plane runs from where it stands before the companion steers it: the take-off
#: flies the heading it was armed on (ArduPlane's TAKEOFF until it levels off at TKOFF_ALT,
#: 50 m stock: 170 m out on ArduPlane 4.7's SITL, 360 m in the bundled SITL), then the first
#: plan takes over. With margin for the ground roll, wind and a higher take-off altitude.
TAKEOFF_RUN_M = 600.0
#: ... or when less than LEVEL_CLIMB_M was gained over LEVEL_WINDOW_S autopilot seconds.
LEVEL_CLIMB_M = 1.0
LEVEL_WINDOW_S = 5.0
_ACCEPTED = (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS)


class Started(msgspec.Struct, frozen=True):
    """How :func:`start` got the vehicle into the companion's hands."""

    flavour: Flavour
    took_off: bool  # False: found airborne and adopted
    takeoff_alt_m: float | None = None  # the autopilot's take-off altitude, when it took off
    took_off_to_m: float | None = None  # where the take-off ended (m above home), when it did
    altitude_m: float = 0.0  # the mission altitude it was sent to


def start(link: Link, source: SetpointSource, *, altitude_m: float,
          time_origin_s: float = 0.0, timeout_s: float = 120.0,
          limits: AutopilotLimits | None = None) -> Started:
    """Take off if on the ground and hand the vehicle to ``source`` (module docstring).

    Parameters
    ----------
    link : Link
        An open link (made ready here if it is not yet).
    source : callable
        ``source(t_s) -> setpoint | None``, as for :meth:`Link.stream`.
    altitude_m : float
        The mission's flight altitude above the autopilot's home.
    time_origin_s : float
        As in :meth:`Link.stream` (default 0: the source gets the mission-clock time).
    timeout_s : float
        Host seconds each stage may take.
    limits : AutopilotLimits, optional
        Already read (:func:`~companion.link.params.read_limits`): its ``takeoff_alt_m`` is
        used instead of reading the take-off altitude again.
    """
    flavour = link.wait_ready(timeout_s)
    airborne = is_airborne(link)
    takeoff_alt_m = took_off_to_m = None
    if not airborne:
        takeoff_alt_m = _takeoff_alt_m(link, limits)
        if flavour is Flavour.ARDUPILOT:
            if not link.wait_for(lambda: bool(link.status and link.status.prearm_ok),
                                 timeout_s):
                raise LinkError("ArduPilot pre-arm checks not healthy (SYS_STATUS)")
            link.set_mode("takeoff")
            link.arm()
        else:
            link.arm()
            link.set_mode("takeoff")
        took_off_to_m = wait_takeoff(link, takeoff_alt_m, timeout_s)
    else:
        log.info("link %d: airborne (%s), adopted without a take-off", link.sysid,
                 link.status.mode if link.status else "?")
    if flavour is Flavour.ARDUPILOT:
        link.set_mode("control")
        result = link.command_int(mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                                  frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                  z=float(altitude_m))
        if result not in _ACCEPTED:
            raise LinkError(f"GUIDED_CHANGE_ALTITUDE refused (MAV_RESULT {result})")
        link.stream(source, altitude_m=altitude_m, time_origin_s=time_origin_s)
    else:
        link.stream(source, altitude_m=altitude_m, time_origin_s=time_origin_s)
        engage(link, timeout_s=timeout_s)
    return Started(flavour=flavour, took_off=not airborne, takeoff_alt_m=takeoff_alt_m,
                   took_off_to_m=took_off_to_m, altitude_m=altitude_m)


def engage(link: Link, *, timeout_s: float = 10.0) -> None:
    """Enter the control mode (GUIDED / OFFBOARD) with a stream already running.

    PX4 / generic: waits until setpoints have flowed for more than
    ``OFFBOARD_PRESTREAM_S`` of autopilot time (its OFFBOARD precondition) first, and arms
    a disarmed vehicle.
    """
    if not link.streaming:
        raise LinkError("engage() needs an active stream()")
    if link.flavour is not Flavour.ARDUPILOT:
        if not link.wait_for(lambda: link.streamed_for_s() > OFFBOARD_PRESTREAM_S, timeout_s):
            raise LinkError("setpoints did not flow for 1 s before OFFBOARD (source stalled?)")
        if not (link.status and link.status.armed):
            link.arm()
    link.set_mode("control", timeout_s=min(timeout_s, 10.0))


def is_airborne(link: Link) -> bool:
    """True when the vehicle is flying (module docstring): adopt it, do not take off."""
    status, state = link.status, link.state
    if status is None or state is None or not status.armed:
        return False
    if state.altitude_rel_m >= AIRBORNE_ALT_M:
        return True
    return (status.system_status == mavlink2.MAV_STATE_ACTIVE
            and state.airspeed_mps >= AIRBORNE_AIRSPEED_MPS)


def wait_takeoff(link: Link, takeoff_alt_m: float | None, timeout_s: float) -> float:
    """Wait until the autopilot's own take-off is over; the altitude reached (m, above home).

    Over = within ``TAKEOFF_DONE_M`` (of the flavour) of ``takeoff_alt_m``, or, above
    ``AIRBORNE_ALT_M``, less than ``LEVEL_CLIMB_M`` gained over the last ``LEVEL_WINDOW_S``
    autopilot seconds.

    Raises
    ------
    LinkError
        Neither within ``timeout_s`` host seconds (the message says where it got to).
    """
    started_t_s = link.clock.now()
    done_m = TAKEOFF_DONE_M[link.flavour or Flavour.GENERIC]

    def over() -> bool:
        state = link.state
        if state is None:
            return False
        alt = state.altitude_rel_m
        if takeoff_alt_m is not None and alt >= takeoff_alt_m - done_m:
            return True
        if alt < AIRBORNE_ALT_M or state.t_s - started_t_s < LEVEL_WINDOW_S:
            return False
        window = link.states_since(state.t_s - LEVEL_WINDOW_S)
        if not window or window[-1].t_s - window[0].t_s < 0.9 * LEVEL_WINDOW_S:
            return False
        ups = [s.altitude_rel_m for s in window]
        return max(ups) - min(ups) < LEVEL_CLIMB_M

    if not link.wait_for(over, timeout_s):
        state = link.state
        at = f"{state.altitude_rel_m:.0f} m" if state is not None else "no position"
        want = f"{takeoff_alt_m:g} m" if takeoff_alt_m is not None else "a level-off"
        raise LinkError(f"take-off did not reach {want} within {timeout_s} s (at {at})")
    state = link.state
    assert state is not None
    log.info("link %d: take-off over at %.0f m (take-off altitude %s)", link.sysid,
             state.altitude_rel_m, takeoff_alt_m)
    return state.altitude_rel_m


def _takeoff_alt_m(link: Link, limits: AutopilotLimits | None) -> float | None:
    """The autopilot's take-off altitude: from ``limits``, else read; None if unreported."""
    if limits is not None and limits.takeoff_alt_m is not None:
        return limits.takeoff_alt_m
    flavour = link.flavour or Flavour.GENERIC
    name, scale = LIMIT_PARAMS[flavour]["takeoff_alt_m"][0]
    got = read_params(link, [name])
    return got[name] * scale if name in got else None
