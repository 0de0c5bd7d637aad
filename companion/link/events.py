"""Events the link reports to the agent (queue and/or callback).

Each :class:`LinkEvent` carries its kind, the host monotonic time, the mission time (the
autopilot's Unix time on the :class:`~companion.link.clock.MissionClock` scale, ``nan`` before
the autopilot's first SYSTEM_TIME with a Unix time) and a short human-readable detail.
"""

from __future__ import annotations

import enum

import msgspec

__all__ = ["EventKind", "LinkEvent"]


class EventKind(enum.Enum):
    """What happened on the link."""

    FLAVOUR_DETECTED = "flavour_detected"  # first autopilot HEARTBEAT
    LINK_LOST = "link_lost"  # no autopilot HEARTBEAT for longer than link_timeout_s
    LINK_RESTORED = "link_restored"  # HEARTBEATs again after a loss
    MODE_CHANGED = "mode_changed"  # the autopilot reports a new mode
    ARMED = "armed"
    DISARMED = "disarmed"
    CONTROL_ENGAGED = "control_engaged"  # the autopilot entered the companion's control mode
    CONTROL_LOST = "control_lost"  # it left that mode while the link was up (pilot, failsafe)
    STREAM_STARTED = "stream_started"
    STREAM_STOPPED = "stream_stopped"  # stopped on request
    STREAM_STALLED = "stream_stalled"  # watchdog: the setpoint source stopped producing
    LOITER_COMMANDED = "loiter_commanded"  # the watchdog handed the vehicle back (LOITER)
    COMMAND_REFUSED = "command_refused"  # a COMMAND_ACK other than ACCEPTED
    STATUSTEXT = "statustext"  # the autopilot's STATUSTEXT, forwarded


class LinkEvent(msgspec.Struct, frozen=True):
    """One link event (see :class:`EventKind`)."""

    kind: EventKind
    host_s: float
    t_s: float
    detail: str = ""
