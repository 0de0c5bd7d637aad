"""The per-vehicle companion: a state machine wiring the paper's blocks to MAVLink and the team.

Contract
--------
One :class:`Agent` per vehicle. It takes

- a *link* to its autopilot (``companion.link``): telemetry states, the mission clock (the
  autopilot's time, so SITL speed-up needs no special case) and a setpoint stream;
- a *channel* to its team (:class:`Channel`): :class:`SoloChannel` plans alone, the Zenoh
  channel (``companion.comms``) negotiates with the other vehicles;
- an optional rerun log (``companion.log``) and an output folder for its report.

and flies the mission (the paper's Fig. 2 for one UAV):

1. *link up*: wait for the autopilot, arm / take off / enter the guided mode of its flavour;
2. *epoch* ``n``: from where its reference will be at the epoch start ``t_e``, plan k-best paths
   to every open target, publish its (median length, median threat) table, compute the team's
   assignment G* from every live member's table, publish its team's coordination function,
   compute TOT*, and switch its reference to the TG trajectory at ``t_e`` (no jump: the new
   trajectory starts at the old reference's state at ``t_e``);
3. *watch*: stream setpoints, run the pop-up sensor on its own telemetry, detect the crossing
   of its target's radar boundary (interpolated between telemetry samples);
4. *events* start epoch ``n + 1``: a pop-up threat (its own or reported), a target reached by
   its team, a vehicle joining or lost;
5. *done* when every target is visited or nothing reachable is left: hold (loiter) and write
   the report.

Rules
-----
- Epoch start: every table proposes ``t_e = t_event + lead``; the epoch starts at the largest
  proposal among the tables used, so all members agree on it (TOTs are then absolute times).
  ``lead`` is ``lead_s``, longer when recent epochs took longer to agree (``_planning_s``).
- Never a switch in the past: a plan agreed after its start is flown from where the
  reference is when it arrives, on the same path, to the same TOT* (``late_trajectory``);
  when that cannot make TOT*, the vehicle holds and the team plans again.
- Commitment: a vehicle whose team's TOT is less than ``commit_s`` after the new epoch's start
  keeps its target, path and TOT (its table says so, and its target leaves the auction).
- A target is visited when the first member of its team crosses the radar boundary.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from companion.epoch.pipeline import (
    CostTable,
    EpochPlanner,
    MemberCandidates,
    TeamMessage,
    Threats,
    compute_team,
    epoch_start,
)
from companion.epoch.plan import TeamResult, VehicleStart
from companion.geometry import heading_rad_to_compass_deg
from companion.mission import Mission
from companion.trajectory import Setpoint
from companion.vehicle.events import TeamEvent
from companion.vehicle.reference import Orbit, Reference
from sim.threat_sensor import Detection, PopupSensor

__all__ = [
    "Agent",
    "AgentConfig",
    "Channel",
    "CostTable",
    "EpochOutcome",
    "SoloChannel",
    "TeamEvent",
    "TeamMessage",
]

log = logging.getLogger(__name__)


# -- the team channel -----------------------------------------------------------------------

AssignmentFn = Callable[[Mapping[str, CostTable]], Mapping[str, str | None]]
TeamMessageFn = Callable[[dict[str, str | None], Mapping[str, CostTable]], TeamMessage | None]
TotFn = Callable[[str, Mapping[str, TeamMessage]], Any]


@dataclass(frozen=True)
class EpochOutcome:
    """What a channel returns for one epoch (the comms negotiator's result, or a solo one)."""

    epoch: int
    tables: dict[str, CostTable]
    assignment: dict[str, str | None]
    agreed: bool
    target: str | None = None
    cfs: dict[str, TeamMessage] = field(default_factory=dict)
    tot: Any = None
    tot_failure: str | None = None
    detail: str = ""


class Channel(Protocol):
    """How a vehicle reaches its team. ``run_epoch`` blocks until the epoch is decided.

    The planning is passed in as pure, deterministic functions; the channel's job is that
    every member computes them on the same inputs (see ``companion.comms.negotiate``).
    """

    def gather(self, expected: Iterable[str], timeout_s: float) -> tuple[str, ...]: ...

    def next_epoch(self, at_least: int) -> int: ...

    def run_epoch(
        self,
        epoch: int,
        table: CostTable,
        compute_assignment: AssignmentFn,
        make_team_message: TeamMessageFn,
        compute_tot: TotFn,
    ) -> EpochOutcome: ...

    def publish_event(self, event: TeamEvent) -> None: ...

    def poll_events(self) -> list[TeamEvent]: ...

    def publish_status(self, status: dict[str, Any]) -> None: ...

    def close(self) -> None: ...


class SoloChannel:
    """A team of one: no network. The vehicle's own table and team message are the team's."""

    def __init__(self, uav_id: str) -> None:
        self._uav = uav_id

    def gather(self, expected: Iterable[str], timeout_s: float) -> tuple[str, ...]:
        return (self._uav,)

    def next_epoch(self, at_least: int) -> int:
        return at_least

    def run_epoch(
        self,
        epoch: int,
        table: CostTable,
        compute_assignment: AssignmentFn,
        make_team_message: TeamMessageFn,
        compute_tot: TotFn,
    ) -> EpochOutcome:
        tables = {self._uav: table}
        assignment = dict(compute_assignment(tables))
        target = assignment.get(self._uav)
        out = EpochOutcome(epoch, tables, assignment, True, target)
        if target is None:
            return out
        msg = make_team_message(assignment, tables)
        if msg is None:
            return out
        cfs = {self._uav: msg}
        try:
            tot = compute_tot(target, cfs)
        except Exception as exc:  # the same failure a team would agree on
            return EpochOutcome(epoch, tables, assignment, True, target, cfs, None, str(exc))
        return EpochOutcome(epoch, tables, assignment, True, target, cfs, tot)

    def publish_event(self, event: TeamEvent) -> None:
        pass

    def poll_events(self) -> list[TeamEvent]:
        return []

    def publish_status(self, status: dict[str, Any]) -> None:
        pass

    def close(self) -> None:
        pass


# -- the agent ------------------------------------------------------------------------------


@dataclass
class AgentConfig:
    mission: Mission
    uav_id: str
    out_dir: Path | None = None
    lead_s: float = 5.0  # epoch start after its triggering event (mission seconds)
    commit_s: float = 30.0  # keep the plan when the team's TOT is this close
    max_mission_s: float = 7200.0
    telemetry_timeout_s: float = 10.0  # wall seconds without telemetry => give up
    poll_s: float = 0.01  # wall seconds between looks at the link's latest state
    gather_s: float = 15.0  # wall seconds to wait for the whole team before the first epoch


@dataclass
class _Track:
    t_s: list[float] = field(default_factory=list)
    east_m: list[float] = field(default_factory=list)
    north_m: list[float] = field(default_factory=list)
    heading_rad: list[float] = field(default_factory=list)
    ref_east_m: list[float] = field(default_factory=list)  # the reference at the same times
    ref_north_m: list[float] = field(default_factory=list)


class Agent:
    """One vehicle's companion process (see the module docstring)."""

    def __init__(
        self,
        config: AgentConfig,
        link: Any,
        channel: Channel,
        mission_log: Any | None = None,
    ) -> None:
        self.cfg = config
        self.mission = config.mission
        self.me = config.uav_id
        self.uav = self.mission.uav(self.me)
        self.link = link
        self.channel = channel
        self.rr = mission_log
        self.planner = EpochPlanner(self.mission)
        self.threats: dict[str, tuple[tuple[float, float], float]] = {
            tid: ((float(t.position_m[0]), float(t.position_m[1])), t.lethal_radius_m)
            for tid, t in zip(self.mission.threat_ids(), self.mission.threats, strict=True)
        }
        self.sensor = PopupSensor(
            (pid, (p.position_m[0], p.position_m[1]), p.detect_radius_m, p.lethal_radius_m)
            for pid, p in zip(self.mission.popup_ids(), self.mission.popup_threats, strict=True)
        )
        self.visited: dict[str, float] = {}
        self.arrivals: dict[str, float] = {}
        self.epoch = 0
        self.reference: Reference | None = None
        self._legs: list[tuple[float, str | None, float | None]] = []  # (t_start, target, tot)
        self.team_members: tuple[str, ...] = ()
        self.members_used: tuple[str, ...] = ()
        self.teams_log: list[dict[str, Any]] = []
        self.epochs_log: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self.pending: list[TeamEvent] = []
        self.track = _Track()
        self.max_cmd_turn_rate = 0.0
        self._pose: dict[str, float] = {}
        self._xte: list[float] = []  # |cross-track error| samples (m), from the link
        self.replans = 0
        # planning-to-agreement times of the last epochs (mission s): see _planning_s
        self._plan_costs_s: collections.deque[float] = collections.deque(maxlen=3)
        self.status = "starting"
        self.reason = ""
        self._last_status_wall = 0.0
        self._last_track_t = -math.inf
        self._prev_pos: tuple[float, float, float] | None = None
        self._done = False
        self._last_state_t = -math.inf
        self._stop_reason: str | None = None

    # -- legs: which target the reference flies to, from when ---------------------------------
    def _leg_at(self, t_s: float) -> tuple[str | None, float | None]:
        """(target, TOT) of the reference piece flown at mission time ``t_s``."""
        for t0, target, tot in reversed(self._legs):
            if t0 <= t_s:
                return target, tot
        return None, None

    @property
    def target(self) -> str | None:
        """The target of the latest plan (it may start flying only at its epoch's start)."""
        return self._legs[-1][1] if self._legs else None

    @property
    def tot_s(self) -> float | None:
        return self._legs[-1][2] if self._legs else None

    # -- public ---------------------------------------------------------------------------
    def run(self) -> int:
        """Fly the mission; returns 0 when every target was visited, 1 otherwise."""
        try:
            self._event("start", uav=self.me)
            self.link.wait_ready(self.cfg.telemetry_timeout_s)
            self._reset_reference(self._wait_state())
            self.link.arm_and_start(self._setpoint, altitude_m=self.uav.altitude_m)
            state = self._wait_state()
            self._reset_reference(state)  # take-off may have moved the vehicle
            self._event("guided", flavour=str(self.link.flavour), t_s=state.t_s)
            team = self.channel.gather([u.id for u in self.mission.uavs], self.cfg.gather_s)
            self.channel.poll_events()  # the members already up are no news
            self._event("team", members=list(team))
            t_first = self._synchronise(self._wait_state().t_s) if len(team) > 1 else None
            self._replan(self._wait_state().t_s, "initial", t_start=t_first)
            while not self._done:
                self._tick()
            return 0 if self.status == "complete" else 1
        except Exception as exc:  # report, then hand back to the autopilot
            log.exception("agent %s failed", self.me)
            self.status, self.reason = "failed", f"{type(exc).__name__}: {exc}"
            self._event("failed", reason=self.reason)
            return 1
        finally:
            self._finish()

    def request_stop(self, reason: str) -> None:
        """Ask the loop to end (thread- and signal-safe): the vehicle is handed back."""
        self._stop_reason = reason

    def _reset_reference(self, state: Any) -> None:
        """Hold where the vehicle is (an orbit from its state) until a plan says otherwise:
        waiting for the team must not carry it away from where it will be planned from."""
        self.reference = Reference(
            state.t_s,
            self._hold_orbit(
                state.east_m, state.north_m, state.heading_rad, self._cruise_speed(state)
            ),
        )

    def _hold_orbit(self, east_m: float, north_m: float, heading_rad: float, v: float) -> Orbit:
        """A hold circle entered from this state, turning to the side that keeps it farther
        from the known threats (the one with the larger lethal margin)."""
        c = self.mission.trajectory.turn_rate_margin * self.uav.turn_rate_max_rad_s
        r = v / c
        best, best_margin = c, -math.inf
        for w in (c, -c):
            side = 1.0 if w > 0 else -1.0  # centre to the left for a left (CCW) turn
            ce = east_m - side * r * math.sin(heading_rad)
            cn = north_m + side * r * math.cos(heading_rad)
            margin = min(
                (
                    math.hypot(ce - p[0], cn - p[1]) - r - lethal
                    for p, lethal in self.threats.values()
                ),
                default=math.inf,
            )
            if margin > best_margin:
                best, best_margin = w, margin
        return Orbit(east_m, north_m, heading_rad, v, best)

    # -- the loop -------------------------------------------------------------------------
    def _wait_state(self) -> Any:
        """The next telemetry state newer than the last one seen (polls the link's latest)."""
        deadline = time.monotonic() + self.cfg.telemetry_timeout_s
        while time.monotonic() < deadline:
            state = self.link.state
            if state is not None and state.t_s > self._last_state_t:
                self._last_state_t = state.t_s
                return state
            time.sleep(self.cfg.poll_s)
        raise TimeoutError(f"no telemetry from the autopilot for {self.cfg.telemetry_timeout_s} s")

    def _wait_states(self) -> list[Any]:
        """Every telemetry state newer than the last one seen, oldest first (at least one).

        An epoch's planning blocks the loop for a while (a second of wall time is 20 s of
        flight at speed-up 20): the states received meanwhile are replayed from the link's
        history, so a boundary crossed (and left again in a hold orbit) or a pop-up passed
        within its detection radius during that time is still seen, at its own time.
        """
        since = self._last_state_t
        latest = self._wait_state()
        replay = getattr(self.link, "states_since", None)  # links without a history: latest
        states = [s for s in replay(since) if s.t_s <= latest.t_s] if replay else []
        return states or [latest]

    def _cruise_speed(self, state: Any) -> float:
        v = float(getattr(state, "ground_speed_mps", 0.0) or 0.0)
        return float(np.clip(v, self.uav.speed_min_mps, self.uav.speed_max_mps))

    def _tick(self) -> None:
        if self._stop_reason is not None:
            self._complete(f"stopped: {self._stop_reason}", ok=False)
            return
        self._drain_link_events()
        if self._done:
            return
        states = self._wait_states()  # every state since the last look, planning or not
        for state in states:
            self._record(state)
            for det in self.sensor.update(state.t_s, state.east_m, state.north_m):
                self._on_detection(det)
            self._check_arrival(state)
        now = states[-1].t_s
        events = self.channel.poll_events() + self.pending
        self.pending = []
        triggers = [e for e in events if self._apply_event(e)]
        if self._all_visited():  # nothing left to plan; finish the own crossing, if due
            if not self._crossing_due(now):
                self._complete("every target visited")
            self._write_status(now)
            return
        if triggers:
            t_event = max(e.t_s for e in triggers)
            self._replan(t_event, ",".join(sorted({e.kind for e in triggers})))
        if now - self.track.t_s[0] > self.cfg.max_mission_s:
            self._complete(f"mission time limit {self.cfg.max_mission_s} s", ok=False)
        self._write_status(now)

    def _drain_link_events(self) -> None:
        """Log the link's events; the autopilot leaving the companion's mode ends the flight.

        CONTROL_LOST is a pilot taking over or the autopilot's own failsafe: the companion
        never fights it. This vehicle leaves the mission (its team replans without it).
        """
        while not self.link.events.empty():
            ev = self.link.events.get_nowait()
            kind = str(getattr(ev.kind, "value", ev.kind))
            self._event(f"link_{kind}", detail=str(ev.detail), t_s=ev.t_s)
            if kind == "control_lost" and not self._done:
                self._complete(f"autopilot took control back: {ev.detail}", ok=False)
            elif kind == "link_restored":  # the plan's timing was lost with the link: replan
                self.pending.append(TeamEvent("retry", -math.inf, self.me))

    def _record(self, state: Any) -> None:
        self._pose = {
            "east_m": state.east_m,
            "north_m": state.north_m,
            "heading_rad": state.heading_rad,
            "speed_mps": state.ground_speed_mps,
        }
        tracking = getattr(self.link, "tracking", None)
        if tracking is not None:
            self._xte.append(abs(float(tracking.cross_track_m)))
        if state.t_s - self._last_track_t >= 0.5:
            self.track.t_s.append(state.t_s)
            self.track.east_m.append(state.east_m)
            self.track.north_m.append(state.north_m)
            self.track.heading_rad.append(state.heading_rad)
            self._last_track_t = state.t_s
            if self.reference is not None:
                ref = self.reference.at(state.t_s)
                self.track.ref_east_m.append(ref.east_m)
                self.track.ref_north_m.append(ref.north_m)
            if self.rr is not None and self.reference is not None:
                xte = math.hypot(ref.east_m - state.east_m, ref.north_m - state.north_m)
                self.rr.pose(self.me, state.t_s, state.east_m, state.north_m, state.heading_rad)
                self.rr.scalars(
                    self.me,
                    state.t_s,
                    tracking_error_m=xte,
                    turn_rate_cmd_deg_s=math.degrees(ref.turn_rate_rad_s),
                )

    def _setpoint(self, t_s: float) -> Setpoint | None:
        """The stream's source: the reference at mission time ``t_s``."""
        if self.reference is None:
            return None
        sp = self.reference.at(t_s)
        self.max_cmd_turn_rate = max(self.max_cmd_turn_rate, abs(sp.turn_rate_rad_s))
        return sp

    # -- events -----------------------------------------------------------------------------
    def _on_detection(self, det: Detection) -> None:
        event = TeamEvent("popup", det.t_s, det.threat_id, det.position_m, det.lethal_radius_m)
        self._event("popup_detected", threat=det.threat_id, range_m=det.range_m, t_s=det.t_s)
        self.channel.publish_event(event)
        self.pending.append(event)

    def _apply_event(self, e: TeamEvent) -> bool:
        """Fold an event into the vehicle's knowledge; True if it calls for a new epoch."""
        if e.kind == "popup":
            if e.subject in self.threats:
                return False
            assert e.position_m is not None
            self.threats[e.subject] = (e.position_m, e.lethal_radius_m)
            self.sensor.forget(e.subject)
            if self.rr is not None:
                self.rr.popup(e.subject, e.position_m, e.lethal_radius_m, e.t_s)
            return True
        if e.kind == "visited":
            if e.subject in self.visited:
                return False
            self.visited[e.subject] = e.t_s
            self._event("target_visited", target=e.subject, t_s=e.t_s)
            return True
        if e.kind in ("joined", "lost"):
            self._event(f"member_{e.kind}", uav=e.subject, t_s=e.t_s)
            was_in = e.subject in self.members_used
            return was_in != (e.kind == "joined")  # a change against the last epoch's team
        if e.kind == "epoch":  # the team moved on to a later epoch: join it
            return int(e.subject) > self.epoch
        return e.kind == "retry"

    def _check_arrival(self, state: Any) -> None:
        """Detect the crossing of the radar boundary of the target flown to right now."""
        prev = self._prev_pos
        self._prev_pos = (state.t_s, state.east_m, state.north_m)
        target, tot = self._leg_at(state.t_s)
        if target is None or target in self.arrivals or prev is None:
            return
        tgt = next(t for t in self.mission.targets if t.id == target)
        c = np.asarray(tgt.position_m, dtype=float)
        r = tgt.radar_radius_m
        if math.hypot(state.east_m - c[0], state.north_m - c[1]) > r:
            return
        d0 = math.hypot(prev[1] - c[0], prev[2] - c[1])
        s = 1.0 if d0 <= r else _crossing_fraction(prev[1:], (state.east_m, state.north_m), c, r)
        t_arr = prev[0] + s * (state.t_s - prev[0])
        self.arrivals[target] = t_arr
        if not self.track.t_s or self.track.t_s[-1] < state.t_s:
            self._last_track_t = -math.inf  # keep this sample, inside the circle, in the track
            self._record(state)
        err = t_arr - tot if tot is not None else math.nan
        self._event("arrival", target=target, t_s=t_arr, tot_s=tot, error_s=err)
        if self.rr is not None:
            self.rr.event(t_arr, f"{self.me} on {target}'s radar boundary, error {err:+.2f} s")
        if target not in self.visited:
            event = TeamEvent("visited", t_arr, target)
            self.channel.publish_event(event)
            self.pending.append(event)

    def _crossing_due(self, now: float) -> bool:
        """This vehicle's own crossing of its target's boundary is still to come (a team mate
        got there a fraction of a second earlier): wait for it, up to 30 s past TOT."""
        target, tot = self._leg_at(now)
        return (
            target is not None
            and target not in self.arrivals
            and tot is not None
            and (now < tot + 30.0)
        )

    def _all_visited(self) -> bool:
        return all(t.id in self.visited for t in self.mission.targets)

    # -- planning -------------------------------------------------------------------------
    def _committed(self, t_e: float) -> bool:
        """Commit rule: the team's TOT falls within ``commit_s`` after the epoch start and this
        vehicle has not crossed yet: it keeps its target, path and TOT. (A TOT before the
        epoch start is no commitment: the vehicle arrives on its old plan, then bids.)"""
        target, tot = self._leg_at(t_e)
        return (
            target is not None
            and tot is not None
            and target not in self.arrivals
            and t_e < tot < t_e + self.cfg.commit_s
        )

    def _rejoin_reference_if_lost(self) -> None:
        """Plan from the vehicle, not from a reference it no longer follows.

        Epochs plan from where the reference will be, which is where the vehicle is while it
        tracks it. After a link outage (the autopilot loitered on its own) or a long take-off
        it may be kilometres away: the reference then restarts from the vehicle's state.
        """
        state = self.link.state
        if state is None or self.reference is None:
            return
        ref = self.reference.at(state.t_s)
        gap = math.hypot(ref.east_m - state.east_m, ref.north_m - state.north_m)
        radius = self.uav.speed_max_mps / self.uav.turn_rate_max_rad_s
        if gap > max(2.0 * radius, 500.0):
            self._event("reference_reset", gap_m=gap, t_s=state.t_s)
            self._reset_reference(state)

    def _start_at(self, t_s: float) -> VehicleStart:
        assert self.reference is not None
        sp = self.reference.at(t_s)
        return VehicleStart((sp.east_m, sp.north_m), sp.heading_rad, sp.speed_mps)

    def _threats_m(self) -> np.ndarray:
        return np.array([p for p, _ in self.threats.values()], dtype=float).reshape(-1, 2)

    def _lethal_m(self) -> np.ndarray:
        return np.array([r for _, r in self.threats.values()], dtype=float)

    def _synchronise(self, now: float) -> float:
        """An empty epoch whose only outcome is a start time every member knows exactly.

        Vehicles come up seconds apart, so the first planning epoch would otherwise start from
        states each member took at a different time; the next epoch starts ``lead_s`` after the
        latest proposal of this one, and every member's table is then planned from there.
        """
        self.epoch = self.channel.next_epoch(self.epoch + 1)
        table = CostTable(
            uav=self.me,
            t_propose_s=now + self.cfg.lead_s,
            targets=[],
            median_length_m=[],
            median_threat=[],
            visited=[],
        )
        out = self.channel.run_epoch(
            self.epoch,
            table,
            lambda tables: dict.fromkeys(tables),
            lambda _a, _t: None,
            lambda _target, _cfs: None,
        )
        t_sync = epoch_start(out.tables) + self.cfg.lead_s
        self._event("synchronised", epoch=self.epoch, members=sorted(out.tables), t_first_s=t_sync)
        return t_sync

    def _planning_s(self) -> float:
        """Mission time to allow for planning an epoch: 1.5 times the longest of the last
        three epochs' (from the start of planning to the agreement; 0 before the first), at
        most three ``lead_s``. On a loaded or slow computer this exceeds ``lead_s``, and an
        epoch must not start before its plan can be agreed."""
        if not self._plan_costs_s:
            return 0.0
        return min(1.5 * max(self._plan_costs_s), 3.0 * self.cfg.lead_s)

    def _replan(self, t_event: float, why: str, t_start: float | None = None) -> None:
        """Run one epoch: plan, agree, and switch the reference at the agreed start.

        The start proposed is ``t_start`` when given, else the first point of a grid of
        ``lead_s / 4`` at least ``lead_s`` after the event: members reacting to one event (its
        time travels with it) propose the same start, so their tables and coordination
        functions are planned from the same instant; members reacting to a stale event (or a
        retry) from their own clocks mostly land on the same grid point too. Never earlier
        than the time planning has recently taken from now (:meth:`_planning_s`).
        """
        self.epoch = self.channel.next_epoch(self.epoch + 1)
        t_wall = time.perf_counter()
        m = self.mission
        now = self.link.clock.now()
        self._rejoin_reference_if_lost()
        q = self.cfg.lead_s
        base = t_event if math.isfinite(t_event) and t_event > now - q else now
        grid = q / 4.0
        if t_start is not None:
            t_event_grid = t_prop = t_start
        else:
            t_event_grid = math.ceil((base + q) / grid) * grid
            t_prop = max(t_event_grid, math.ceil((now + self._planning_s()) / grid) * grid)
        # the commit rule on the event's grid point, which every member reacting to the event
        # shares (their planning times, and so their proposals, may differ by a grid step: a
        # team would split, some members committed and the others re-bidding)
        committed = self._committed(t_event_grid)
        known = Threats.of(self.threats)
        targets = [t.id for t in m.targets if t.id not in self.visited]
        table = self.planner.table(
            self.me,
            self._start_at(t_prop),
            targets,
            known,
            t_propose_s=t_prop,
            visited=sorted(self.visited),
            committed_to=self._leg_at(t_prop)[0] if committed else None,
        )
        self._event("epoch", epoch=self.epoch, why=why, t_propose_s=t_prop, committed=committed)
        ctx: dict[str, Any] = {"teams": {}}

        def assignment_fn(tables: Mapping[str, CostTable]) -> dict[str, str | None]:
            return self.planner.assignment(dict(tables)).assigned

        def make_team_message(
            assignment: dict[str, str | None], tables: Mapping[str, CostTable]
        ) -> TeamMessage | None:
            mine = assignment.get(self.me)
            if committed or mine is None:
                return None
            out = self.planner.team_message(
                self.me, self._start_at(epoch_start(dict(tables))), mine, known
            )
            if out is None:  # no flyable candidate from the agreed start: abstain
                return None
            ctx["cands"] = out[1]
            return out[0]

        def tot_fn(target: str, cfs: Mapping[str, TeamMessage]) -> Any:
            team = self.planner.team(target, dict(cfs))
            ctx["teams"][target] = team
            if team.tot is None:
                raise RuntimeError(team.failure or f"no common TOT for {target}")
            return team.tot

        out = self.channel.run_epoch(self.epoch, table, assignment_fn, make_team_message, tot_fn)
        self._plan_costs_s.append(self.link.clock.now() - now)
        t_start = epoch_start(out.tables) if out.tables else t_prop
        assignment = out.assignment
        mine = assignment.get(self.me)
        self.members_used = tuple(sorted(out.tables))
        self.replans += 1 if self.epoch > 1 else 0
        late = self.link.clock.now() - t_start
        sp = self.reference.at(t_start) if self.reference is not None else None
        self.epochs_log.append(
            {
                "epoch": self.epoch,
                "t_start_s": t_start,
                "agreed": out.agreed,
                "members": list(self.members_used),
                "assignment": assignment,
                "tables_t_propose_s": {u: t.t_propose_s for u, t in out.tables.items()},
                "start": None
                if sp is None
                else {
                    "position_m": [sp.east_m, sp.north_m],
                    "heading_deg": heading_rad_to_compass_deg(sp.heading_rad),
                    "speed_mps": sp.speed_mps,
                },
                "visited": sorted(self.visited),
                "threats": sorted(self.threats),
            }
        )
        self._event(
            "plan",
            epoch=self.epoch,
            agreed=out.agreed,
            assignment=assignment,
            t_start_s=t_start,
            members=list(self.members_used),
            wall_s=time.perf_counter() - t_wall,
            late_s=late,
            detail=out.detail,
        )
        if late > 0:
            log.warning("%s: epoch %d agreed %.2f s after its start", self.me, self.epoch, late)
        if not out.agreed:  # never fly a disagreement: hold, and try again
            self._hold(t_start, f"epoch {self.epoch} not agreed: {out.detail}")
            self.pending.append(TeamEvent("retry", self.link.clock.now(), self.me))
            return
        if committed:
            return
        if not any(assignment.values()) and not self._all_visited():
            self._hold(t_start, "nothing reachable")
            self._complete("no open target is reachable by any vehicle", ok=False)
            return
        if mine is None or "cands" not in ctx:
            self._hold(t_start, "unassigned")
            return
        team = ctx["teams"].get(mine) or compute_team(m, mine, dict(out.cfs))
        if out.tot is None or team.tot is None:
            self._event("team_failed", target=mine, reason=out.tot_failure or team.failure)
            self._hold(t_start, f"no common TOT for {mine}")
            return
        self._fly(t_start, mine, team, ctx)

    def _fly(self, t_start: float, target: str, team: TeamResult, ctx: dict[str, Any]) -> None:
        """Switch the reference to this vehicle's part of the team's plan."""
        assert team.tot is not None and self.reference is not None
        m = self.mission
        cands: MemberCandidates = ctx["cands"]
        tot_abs = t_start + team.tot.tot_s
        t_switch = self._switch_time(t_start)
        if t_switch == t_start:
            traj = self.planner.trajectory(self.me, cands, team)
        else:  # agreed too late to start at the epoch's start: start now, arrive at TOT*
            late = self.planner.late_trajectory(
                self.me,
                cands,
                team,
                self._start_at(t_switch),
                t_switch - t_start,
                Threats.of(self.threats),
            )
            self._event(
                "late_start", epoch=self.epoch, delay_s=t_switch - t_start, flown=late is not None
            )
            if late is None:  # the team's TOT* is out of reach from here: hold, plan again
                self._hold(t_switch, f"epoch {self.epoch} agreed too late to make TOT*")
                self.pending.append(TeamEvent("retry", self.link.clock.now(), self.me))
                return
            traj = late
        self.reference.switch(t_switch, traj)
        # past the boundary, hold (turning away from threats) until the next plan, rather than
        # flying on straight into the defended area around the target
        end = traj.sample(traj.duration_s)
        self.reference.switch(
            t_switch + traj.duration_s,
            self._hold_orbit(end.east_m, end.north_m, end.heading_rad, end.speed_mps),
        )
        self._set_leg(t_switch, target, tot_abs)
        self.team_members = team.members
        choice = team.tot.choices[self.me]
        self.teams_log.append(
            {
                "epoch": self.epoch,
                "target": target,
                "members": list(team.members),
                "t_start_s": t_start,
                "t_switch_s": t_switch,
                "tot_s": tot_abs,
                "planned_length_m": float(traj.length_m),
                "path_length_m": float(traj.path_length_m),
                "speed_mps": float(traj.length_m / traj.duration_s),
                "orbits": int(choice.orbits),
                "k_used": int(team.k_used),
            }
        )
        if self.rr is not None:
            samples = traj.sample_array(1.0)
            wide = cands.wide[: m.planner.k]
            self.rr.candidates(self.me, target, [p.waypoints_m for p in wide], t_start)
            chosen = cands.boundary.waypoints[choice.candidate]
            self.rr.chosen_path(self.me, target, chosen, t_start)
            self.rr.trajectory(self.me, samples["east_m"], samples["north_m"], t_switch)
            self.rr.team(
                target,
                list(team.members),
                tot_abs,
                {u: [list(s) for s in f.segments] for u, f in team.functions.items()},
                t_start,
            )
            self.rr.scalars(self.me, t_start, tot_s=tot_abs)

    def _set_leg(self, t_start: float, target: str | None, tot_s: float | None) -> None:
        self._legs = [leg for leg in self._legs if leg[0] < t_start]
        self._legs.append((t_start, target, tot_s))

    def _switch_time(self, t_start: float) -> float:
        """When the reference can switch to a plan for ``t_start``: at ``t_start`` itself, or,
        when that is (nearly) past, a guard of a tenth of ``lead_s`` from now. A switch in
        the past would move the reference back in time, away from the vehicle that flew on."""
        guard = 0.1 * self.cfg.lead_s
        return max(t_start, self.link.clock.now() + guard)

    def _hold(self, t_start: float, why: str) -> None:
        """Orbit where the reference will be at ``t_start`` (no target for now; never in the
        past: see :meth:`_switch_time`)."""
        assert self.reference is not None
        t_start = self._switch_time(t_start)
        sp = self.reference.at(t_start)
        self.reference.switch(
            t_start,
            self._hold_orbit(sp.east_m, sp.north_m, sp.heading_rad, self.uav.speed_min_mps),
        )
        self._set_leg(t_start, None, None)
        self.team_members = ()
        self._event("hold", why=why, t_s=t_start)

    # -- reporting ------------------------------------------------------------------------
    def _event(self, kind: str, **fields: Any) -> None:
        t = fields.pop("t_s", None)
        if t is None:
            try:
                t = self.link.clock.now()
            except Exception:  # the clock may not be synced yet
                t = math.nan
        entry = {"t_s": float(t), "kind": kind, "uav": self.me, **fields}
        self.events.append(entry)
        log.info("%s %s %s", self.me, kind, fields)

    def _complete(self, reason: str, ok: bool = True) -> None:
        self.status = "complete" if ok else "stopped"
        self.reason = reason
        self._event("done", reason=reason)
        self._done = True

    def _write_status(self, now: float, force: bool = False) -> None:
        wall = time.monotonic()
        if not force and wall - self._last_status_wall < 1.0:
            return
        self._last_status_wall = wall
        status = {
            "t_s": now,
            "phase": self.status if self._done else ("flying" if self.target else "holding"),
            "epoch": self.epoch,
            "target": self.target,
            "tot_s": self.tot_s,
            "targets_done": sorted(self.visited),
            "visited": dict(self.visited),
            **self._pose,
        }
        self.channel.publish_status(status)
        if self.cfg.out_dir is not None:
            _write_json(self.cfg.out_dir / "vehicles" / f"{self.me}.status.json", status)

    def report(self) -> dict[str, Any]:
        """The per-vehicle report (schema in ``companion/run/report.py``)."""
        return {
            "uav": self.me,
            "status": self.status,
            "reason": self.reason,
            "events": self.events,
            "teams": self.teams_log,
            "epoch_log": self.epochs_log,
            "arrivals_s": self.arrivals,
            "visited_s": self.visited,
            "track": {
                "t_s": self.track.t_s,
                "east_m": self.track.east_m,
                "north_m": self.track.north_m,
                "heading_rad": self.track.heading_rad,
                "ref_east_m": self.track.ref_east_m,
                "ref_north_m": self.track.ref_north_m,
            },
            "commanded_turn_rate_max_deg_s": math.degrees(self.max_cmd_turn_rate),
            "turn_rate_limit_deg_s": self.uav.turn_rate_max_deg_s,
            "popups_known": {
                k: list(v[0]) for k, v in self.threats.items() if k in self.mission.popup_ids()
            },
            "replans": self.replans,
            "epochs": self.epoch,
            "tracking": {
                "cross_track_max_m": max(self._xte, default=0.0),
                "cross_track_rms_m": float(np.sqrt(np.mean(np.square(self._xte))))
                if self._xte
                else 0.0,
            },
        }

    def _finish(self) -> None:
        try:
            self.link.stop_stream(loiter=True)
        except Exception:
            log.exception("%s: could not hand back to the autopilot", self.me)
        if self.cfg.out_dir is not None:
            try:
                now = self.link.clock.now()
            except Exception:
                now = math.nan
            self._write_status(now, force=True)
            _write_json(self.cfg.out_dir / "vehicles" / f"{self.me}.json", self.report())


def _crossing_fraction(p0: Sequence[float], p1: Sequence[float], c: np.ndarray, r: float) -> float:
    """Fraction along p0 -> p1 where the segment enters the circle (p0 outside, p1 inside)."""
    d = np.asarray(p1, dtype=float) - np.asarray(p0, dtype=float)
    f = np.asarray(p0, dtype=float) - c
    a, b, cc = float(d @ d), 2.0 * float(f @ d), float(f @ f) - r * r
    if a == 0.0:
        return 1.0
    disc = max(b * b - 4.0 * a * cc, 0.0)
    return float(np.clip((-b - math.sqrt(disc)) / (2.0 * a), 0.0, 1.0))


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, default=_json_default)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)
