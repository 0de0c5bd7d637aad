"""``companion sensor MISSION``: the simulated pop-up threat sensor, as a service beside the SITL.

The mission's ``[[popup_threat]]`` s are the simulated world's truth; no companion reads them.
This service watches the vehicles' published states and reports each pop-up the first time
a vehicle comes within its detection radius, exactly as a real sensor (or a ground station)
would report it, so pop-ups work the same with the bundled SITL and with autopilots whose
simulator we do not own (ArduPlane SITL, PX4 SITL).

Contract
--------
Options::

    MISSION                   mission TOML (its id is the key space root; its pop-ups the truth)
    --source-id ID            the sender id of the reports (default "sensor"); the companions
                              accept it (``companion fly --threat-source``, default "sensor")
    --out DIR                 write DIR/sensor.json (detections so far; rewritten on each)
    --max-wall-s S            stop after S host seconds (default: no limit)
    --zenoh-*                 the Zenoh session, as ``companion fly`` (companion.comms.config)

Takes: :class:`~companion.comms.messages.PoseMsg` on ``coop/<mission>/pose/<uav>`` (the
position samples, at least one per mission second) and
:class:`~companion.comms.messages.StateMsg` on ``coop/<mission>/state/<uav>`` (the status,
about 1 Hz, with its ``phase``) from the mission's vehicles (``t_s`` mission seconds,
``east_m`` / ``north_m`` ENU metres from the mission home); a sample not later than the
vehicle's previous one is ignored, a state without a position is only looked at for its
``phase``. The bus drops
(and logs) a message of an unknown sender, another mission or a malformed body.

Sends: one :class:`~companion.comms.messages.ThreatReport` per pop-up on
``coop/<mission>/threats/<popup id>`` (``uav`` = the source id, ``t_s`` = the mission time at
which the vehicle's track entered the detection circle, interpolated between its two states,
position and radii from the mission). Reports are retained and served to a vehicle that asks
later (``CoopBus.fetch``).

Membership: the service is not a vehicle. Its bus runs in monitor mode (no liveliness token),
so no vehicle ever counts it as a team member.

Ends (exit 0): SIGTERM or SIGINT; every vehicle of the mission published a final phase
(``complete``, ``stopped``, ``failed``: the mission is over); ``--max-wall-s``. Exit 2: bad
input (mission file, options, a source id that is a vehicle id).

``DIR/sensor.json``::

    {"mission", "source", "ended": str | null,
     "popups": {P: {"detected": bool, "observer": UAV | null, "t_s": float | null,
                    "vehicle_m": [east_m, north_m] | null, "range_m": float | null,
                    "position_m": [east_m, north_m], "detect_radius_m", "lethal_radius_m"}},
     "states_seen": {UAV: int}}
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import threading
import time
import types
from collections import Counter
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from companion.comms.bus import CoopBus
from companion.comms.messages import PoseMsg, StateMsg, ThreatReport
from companion.mission import Mission, MissionError, load_mission
from sim.threat_sensor import Detection, PopupSensor

__all__ = ["DEFAULT_SOURCE_ID", "FINAL_PHASES", "SensorService", "register", "run"]

log = logging.getLogger(__name__)

DEFAULT_SOURCE_ID = "sensor"
FINAL_PHASES = frozenset({"complete", "stopped", "failed"})
_WAIT_S = 0.2  # longest host wait between looks at the stop flag


class SensorService:
    """The pop-up sensor over a monitor-mode :class:`CoopBus` (see the module docstring).

    Parameters
    ----------
    bus : CoopBus
        Opened with ``member=False`` and ``uav`` = the source id; closed by the caller.
    mission : Mission
        Its pop-ups are what the sensor can detect.
    out_path : Path, optional
        Where to (re)write the detections file after each detection and at the end.
    """

    def __init__(self, bus: CoopBus, mission: Mission, *, out_path: Path | None = None) -> None:
        if bus.member:
            raise ValueError("the sensor's bus must be a monitor (member=False)")
        self.bus = bus
        self.mission = mission
        self.out_path = out_path
        self._popups = {
            pid: p for pid, p in zip(mission.popup_ids(), mission.popup_threats, strict=True)
        }
        self.sensor = PopupSensor(
            (pid, (p.position_m[0], p.position_m[1]), p.detect_radius_m, p.lethal_radius_m)
            for pid, p in self._popups.items()
        )
        self.detections: dict[str, Detection] = {}
        self.states_seen: Counter[str] = Counter()
        self._phase: dict[str, str] = {}
        self.ended: str | None = None

    def handle(self, events: Iterable[Any]) -> list[ThreatReport]:
        """Feed bus events (states and poses; the rest is ignored); publish and return new
        reports."""
        sent = []
        for e in events:
            if isinstance(e, StateMsg | PoseMsg):
                sent += self._on_state(e)
        if sent:
            self.write()
        return sent

    def _on_state(self, s: StateMsg | PoseMsg) -> list[ThreatReport]:
        self.states_seen[s.uav] += 1
        if isinstance(s, StateMsg) and s.phase:
            self._phase[s.uav] = s.phase
        if s.east_m is None or s.north_m is None:
            return []
        out = []
        for det in self.sensor.observe(s.uav, s.t_s, s.east_m, s.north_m):
            self.detections[det.threat_id] = det
            log.info(
                "%s detected by %s at t=%.2f s from (%.0f, %.0f) m",
                det.threat_id,
                s.uav,
                det.t_s,
                *(det.vehicle_m or (math.nan, math.nan)),
            )
            out.append(
                self.bus.report_threat(
                    det.threat_id,
                    det.position_m,
                    lethal_radius_m=det.lethal_radius_m,
                    detect_radius_m=self._popups[det.threat_id].detect_radius_m,
                    t_s=det.t_s,
                )
            )
        return out

    def mission_over(self) -> bool:
        """True once every vehicle of the mission published a final phase."""
        return all(self._phase.get(u.id) in FINAL_PHASES for u in self.mission.uavs)

    def run(self, stop: threading.Event, *, max_wall_s: float | None = None) -> str:
        """Serve until ``stop`` is set, the mission is over or ``max_wall_s``; the reason."""
        t_end = math.inf if max_wall_s is None else time.monotonic() + max_wall_s
        self.write()
        while True:
            if stop.is_set():
                reason = "stopped"
            elif self.mission_over():
                reason = "mission over"
            elif time.monotonic() > t_end:
                reason = f"--max-wall-s {max_wall_s:g}"
            else:
                self.handle(self.bus.wait_events(self.bus.clock.now() + _WAIT_S))
                continue
            self.ended = reason
            self.write()
            return reason

    def summary(self) -> dict[str, Any]:
        """The detections file's document (module docstring)."""
        popups = {}
        for pid, p in self._popups.items():
            d = self.detections.get(pid)
            popups[pid] = {
                "detected": d is not None,
                "observer": None if d is None else d.observer,
                "t_s": None if d is None else d.t_s,
                "vehicle_m": None if d is None or d.vehicle_m is None else list(d.vehicle_m),
                "range_m": None if d is None else d.range_m,
                "position_m": list(p.position_m),
                "detect_radius_m": p.detect_radius_m,
                "lethal_radius_m": p.lethal_radius_m,
            }
        return {
            "mission": self.mission.name,
            "source": self.bus.uav,
            "ended": self.ended,
            "popups": popups,
            "states_seen": dict(sorted(self.states_seen.items())),
        }

    def write(self) -> None:
        if self.out_path is None:
            return
        from companion.files import write_json_atomic

        try:
            write_json_atomic(self.out_path, self.summary(), indent=1, allow_nan=False)
        except OSError:
            log.exception("could not write %s", self.out_path)


