"""``companion fly MISSION --uav ID --mavlink URL``: one vehicle's companion process.

Options (units in names)::

    --uav ID                 the vehicle of the mission this process flies
    --mavlink URL            its autopilot: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT,
                             or a serial device (with --baud)
    --sysid N                the autopilot's MAVLink system id (SYSID_THISMAV / MAV_SYS_ID);
                             default: adopt the one autopilot that answers on --mavlink (two
                             answering is an error that names both). The companion speaks as
                             system N, component 191. (A mission's [[uav]] sysid only numbers
                             the bundled SITL's vehicles.)
    --solo                   plan alone: fly every target in turn (no Zenoh unless Zenoh
                             options are given: then it still publishes its state and hears
                             pop-up threat reports, e.g. from ``companion sensor``)
    --zenoh-listen/--zenoh-connect/--zenoh-config ...   the team's Zenoh session
    --threat-source ID       a non-vehicle sender whose threat reports are accepted
                             (repeatable; default "sensor", the ``companion sensor`` service)
    --state-period-s S       mission seconds between state samples on Zenoh (default 1)
    --telemetry-max-host-hz H  position and attitude at 10 Hz of autopilot time but at most
                             H per host second (default 25; 0: unbounded): a SITL at
                             speed-up S would send 10 S per second
    --signing-key FILE       MAVLink 2 signing (unsigned packets are then refused)
    --out DIR                DIR/vehicles/ID.json (report), ID.status.json, DIR/rrd/ID.rrd
    --recording-id RID       rerun recording id shared by every process of one mission
    --lead-s S               epoch start after its triggering event (mission seconds)
    --clock-offset-s S       seconds added to the autopilot's Unix time for the mission clock
                             (default 0: a real autopilot's GPS time is the team's clock;
                             ``companion run --arduplane`` passes each SITL's measured
                             correction onto the team's one clock)

After connecting, the autopilot's limits are read (PARAM_REQUEST_READ: airspeed range,
roll limit, take-off altitude, loiter radius) and checked against the mission's vehicle
(:func:`companion.link.check_limits`): a mission speed outside the autopilot's airspeed range,
or a turn rate its roll limit does not allow at the mission's top speed, is bad input (exit
2, both values named); the safe mismatches are logged as warnings.

Exit codes: 0 every target visited, 1 the mission stopped (reason in the report and on
stderr), 2 bad input.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

from companion.epoch.pipeline import EpochPlanner, Threats
from companion.epoch.plan import initial_starts
from companion.link import (
    FlightLink,
    GuidanceConfig,
    LimitsError,
    LinkConfig,
    LinkError,
    check_limits,
    load_signing_key,
)
from companion.link.telemetry import Geodetic
from companion.mission import Mission, MissionError, Uav, load_mission
from companion.priority import FLIGHT_CRITICAL_NICE, PLANNING_NICE, prioritise_this_session
from companion.vehicle.agent import Agent, AgentConfig
from companion.vehicle.channel import SoloChannel
from companion.vehicle.worker import PlanningWorker

__all__ = ["register", "run"]

log = logging.getLogger(__name__)


def register(sub: Any) -> None:
    p = sub.add_parser("fly", help="fly one vehicle: plan, agree with the team, stream setpoints")
    p.add_argument("mission", type=Path, help="mission TOML file")
    p.add_argument("--uav", required=True, help="id of the vehicle this process flies")
    p.add_argument("--mavlink", required=True, metavar="URL", help="autopilot MAVLink endpoint")
    p.add_argument("--baud", type=int, default=115200, help="serial baud rate")
    p.add_argument(
        "--sysid",
        type=_sysid,
        default=None,
        metavar="N",
        help="the autopilot's MAVLink system id (default: adopt the one that answers)",
    )
    p.add_argument("--solo", action="store_true", help="plan alone, without Zenoh")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE")
    p.add_argument("--out", type=Path, default=None, metavar="DIR")
    p.add_argument("--recording-id", default=None, metavar="RID")
    p.add_argument("--lead-s", type=float, default=None, metavar="S")
    p.add_argument("--speedup", type=float, default=None, help="hint: the SITL's speed-up")
    p.add_argument("--max-mission-s", type=float, default=7200.0)
    p.add_argument(
        "--planning-nice",
        type=int,
        default=PLANNING_NICE,
        metavar="N",
        help="niceness added to the planning worker process and its session (planning "
        "never delays a setpoint; 0: the flight loop's priority)",
    )
    p.add_argument(
        "--plan-inline",
        action="store_true",
        help="plan in the flight process instead of a worker (debugging only: a long epoch "
        "then competes with the setpoint stream)",
    )
    p.add_argument(
        "--telemetry-max-host-hz",
        type=float,
        default=LinkConfig.telemetry_max_host_hz,
        metavar="H",
        help="most position/attitude messages per host second (0: unbounded)",
    )
    p.add_argument(
        "--setpoint-max-host-hz",
        type=float,
        default=LinkConfig.stamped_max_host_hz,
        metavar="H",
        help="most stamped (PX4 / generic) setpoints per host second, never fewer than "
        f"{LinkConfig.stamped_min_hz:g} per autopilot second (0: unbounded)",
    )
    p.add_argument(
        "--clock-offset-s",
        type=float,
        default=0.0,
        metavar="S",
        help="seconds added to the autopilot's Unix time (a SITL team's clock correction)",
    )
    _add_zenoh(p)
    p.set_defaults(func=run)


def _finite_offset(offset_s: float) -> float:
    if not math.isfinite(offset_s):
        raise MissionError("(command line)", "--clock-offset-s", offset_s, "must be finite")
    return float(offset_s)


def _host_rate_cap(hz: float, option: str) -> float:
    if hz == 0.0:
        return math.inf
    if not hz > 0.0:
        raise MissionError("(command line)", option, hz, "must be >= 0")
    return float(hz)


def _sysid(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 254:
        raise argparse.ArgumentTypeError(f"{value}: a MAVLink system id is 1 to 254")
    return value


def _add_zenoh(p: argparse.ArgumentParser) -> None:
    from companion.comms.config import add_zenoh_arguments

    add_zenoh_arguments(p)
    p.add_argument(
        "--negotiation-deadline-s",
        type=float,
        default=6.0,
        help="longest wait for a live member in each negotiation phase (host seconds; a "
        "member lost leaves the roster at once, so this only costs time with a stuck one)",
    )
    p.add_argument(
        "--threat-source",
        action="append",
        default=None,
        metavar="ID",
        help="non-vehicle sender of threat reports to accept (repeatable; default: sensor)",
    )
    p.add_argument(
        "--state-period-s",
        type=float,
        default=1.0,
        metavar="S",
        help="mission seconds between two state samples published on Zenoh",
    )


def _zenoh_given(args: argparse.Namespace) -> bool:
    return any(
        getattr(args, name, None)
        for name in ("zenoh_listen", "zenoh_connect", "zenoh_config", "zenoh_set")
    )


def open_team_channel(
    args: argparse.Namespace, mission: Mission, uav_id: str, *, solo: bool = False
) -> Any:
    """The Zenoh team channel of this vehicle, from the command line's Zenoh options.

    ``solo``: a team of one that still publishes its state and hears threat reports
    (:class:`~companion.vehicle.team.SoloZenohChannel`).
    """
    from companion.comms.bus import CoopBus, MonotonicClock
    from companion.comms.config import zenoh_config
    from companion.comms.keys import check_id
    from companion.vehicle.team import SoloZenohChannel, ZenohChannel

    ids = [u.id for u in mission.uavs]
    # the default source stands aside in a mission that has a vehicle of that name
    default = [] if "sensor" in ids else ["sensor"]
    sources = args.threat_source if args.threat_source is not None else default
    try:
        config = zenoh_config(args)
        for src in sources:
            check_id(src, "--threat-source")
            if src in ids:
                raise ValueError(f"--threat-source {src!r} is a vehicle of the mission")
        if not args.state_period_s > 0:
            raise ValueError(f"--state-period-s {args.state_period_s}: must be > 0")
    except ValueError as exc:
        raise MissionError("(command line)", "--zenoh-*, --threat-source", None, str(exc)) from None
    bus = CoopBus.open(config, mission.name, uav_id, ids, MonotonicClock(), extra_sources=sources)
    detect = {
        pid: p.detect_radius_m
        for pid, p in zip(mission.popup_ids(), mission.popup_threats, strict=True)
    }
    cls = SoloZenohChannel if solo else ZenohChannel
    return cls(
        bus,
        deadline_s=args.negotiation_deadline_s,
        popup_detect_radius_m=detect,
        state_period_s=args.state_period_s,
        mission=mission,
    )


def run(args: argparse.Namespace) -> int:
    # The setpoint stream runs on the link's thread beside the agent and the Zenoh callbacks
    # (planning runs in its worker process): hand the GIL over often.
    sys.setswitchinterval(0.001)
    # a companion in a session of its own (``companion run`` starts it so) puts that session
    # above the ordinary ones, where sessions share the CPU first (``companion.priority``)
    prioritise_this_session(FLIGHT_CRITICAL_NICE)
    mission = load_mission(args.mission)
    try:
        uav = mission.uav(args.uav)
    except KeyError:
        raise MissionError(
            str(args.mission),
            "--uav",
            args.uav,
            f"no such [[uav]] (have {[u.id for u in mission.uavs]})",
        ) from None
    key = None
    if args.signing_key is not None:
        try:
            key = load_signing_key(args.signing_key)
        except (OSError, ValueError) as exc:
            raise MissionError(
                str(args.signing_key), "--signing-key", str(args.signing_key), str(exc)
            ) from None
    lead_s = args.lead_s if args.lead_s is not None else max(3.0, 1.0 * (args.speedup or 1.0))
    home = Geodetic(
        mission.mission.home.lat_deg, mission.mission.home.lon_deg, mission.mission.home.alt_m
    )
    if args.out is not None:
        # rerun's import holds the GIL for seconds: done before the link's threads run
        import companion.log  # noqa: F401
    link = FlightLink.open(
        args.mavlink,
        args.sysid,
        baud=args.baud,
        home=home,
        signing_key=key,
        config=LinkConfig(
            rate_hz=mission.link.setpoint_rate_hz,
            telemetry_max_host_hz=_host_rate_cap(args.telemetry_max_host_hz,
                                                 "--telemetry-max-host-hz"),
            stamped_max_host_hz=_host_rate_cap(args.setpoint_max_host_hz,
                                               "--setpoint-max-host-hz"),
            clock_offset_s=_finite_offset(args.clock_offset_s),
            guidance=GuidanceConfig(
                speed_min_mps=uav.speed_min_mps,
                speed_max_mps=uav.speed_max_mps,
                turn_rate_max_rad_s=uav.turn_rate_max_rad_s,
            ),
        ),
    )
    try:
        check_autopilot(link, uav)
    except BaseException:
        link.close(hand_back=False)
        raise
    planner = (
        EpochPlanner(mission)
        if args.plan_inline
        else PlanningWorker(mission, nice=args.planning_nice).start()
    )
    planning_host_s = measure_planning(planner, mission, uav.id)
    channel: Any = None
    mission_log = None
    try:  # from here on, whatever happens, the planner, the channel and the link are closed
        if args.solo and not _zenoh_given(args):
            channel = SoloChannel(uav.id)
        else:
            try:
                channel = open_team_channel(args, mission, uav.id, solo=args.solo)
            except Exception as exc:
                import zenoh

                if not isinstance(exc, zenoh.ZError):
                    raise
                # a client's router not reached within its wait (comms.config)
                print(f"companion fly {uav.id}: the team's Zenoh session did not open: {exc}",
                      file=sys.stderr)
                return 1
        mission_log = _open_log(args, uav.id)
        agent = Agent(
            AgentConfig(
                mission=mission,
                uav_id=uav.id,
                out_dir=args.out,
                lead_s=lead_s,
                max_mission_s=args.max_mission_s,
                planning_host_s=planning_host_s,
            ),
            link,
            channel,
            mission_log,
            planner,
        )
        _stop_on_signals(agent)
        code = agent.run()
    finally:
        if isinstance(planner, PlanningWorker):
            planner.close()
        if channel is not None:
            channel.close()
        if mission_log is not None:
            mission_log.close()
        link.close(hand_back=True)
    if code != 0:
        print(f"companion fly {uav.id}: {agent.status}: {agent.reason}", file=sys.stderr)
    return code


def check_autopilot(link: FlightLink, uav: Uav, *, ready_timeout_s: float = 10.0) -> None:
    """Check the mission vehicle against the autopilot's limits; log the warnings.

    A link that does not get ready here is left for the agent, which reports why. Raises
    MissionError (exit 2) on a limit the mission exceeds.
    """
    try:
        link.wait_ready(ready_timeout_s)
    except LinkError:
        return
    try:
        warnings = check_limits(link.read_limits(), uav)
    except LimitsError as exc:
        raise MissionError("(autopilot)", f"uav {uav.id}", link.url, str(exc)) from None
    for warning in warnings:
        log.warning("%s", warning)


def measure_planning(planner: Any, mission: Mission, uav_id: str) -> float:
    """Host seconds one table takes on this computer (from the mission's start, before the
    team gathers: members enter the first epoch together, and it allows for this speed)."""
    t0 = time.monotonic()
    planner.table(
        uav_id,
        initial_starts(mission)[uav_id],
        [t.id for t in mission.targets],
        Threats.of(Threats.known_of(mission)),
        t_propose_s=0.0,
        visited=[],
    )
    return time.monotonic() - t0


def _open_log(args: argparse.Namespace, uav_id: str) -> Any:
    if args.out is None:
        return None
    from companion.log import MissionLog

    path = args.out / "rrd" / f"{uav_id}.rrd"
    path.parent.mkdir(parents=True, exist_ok=True)
    return MissionLog(path, recording_id=args.recording_id or f"fly-{uav_id}", process_name=uav_id)


def _stop_on_signals(agent: Agent) -> None:
    """SIGTERM / SIGINT end the mission cleanly: the agent stops, hands back, reports."""
    if threading.current_thread() is not threading.main_thread():
        return

    def stop(signum: int, _frame: types.FrameType | None) -> None:
        agent.request_stop(f"signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
