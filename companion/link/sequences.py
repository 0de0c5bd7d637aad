"""Flavour-specific start sequences: take-off and hand-over to the companion's stream.

Contract
--------
:func:`start` takes an open, ready :class:`~companion.link.link.Link` and a setpoint source
and returns once the autopilot is in the companion's control mode with the stream running.
It raises :class:`~companion.link.link.LinkError` when a stage is refused or times out.

ArduPilot (ArduPlane, as measured on its SITL)
    1. if disarmed: wait for ``MAV_SYS_STATUS_PREARM_CHECK`` healthy in SYS_STATUS;
       PARAM_SET ``TKOFF_ALT`` (when a take-off altitude is given; else PARAM_REQUEST_READ
       it: the take-off levels off there); mode TAKEOFF (13); arm; wait for the climb to
       90 % of the take-off altitude;
    2. mode GUIDED (15); MAV_CMD_GUIDED_CHANGE_ALTITUDE (COMMAND_INT, frame
       GLOBAL_RELATIVE_ALT_INT) to the flight altitude;
    3. stream (course + speed commands, which ArduPlane accepts only in GUIDED).
PX4 and generic
    1. if disarmed: arm, PARAM_SET ``MIS_TAKEOFF_ALT`` (when given), mode AUTO.TAKEOFF, wait
       for the climb;
    2. stream SET_POSITION_TARGET_LOCAL_NED and wait until setpoints have flowed for more
       than 1 s of autopilot time at the stream rate (> 2 Hz): PX4's OFFBOARD precondition;
    3. arm if still disarmed; mode OFFBOARD.
An armed vehicle is taken as airborne: step 1 is skipped.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link.flavour import Flavour

if TYPE_CHECKING:
    from companion.link.link import Link, SetpointSource

__all__ = ["OFFBOARD_PRESTREAM_S", "start"]

#: Autopilot seconds of setpoints before OFFBOARD is requested (PX4 needs > 1 s).
OFFBOARD_PRESTREAM_S = 1.2
_CLIMB_FRACTION = 0.9
_ACCEPTED = (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS)


def start(link: Link, source: SetpointSource, *, altitude_m: float,
          takeoff_alt_m: float | None, time_origin_s: float,
          timeout_s: float) -> None:
    """Take off if needed and hand the vehicle to ``source`` (see the module docstring)."""
    link.wait_ready(timeout_s)
    if link.flavour is Flavour.ARDUPILOT:
        _start_ardupilot(link, source, altitude_m, takeoff_alt_m, time_origin_s, timeout_s)
    else:
        _start_offboard(link, source, altitude_m, takeoff_alt_m, time_origin_s, timeout_s)


def _start_ardupilot(link: Link, source: SetpointSource, altitude_m: float,
                     takeoff_alt_m: float | None, time_origin_s: float,
                     timeout_s: float) -> None:
    from companion.link.link import LinkError

    if not _armed(link):
        if not link.wait_for(lambda: bool(link.status and link.status.prearm_ok), timeout_s):
            raise LinkError("ArduPilot pre-arm checks not healthy (SYS_STATUS)")
        if takeoff_alt_m is not None:
            link.set_param("TKOFF_ALT", takeoff_alt_m)
        else:  # ArduPlane levels off at its own TKOFF_ALT, whatever the mission's altitude
            takeoff_alt_m = link.read_param("TKOFF_ALT")
        link.set_mode("takeoff")
        link.arm()
        _wait_climb(link, takeoff_alt_m or altitude_m, timeout_s)
    link.set_mode("control")
    result = link.command_int(mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                              frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                              z=float(altitude_m))
    if result not in _ACCEPTED:
        raise LinkError(f"GUIDED_CHANGE_ALTITUDE refused (MAV_RESULT {result})")
    link.stream(source, altitude_m=altitude_m, time_origin_s=time_origin_s)


def _start_offboard(link: Link, source: SetpointSource, altitude_m: float,
                    takeoff_alt_m: float | None, time_origin_s: float,
                    timeout_s: float) -> None:
    from companion.link.link import LinkError

    if not _armed(link):
        link.arm()
        if takeoff_alt_m is not None:
            link.set_param("MIS_TAKEOFF_ALT", takeoff_alt_m)
        link.set_mode("takeoff")
        _wait_climb(link, takeoff_alt_m or altitude_m, timeout_s)
    link.stream(source, altitude_m=altitude_m, time_origin_s=time_origin_s)
    if not link.wait_for(lambda: link.streamed_for_s() > OFFBOARD_PRESTREAM_S, timeout_s):
        raise LinkError("setpoints did not flow for 1 s before OFFBOARD (source stalled?)")
    if not _armed(link):
        link.arm()
    link.set_mode("control", timeout_s=min(timeout_s, 10.0))


def _armed(link: Link) -> bool:
    status = link.status
    return bool(status and status.armed)


def _wait_climb(link: Link, alt_m: float, timeout_s: float) -> None:
    from companion.link.link import LinkError

    def climbed() -> bool:
        state = link.state
        return state is not None and state.altitude_rel_m >= _CLIMB_FRACTION * alt_m

    if not link.wait_for(climbed, timeout_s):
        raise LinkError(f"take-off did not reach {_CLIMB_FRACTION * alt_m:.0f} m "
                        f"within {timeout_s} s")