# -- CLI -------------------------------------------------------------------------------------
def register(sub: Any) -> None:
    """Add the ``sensor`` subcommand to the ``companion`` CLI."""
    from companion.comms.config import add_zenoh_arguments

    p = sub.add_parser(
        "sensor",
        help="the simulated pop-up sensor: report pop-ups from the vehicles' states",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("mission", type=Path, help="mission TOML file (its pop-ups are the truth)")
    p.add_argument("--source-id", default=DEFAULT_SOURCE_ID, metavar="ID")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="write DIR/sensor.json")
    p.add_argument("--max-wall-s", type=float, default=None, metavar="S")
    add_zenoh_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``companion sensor`` (exit code)."""
    from companion.comms.bus import MonotonicClock
    from companion.comms.config import zenoh_config

    mission = load_mission(args.mission)
    ids = [u.id for u in mission.uavs]
    try:
        config = zenoh_config(args)
        if args.source_id in ids:
            raise ValueError(f"--source-id {args.source_id!r} is a vehicle of the mission")
        bus = CoopBus.open(
            config, mission.name, args.source_id, ids, MonotonicClock(), member=False
        )
    except ValueError as exc:
        raise MissionError("(command line)", "--source-id / --zenoh-*", None, str(exc)) from None
    out = None if args.out is None else Path(args.out) / "sensor.json"
    stop = threading.Event()
    try:
        service = SensorService(bus, mission, out_path=out)
        log.info("sensor %s: %d pop-ups of %s", args.source_id, len(mission.popup_threats), ids)
        with _stop_on_signals(stop):
            reason = service.run(stop, max_wall_s=args.max_wall_s)
    finally:
        bus.close()
    found = {p: d.observer for p, d in sorted(service.detections.items())}
    print(f"companion sensor: {reason}; detected {found or 'nothing'}", flush=True)
    return 0


@contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """SIGTERM / SIGINT set ``stop`` (the loop ends within a fraction of a second)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(_signum: int, _frame: types.FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
