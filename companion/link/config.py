"""Configuration and errors of the link.

:class:`LinkConfig` holds every rate, timeout and gain the link uses; times are autopilot
(mission) seconds unless the name says host.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from companion.link.guidance import GuidanceConfig

__all__ = ["LinkConfig", "LinkError"]


class LinkError(RuntimeError):
    """A facade operation failed (timeout, refused command, wrong state)."""


@dataclass(frozen=True)
class LinkConfig:
    """Rates, timeouts and guidance of a :class:`Link` (autopilot seconds unless noted).

    Attributes
    ----------
    rate_hz : float
        Setpoints per autopilot second (the stream follows a SITL's speed-up).
    max_host_rate_hz : float
        Cap on setpoints per host second (ArduPilot: its course law runs at each setpoint).
    stamped_max_host_hz, stamped_min_hz : float
        PX4 / GENERIC: cap on setpoints per host second, but never fewer than
        ``stamped_min_hz`` per autopilot second (PX4's offboard mode wants more than 2 Hz).
        Their setpoints carry position, velocity and yaw rate stamped with the autopilot's
        time (the bundled SITL propagates each along its arc to its own time), so a
        sped-up SITL needs fewer per second of its time: 50 per host second is 5 Hz of a
        speed-up-10 SITL's; at real time the stream keeps ``rate_hz``.
    heartbeat_hz : float
        Companion HEARTBEATs per second (of the faster of host and autopilot time).
    telemetry_hz : float
        Rate requested (MAV_CMD_SET_MESSAGE_INTERVAL) for position and attitude.
    telemetry_max_host_hz : float
        ... but at most this many per host second (a SITL at speed-up S runs every stream S
        times faster in host time; ``inf``: no bound). The arrival on a radar boundary is
        interpolated between the samples, so fewer cost no accuracy there.
    link_timeout_s : float
        Host seconds without an autopilot HEARTBEAT before LINK_LOST.
    stall_timeout_s, stall_min_host_s : float
        Without a fresh setpoint for ``stall_timeout_s`` mission seconds and at least
        ``stall_min_host_s`` host seconds, the watchdog stops the stream (the host floor keeps
        a busy machine at a high SITL speed-up from looking like a dead planner).
    autopilot_component : int
        Component id of the autopilot (MAV_COMP_ID_AUTOPILOT1 = 1).
    identify_host_s : float
        A link that adopts its autopilot's system id listens this many host seconds past
        the first autopilot HEARTBEAT for others on the same URL before it is ready (a bit
        more than one HEARTBEAT period of a real autopilot, 1 Hz).
    command_timeout_s, command_retries : float, int
        Host seconds to wait for a COMMAND_ACK, and attempts.
    auto_reengage : bool
        After a link loss, request the control mode again if the autopilot left it.
    guidance : GuidanceConfig
        The ArduPlane course + speed law's gains and the vehicle's limits.
    course_deadband_deg, speed_deadband_mps, refresh_s : float
        ArduPlane: a 43002 / 43000 is re-sent when it changed by more than these, and at
        least every ``refresh_s``.
    preview : bool
        ArduPlane: also sample the source one course lag ahead (``t + tau``; the bank law:
        ``guidance.roll_lag_s`` ahead) to enter turns on time. Needs a source that is a pure
        function of ``t`` (``Trajectory.sample``, ``TrajectoryFollower.at``); set False for a
        stateful one.
    ardupilot_lateral : str
        ArduPlane's lateral handle: ``"roll"`` (default) streams SET_ATTITUDE_TARGET bank
        angles from :func:`~companion.link.guidance.bank_speed_command` (with a 43002 course
        every ``refresh_s`` as the fallback ArduPlane flies when the bank stream stops);
        ``"course"`` streams 43002 courses alone (:func:`course_speed_command`).
    wind_feedforward : bool
        ArduPlane: turn the ground speed wanted into an airspeed with the in-flight wind
        estimate (:class:`~companion.link.guidance.WindEstimator`).
    clock_offset_s : float
        Seconds added to the autopilot's Unix time to make the mission clock
        (:class:`~companion.link.clock.MissionClock`). 0 for a real autopilot (its GPS time
        is the team's clock); for a team of separate SITLs, each with a clock of its own,
        the correction ``companion run`` measured onto the team's one clock.
    """

    rate_hz: float = 20.0
    max_host_rate_hz: float = 200.0
    stamped_max_host_hz: float = 50.0
    stamped_min_hz: float = 5.0
    heartbeat_hz: float = 1.0
    telemetry_hz: float = 10.0
    telemetry_max_host_hz: float = 25.0
    link_timeout_s: float = 3.0
    stall_timeout_s: float = 1.0
    stall_min_host_s: float = 0.5
    autopilot_component: int = 1
    identify_host_s: float = 1.5
    command_timeout_s: float = 1.0
    command_retries: int = 3
    auto_reengage: bool = True
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    course_deadband_deg: float = 0.2
    speed_deadband_mps: float = 0.2
    clock_offset_s: float = 0.0
    refresh_s: float = 1.0
    preview: bool = True
    ardupilot_lateral: str = "roll"
    wind_feedforward: bool = True
