"""The per-vehicle companion: the vehicle's life cycle as a small state machine.

Contract
--------
One :class:`Agent` per vehicle. It takes

- a *link* to its autopilot (``companion.link``): telemetry states, the mission clock (the
  autopilot's time, so SITL speed-up needs no special case) and the setpoint stream, which
  samples the agent's :class:`~companion.vehicle.reference.Reference` on the link's thread;
- a *channel* to its team (:mod:`companion.vehicle.channel`): solo, or Zenoh;
- a *planner* (:mod:`companion.vehicle.worker`): the epoch pipeline, by default in a worker
  process of its own, so that planning never delays a setpoint;
- an optional rerun log (``companion.log``) and an output folder for its report.

The life cycle (the paper's Fig. 2 for one UAV), one method per state, each returning the
next state; the transitions allowed are :data:`TRANSITIONS`, in one place:

- ``STARTING``: wait for the autopilot, arm / take off / enter its guided mode, gather the
  team and agree the first epoch's start;
- ``PLANNING``: run one epoch (:mod:`companion.vehicle.planning`: plan, negotiate, decide)
  and apply its decision to the reference: fly the team's plan, hold, or finish;
- ``FLYING`` / ``HOLDING``: watch the telemetry (every state, also those received while
  planning: arrivals on the radar boundary, interpolated) and the team's events (pop-up
  reports, visits, members joined or lost, a later epoch); an event that calls for it
  starts ``PLANNING``;
- ``DONE``: every target visited, nothing reachable, the autopilot took control back, a
  stop was asked for, or the mission's time ran out; the vehicle is handed back (loiter)
  and the report written.

A fault in planning (an exception in a stage, a worker that died) never ends a flight: it
is logged with the epoch's inputs, the vehicle holds clear of the threats it knows, and the
team plans again.

Rules
-----
- Epoch start and the commit rule: :mod:`companion.vehicle.planning`.
- Never a switch in the past: a plan agreed after its start is flown from where the
  reference is when it arrives, on the same path, to the same TOT*
  (``EpochPlanner.late_trajectory``); when that cannot make TOT*, the vehicle holds and the
  team plans again.
- A team without a common TOT holds and plans again at once, its members leaving that target
  out of their next tables (the target manager is told by what they bid).
- A target is visited when the first member of its team crosses the radar boundary.
- The companion knows only what a real one could: pop-up threats arrive as reports on the
  team channel (a sensor of any source), never from the mission file.
"""

from __future__ import annotations

import collections
import enum
import logging
import math
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.epoch.pipeline import CostTable, EpochPlanner, Threats, unreachable_targets
from companion.epoch.plan import (
    VehicleStart,
    egress_trajectory,
    start_clearance_m,
    wind_reserve_mps,
)
from companion.files import write_json_atomic
from companion.geometry import (
    circle_entry_time,
    clear_heading_deg,
    heading_rad_to_compass_deg,
    run_clearance_m,
)
from companion.link.sequences import TAKEOFF_RUN_M, is_airborne
from companion.mission import Mission
from companion.trajectory import Setpoint
from companion.vehicle.channel import Channel
from companion.vehicle.events import TeamEvent
from companion.vehicle.planning import (
    Decision,
    Egress,
    EpochWork,
    Finish,
    Fly,
    Hold,
    Keep,
    Proposal,
    Trigger,
    decide,
    propose,
)
from companion.vehicle.record import VehicleRecord
from companion.vehicle.reference import Orbit, Reference
from companion.vehicle.worker import Planner

__all__ = ["TRANSITIONS", "Agent", "AgentConfig", "Phase"]

log = logging.getLogger(__name__)

# how long past a TOT a vehicle's own crossing of that target's boundary is still looked for
# (a team mate got there first, or the next epoch's plan took over a fraction too early)
CROSSING_WAIT_S = 30.0


class Phase(enum.Enum):
    STARTING = "starting"
    PLANNING = "planning"
    FLYING = "flying"
    HOLDING = "holding"
    DONE = "done"


# the vehicle's life cycle: every transition the agent may take
TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    Phase.STARTING: frozenset({Phase.PLANNING, Phase.DONE}),
    Phase.PLANNING: frozenset({Phase.FLYING, Phase.HOLDING, Phase.DONE}),
    Phase.FLYING: frozenset({Phase.FLYING, Phase.PLANNING, Phase.HOLDING, Phase.DONE}),
    Phase.HOLDING: frozenset({Phase.HOLDING, Phase.PLANNING, Phase.FLYING, Phase.DONE}),
    Phase.DONE: frozenset(),
}


@dataclass
class AgentConfig:
    mission: Mission
    uav_id: str
    out_dir: Path | None = None
    lead_s: float = 5.0  # epoch start after its triggering event (mission seconds)
    commit_s: float = 30.0  # keep the plan when the team's TOT is this close
    max_mission_s: float = 7200.0
    telemetry_timeout_s: float = 10.0  # wall seconds without telemetry => give up
    poll_s: float = 0.01  # wall seconds between looks at a link's latest state (no wait_for)
    gather_s: float = 15.0  # wall seconds to wait for the whole team before the first epoch
    # host seconds one table took on this computer (measured before the team gathers): twice
    # that, in mission time, is the planning time the first epoch allows for
    planning_host_s: float | None = None


class Agent:
    """One vehicle's companion process (see the module docstring)."""

    def __init__(
        self,
        config: AgentConfig,
        link: Any,
        channel: Channel,
        mission_log: Any | None = None,
        planner: Planner | None = None,
    ) -> None:
        self.cfg = config
        self.mission = config.mission
        self.me = config.uav_id
        self.uav = self.mission.uav(self.me)
        self.link = link
        self.channel = channel
        self.rr = mission_log
        self.planner: Planner = planner if planner is not None else EpochPlanner(self.mission)
        self.threats = Threats.known_of(self.mission)
        self.visited: dict[str, float] = {}
        self.arrivals: dict[str, float] = {}
        self.epoch = 0
        self._wind_reserve_mps = 0.0  # this epoch's (_measure_wind)
        self._tas_per_eas = 1.0  # this epoch's, in a wind (_measure_wind)
        self._wind_en = (0.0, 0.0)  # this epoch's, in a wind (_measure_wind)
        self.reference: Reference | None = None
        self._legs: list[tuple[float, str | None, float | None]] = []  # (t_start, target, tot)
        self.team_members: tuple[str, ...] = ()
        self.members_used: tuple[str, ...] = ()
        self.record = VehicleRecord(self.me)
        self.pending: list[TeamEvent] = []
        self.replans = 0
        self.faults = 0
        # planning-to-agreement times of the last epochs (mission s): see _planning_s
        self._plan_costs_s: collections.deque[float] = collections.deque(maxlen=3)
        self.phase = Phase.STARTING
        self.status = "starting"
        self.reason = ""
        self._trigger: Trigger | None = None
        self._inputs: dict[str, Any] = {}  # the epoch's inputs, for a fault's log
        self._exclude: set[str] = set()  # targets left out of the next table (failed teams)
        self._pose: dict[str, float] = {}
        self._last_status_wall = 0.0
        self._prev_state: Any = None  # the telemetry state before the current one
        self._last_state_t = -math.inf
        self._stop_reason: str | None = None
        self._retry_at_s: float | None = None  # plan again then (the end of an egress)
        self._egresses = 0  # egress decisions in a row (a bound: see _egress)
        self._control_lost: str | None = None  # the autopilot took control back: why
        # the epoch's negotiation runs here while the loop keeps watching the telemetry
        self._epoch_thread = ThreadPoolExecutor(1, thread_name_prefix=f"epoch-{self.me}")

    # -- legs: which target the reference flies to, from when ---------------------------------
    def _leg_index(self, t_s: float) -> int | None:
        """Index in ``_legs`` of the reference piece flown at mission time ``t_s``."""
        for i in range(len(self._legs) - 1, -1, -1):
            if self._legs[i][0] <= t_s:
                return i
        return None

    def _leg_at(self, t_s: float) -> tuple[str | None, float | None]:
        """(target, TOT) of the reference piece flown at mission time ``t_s``."""
        i = self._leg_index(t_s)
        return (None, None) if i is None else self._legs[i][1:]

    @property
    def target(self) -> str | None:
        """The target of the latest plan (it may start flying only at its epoch's start)."""
        return self._legs[-1][1] if self._legs else None

    @property
    def tot_s(self) -> float | None:
        return self._legs[-1][2] if self._legs else None

    # -- the state machine --------------------------------------------------------------------
    def run(self) -> int:
        """Fly the mission; returns 0 when every target was visited, 1 otherwise."""
        states: dict[Phase, Callable[[], Phase]] = {
            Phase.STARTING: self._starting,
            Phase.PLANNING: self._planning,
            Phase.FLYING: self._watching,
            Phase.HOLDING: self._watching,
        }
        try:
            while self.phase is not Phase.DONE:
                self._go(states[self.phase]())
            return 0 if self.status == "complete" else 1
        except Exception as exc:  # a fault outside planning: report, then hand back
            log.exception("agent %s failed", self.me)
            self.status, self.reason = "failed", f"{type(exc).__name__}: {exc}"
            self._event("failed", reason=self.reason)
            self.phase = Phase.DONE
            return 1
        finally:
            self._finish()

    def _go(self, nxt: Phase) -> None:
        if nxt not in TRANSITIONS[self.phase]:
            raise RuntimeError(f"no transition {self.phase.value} -> {nxt.value}")
        if nxt is not self.phase and nxt is not Phase.PLANNING:
            log.debug("%s: %s -> %s", self.me, self.phase.value, nxt.value)
        self.phase = nxt

    def request_stop(self, reason: str) -> None:
        """Ask the loop to end (thread- and signal-safe): the vehicle is handed back."""
        self._stop_reason = reason

    def _starting(self) -> Phase:
        """Link up, take off / guided mode, gather the team, agree the first start."""
        self._event("start", uav=self.me)
        self.link.wait_ready(self.cfg.telemetry_timeout_s)
        state = self._wait_state()
        self._reset_reference(state)
        if not is_airborne(self.link):
            self._check_takeoff_run(state)
        self.link.arm_and_start(self._setpoint, altitude_m=self.uav.altitude_m)
        state = self._wait_state()
        self._reset_reference(state)  # take-off may have moved the vehicle
        self._event("guided", flavour=str(self.link.flavour), t_s=state.t_s)
        team = self.channel.gather([u.id for u in self.mission.uavs], self.cfg.gather_s)
        self.channel.poll_events()  # the members already up are no news
        self._event("team", members=list(team))
        if self.cfg.planning_host_s is not None:  # one table, timed before the team gathered
            self._plan_costs_s.append(2.0 * self.cfg.planning_host_s * self.link.clock.rate)
        t_first = self._synchronise(self._wait_state().t_s) if len(team) > 1 else None
        self._trigger = Trigger(self._wait_state().t_s, "initial", t_first)
        return Phase.PLANNING

    def _check_takeoff_run(self, state: Any) -> None:
        """Warn (event ``takeoff_run``) when the autopilot's take-off, straight on the heading
        the vehicle stands on, would run into a known threat's keep-out before the companion
        steers: the take-off is the autopilot's, so all the companion can do is say so."""
        heading = heading_rad_to_compass_deg(state.heading_rad)
        keep_out = self.mission.keep_out_radii_m()
        gap = run_clearance_m((state.east_m, state.north_m), heading, TAKEOFF_RUN_M,
                              self.mission.threats_m(), keep_out)[0]
        if len(gap) and gap.min() <= 0.0:
            i = int(np.argmin(gap))
            clear = clear_heading_deg((state.east_m, state.north_m), heading, TAKEOFF_RUN_M,
                                      self.mission.threats_m(), keep_out)
            log.warning("%s: a take-off on heading %.0f deg runs into %s's keep-out (%.0f m) "
                        "within %.0f m; clear heading: %s", self.me, heading,
                        self.mission.threat_ids()[i], keep_out[i], TAKEOFF_RUN_M,
                        "none" if clear is None else f"{clear:g} deg")
            self._event("takeoff_run", heading_deg=round(heading, 1),
                        threat=self.mission.threat_ids()[i], clear_heading_deg=clear)

    def _planning(self) -> Phase:
        """One epoch, negotiated on a thread of its own while this loop keeps watching the
        telemetry (an arrival during a long epoch is seen, and published to the team, when it
        happens); its decision applied. A planning fault holds and plans again."""
        trigger, self._trigger = self._trigger, None
        assert trigger is not None
        epoch = self._epoch_thread.submit(self._run_epoch, trigger)
        while not epoch.done():
            self._take_states()
        if self._control_lost is not None:
            return self._complete(self._control_lost, ok=False)
        try:
            decision = epoch.result()
        except Exception as exc:  # never ends a flight: hold clear, plan again
            return self._planning_fault(exc, trigger)
        return self._apply(decision)

    def _take_states(self) -> float:
        """Record every state since the last look and detect arrivals; the latest time."""
        if self._drain_link_events() and self._control_lost is None:
            self._control_lost = self.reason
        states = self._wait_states()
        for state in states:
            self._record(state)
            self._check_arrival(state)
        return float(states[-1].t_s)

    def _watching(self) -> Phase:
        """FLYING / HOLDING: every new state and event; PLANNING when an event calls for it."""
        if self._stop_reason is not None:
            return self._complete(f"stopped: {self._stop_reason}", ok=False)
        now = self._take_states()
        if self._control_lost is not None:
            return self._complete(self._control_lost, ok=False)
        events = self.channel.poll_events() + self.pending
        self.pending = []
        triggers = [e for e in events if self._apply_event(e)]
        self._write_status(now)
        if self._all_visited():  # nothing left to plan; finish the own crossing, if due
            return self.phase if self._crossing_due(now) else self._complete("every target visited")
        if now - self.record.track.t_s[0] > self.cfg.max_mission_s:
            return self._complete(f"mission time limit {self.cfg.max_mission_s} s", ok=False)
        if self._retry_at_s is not None and now >= self._retry_at_s:
            self._retry_at_s = None
            triggers.append(TeamEvent("retry", now, self.me))
        if triggers:
            t_event = max(e.t_s for e in triggers)
            self._trigger = Trigger(t_event, ",".join(sorted({e.kind for e in triggers})))
            return Phase.PLANNING
        return Phase.FLYING if self._leg_at(now)[0] is not None else Phase.HOLDING

    # -- the reference ------------------------------------------------------------------------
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

    def _setpoint(self, t_s: float) -> Setpoint | None:
        """The stream's source: the reference at mission time ``t_s`` (link's thread)."""
        if self.reference is None:
            return None
        sp = self.reference.at(t_s)
        rec = self.record
        rec.max_cmd_turn_rate_rad_s = max(rec.max_cmd_turn_rate_rad_s, abs(sp.turn_rate_rad_s))
        return sp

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

    def _start_at(self, t_s: float) -> VehicleStart:
        assert self.reference is not None
        sp = self.reference.at(t_s)
        return VehicleStart((sp.east_m, sp.north_m), sp.heading_rad, sp.speed_mps,
                            self._wind_reserve_mps, self._tas_per_eas, self._wind_en)

    def _measure_wind(self) -> None:
        """The epoch's wind reserve, from the link's in-flight wind estimate (fixed for the
        epoch: every stage plans with the same envelope)."""
        wind = getattr(self.link, "wind", None)
        speed = math.hypot(*wind.wind_en) if wind is not None and wind.weight_s > 5.0 else 0.0
        self._wind_reserve_mps = wind_reserve_mps(speed)
        k = wind.tas_per_eas if wind is not None and self._wind_reserve_mps > 0.0 else 1.0
        self._tas_per_eas = round(k, 3)  # a plan does not change with the estimate's noise
        w = wind.wind_en if wind is not None and self._wind_reserve_mps > 0.0 else (0.0, 0.0)
        self._wind_en = (round(w[0], 1), round(w[1], 1))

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

    # -- telemetry ------------------------------------------------------------------------------
    def _wait_state(self) -> Any:
        """The next telemetry state newer than the last one seen: woken by the link when it
        has one (``Link.wait_for``), else (a link without it) by polling its latest every
        ``poll_s``."""
        deadline = time.monotonic() + self.cfg.telemetry_timeout_s
        wait_for = getattr(self.link, "wait_for", None)

        def fresh(state: Any) -> bool:
            return state is not None and state.t_s > self._last_state_t

        while (remaining := deadline - time.monotonic()) > 0.0:
            state = self.link.state
            if fresh(state):
                self._last_state_t = state.t_s
                return state
            if wait_for is not None:
                wait_for(lambda: fresh(self.link.state), remaining)
            else:
                time.sleep(self.cfg.poll_s)
        raise TimeoutError(f"no telemetry from the autopilot for {self.cfg.telemetry_timeout_s} s")

    def _wait_states(self) -> list[Any]:
        """Every telemetry state newer than the last one seen, oldest first (at least one).

        While an epoch is planned the loop waits (a second of wall time is 20 s of flight at
        speed-up 20): the states received meanwhile are replayed from the link's history, so
        a boundary crossed (and left again in a hold orbit) during that time is still seen,
        at its own time.
        """
        since = self._last_state_t
        latest = self._wait_state()
        replay = getattr(self.link, "states_since", None)  # links without a history: latest
        states = [s for s in replay(since) if s.t_s <= latest.t_s] if replay else []
        return states or [latest]

    def _cruise_speed(self, state: Any) -> float:
        v = float(getattr(state, "ground_speed_mps", 0.0) or 0.0)
        return float(np.clip(v, self.uav.speed_min_mps, self.uav.speed_max_mps))

    def _record(self, state: Any) -> None:
        self._pose = {
            "east_m": state.east_m,
            "north_m": state.north_m,
            "heading_rad": state.heading_rad,
            "speed_mps": state.ground_speed_mps,
        }
        # the team (and a pop-up sensor) see the vehicle every mission second
        self.channel.publish_state_sample(
            state.t_s, state.east_m, state.north_m, state.heading_rad, state.ground_speed_mps
        )
        tracking = getattr(self.link, "tracking", None)
        if tracking is not None:
            self.record.cross_track_m.append(abs(float(tracking.cross_track_m)))
        if not self.record.sample_due(state.t_s):
            return
        ref = self.reference.at(state.t_s) if self.reference is not None else None
        self.record.sample(state.t_s, state.east_m, state.north_m, state.heading_rad, ref)
        if self.rr is not None and ref is not None:
            xte = math.hypot(ref.east_m - state.east_m, ref.north_m - state.north_m)
            self.rr.pose(self.me, state.t_s, state.east_m, state.north_m, state.heading_rad)
            self.rr.scalars(
                self.me,
                state.t_s,
                tracking_error_m=xte,
                turn_rate_cmd_deg_s=math.degrees(ref.turn_rate_rad_s),
            )

    def _drain_link_events(self) -> bool:
        """Log the link's events; True when the autopilot left the companion's mode (the
        reason is in ``self.reason``).

        CONTROL_LOST is a pilot taking over or the autopilot's own failsafe: the companion
        never fights it. This vehicle leaves the mission (its team replans without it).
        """
        while not self.link.events.empty():
            ev = self.link.events.get_nowait()
            kind = str(getattr(ev.kind, "value", ev.kind))
            self._event(f"link_{kind}", detail=str(ev.detail), t_s=ev.t_s)
            if kind == "control_lost":
                self.reason = f"autopilot took control back: {ev.detail}"
                return True
            if kind == "link_restored":  # the plan's timing was lost with the link: replan
                self.pending.append(TeamEvent("retry", -math.inf, self.me))
        return False

    def _check_arrival(self, state: Any) -> None:
        """Detect the crossing of the radar boundary of the target flown to right now, or of
        the one before it (:meth:`_legs_due`): its time interpolated between the states
        before and after it (with their velocities)."""
        prev, self._prev_state = self._prev_state, state
        if prev is None:
            return
        for target, tot in self._legs_due(state.t_s):
            self._check_crossing(prev, state, target, tot)

    def _legs_due(self, t_s: float) -> list[tuple[str, float | None]]:
        """The targets whose crossing is still to be seen at mission time ``t_s``: the one
        of the leg flown then and, when that leg's plan started after the previous leg's
        TOT, the previous leg's, up to ``CROSSING_WAIT_S`` past its TOT (a member a fraction
        of a second late for it when the next epoch starts: the new plan begins where its
        reference was, at the boundary, and the vehicle crosses it on the new leg)."""
        i = self._leg_index(t_s)
        if i is None:
            return []
        t0, target, tot = self._legs[i]
        due = [(target, tot)]
        if i > 0:
            _, before, before_tot = self._legs[i - 1]
            if before_tot is not None and before_tot <= t0 < t_s < before_tot + CROSSING_WAIT_S:
                due.append((before, before_tot))
        return [(t, tot) for t, tot in due if t is not None and t not in self.arrivals]

    def _check_crossing(self, prev: Any, state: Any, target: str, tot: float | None) -> None:
        tgt = next(t for t in self.mission.targets if t.id == target)
        c = (float(tgt.position_m[0]), float(tgt.position_m[1]))
        if math.hypot(state.east_m - c[0], state.north_m - c[1]) > tgt.radar_radius_m:
            return
        t_arr = circle_entry_time(
            prev.t_s, (prev.east_m, prev.north_m), _velocity(prev),
            state.t_s, (state.east_m, state.north_m), _velocity(state),
            c, tgt.radar_radius_m)
        self.arrivals[target] = t_arr
        track = self.record.track
        if not track.t_s or track.t_s[-1] < state.t_s:
            self.record.keep_next_sample()  # keep this sample, inside the circle, in the track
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
        got there a fraction of a second earlier): wait for it, up to ``CROSSING_WAIT_S``
        past TOT."""
        target, tot = self._leg_at(now)
        return (
            target is not None
            and target not in self.arrivals
            and tot is not None
            and (now < tot + CROSSING_WAIT_S)
            and self.visited.get(target, tot) > tot - CROSSING_WAIT_S  # by its team, lately
        )

    def _all_visited(self) -> bool:
        return all(t.id in self.visited for t in self.mission.targets)

    # -- events ---------------------------------------------------------------------------------
    def _apply_event(self, e: TeamEvent) -> bool:
        """Fold an event into the vehicle's knowledge; True if it calls for a new epoch."""
        if e.kind == "popup":
            if e.subject in self.threats or e.position_m is None:
                return False
            self.threats[e.subject] = (e.position_m, e.lethal_radius_m)
            # the kind keeps its name in the report: the pop-up became known to this vehicle
            self._event(
                "popup_detected", threat=e.subject, position_m=list(e.position_m), t_s=e.t_s
            )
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
            # a membership change has no mission time of its own (-inf): it is when heard
            self._event(f"member_{e.kind}", uav=e.subject,
                        t_s=e.t_s if math.isfinite(e.t_s) else None)
            was_in = e.subject in self.members_used
            return was_in != (e.kind == "joined")  # a change against the last epoch's team
        if e.kind == "epoch":  # the team moved on to a later epoch: join it
            return int(e.subject) > self.epoch
        return e.kind == "retry"

    # -- planning -------------------------------------------------------------------------------
    def _committed(self, t_e: float) -> bool:
        """Commit rule: the team's TOT falls within ``commit_s`` after the epoch start and this
        vehicle has not crossed yet: it keeps its target, path and TOT. (A TOT before the
        epoch start is no commitment: the vehicle arrives on its old plan, then bids.)

        A leg that a later plan already ends after ``t_e`` is no commitment either: keeping
        the plan would fly that later leg, planned before what the team knows now. (Random
        20 x 30, seed 2001: epoch 22 took a team off its TOT to T2 at 370 s for T12, which
        T12's own team struck at 348.9 s, unknown to the tables; epoch 23, proposed at 366 s
        with T12 visited, found the team committed to T2 and kept the plan, and the team
        crossed the visited T12 at the 437.8 s it agreed in epoch 22.)"""
        i = self._leg_index(t_e)
        if i is None or i != len(self._legs) - 1:
            return False
        _, target, tot = self._legs[i]
        return (
            target is not None
            and tot is not None
            and target not in self.arrivals
            and t_e < tot < t_e + self.cfg.commit_s
        )

    def _planning_s(self) -> float:
        """Mission time to allow for planning an epoch: 1.5 times the longest of the last
        three epochs' (from the start of planning to the agreement; 0 before the first), at
        most six ``lead_s``. On a loaded or slow computer this exceeds ``lead_s``, and an
        epoch must not start before its plan can be agreed (a plan agreed late is flown
        from where the reference is then, which costs speed margin, or held)."""
        if not self._plan_costs_s:
            return 0.0
        return min(1.5 * max(self._plan_costs_s), 6.0 * self.cfg.lead_s)

    def _synchronise(self, now: float) -> float:
        """An empty epoch whose only outcome is a start time every member knows exactly.

        Vehicles come up seconds apart, so the first planning epoch would otherwise start from
        states each member took at a different time; the next epoch starts ``lead_s`` after the
        latest proposal of this one, and every member's table is then planned from there.
        """
        self.epoch = self.channel.next_epoch(self.epoch + 1)
        table = self._empty_table(now + max(self.cfg.lead_s, self._planning_s()))
        out = self.channel.run_epoch(
            self.epoch,
            table,
            lambda tables: dict.fromkeys(tables),
            lambda _a, _t: None,
            lambda _target, _cfs: None,
        )
        t_sync = max(t.t_propose_s for t in out.tables.values()) + self.cfg.lead_s
        self._event("synchronised", epoch=self.epoch, members=sorted(out.tables), t_first_s=t_sync)
        return t_sync

    def _empty_table(self, t_propose_s: float) -> CostTable:
        return CostTable(
            uav=self.me,
            t_propose_s=t_propose_s,
            targets=[],
            median_length_m=[],
            median_threat=[],
            visited=[],
        )

    def _run_epoch(self, trigger: Trigger) -> Decision:
        """Plan, negotiate and decide one epoch (:mod:`companion.vehicle.planning`)."""
        self.epoch = self.channel.next_epoch(self.epoch + 1)
        t_wall = time.perf_counter()
        t_cpu = time.thread_time()
        stages_cpu = dict(getattr(self.planner, "cpu_s", {}))  # a worker's, per stage
        now = self.link.clock.now()
        self._rejoin_reference_if_lost()
        self._measure_wind()
        proposal = propose(trigger, now, self.cfg.lead_s, self._planning_s(), self._committed)
        known = Threats.of(self.threats)
        excluded, self._exclude = self._exclude, set()
        targets = [
            t.id for t in self.mission.targets if t.id not in self.visited and t.id not in excluded
        ]
        self._inputs = {"trigger": trigger, "proposal": proposal, "targets": targets}
        table = self.planner.table(
            self.me,
            self._start_at(proposal.t_propose_s),
            targets,
            known,
            t_propose_s=proposal.t_propose_s,
            visited=sorted(self.visited),
            committed_to=self._leg_at(proposal.t_propose_s)[0] if proposal.committed else None,
        )
        table_s = time.perf_counter() - t_wall
        self._event(
            "epoch",
            epoch=self.epoch,
            why=trigger.why,
            t_propose_s=proposal.t_propose_s,
            committed=proposal.committed,
            excluded=sorted(excluded),
        )
        work = EpochWork(self.planner, self.me, known, proposal.committed, self._start_at)
        out = self.channel.run_epoch(
            self.epoch, table, work.assignment, work.team_message, work.tot,
            work.whole_team_message,
        )  # fmt: skip
        self._plan_costs_s.append(self.link.clock.now() - now)
        self.members_used = tuple(sorted(out.tables))
        self.replans += 1 if self.epoch > 1 else 0
        decision = decide(out, work, proposal, all_visited=self._all_visited())
        phase_s = {"table": table_s, **out.phase_s}
        cpu_s = {"epoch_thread": time.thread_time() - t_cpu}
        for stage, s in getattr(self.planner, "cpu_s", {}).items():
            if s > stages_cpu.get(stage, 0.0):
                cpu_s[stage] = s - stages_cpu.get(stage, 0.0)
        self._log_epoch(out, proposal, decision, time.perf_counter() - t_wall, phase_s, cpu_s)
        return decision

    def _log_epoch(self, out: Any, proposal: Proposal, decision: Decision, wall_s: float,
                   phase_s: dict[str, float], cpu_s: dict[str, float]) -> None:
        """The epoch's record and its ``plan`` event: ``wall_s`` from the trigger to the
        decision, ``phase_s`` where it went (wall seconds: the own table, then the
        negotiation's waits for the tables, the assignment's agreement, the team's functions
        and its TOT*, each planning included), ``cpu_s`` what it cost (CPU seconds: the
        epoch's own thread, which negotiates and, without a planning worker, plans; and
        with one, the worker's per stage called)."""
        t_start = max((t.t_propose_s for t in out.tables.values()), default=proposal.t_propose_s)
        late = self.link.clock.now() - t_start
        sp = self.reference.at(t_start) if self.reference is not None else None
        self.record.epochs.append(
            {
                "epoch": self.epoch,
                "t_start_s": t_start,
                "agreed": out.agreed,
                "members": list(self.members_used),
                "assignment": out.assignment,
                "tables_t_propose_s": {u: t.t_propose_s for u, t in out.tables.items()},
                "start": None
                if sp is None
                else {
                    "position_m": [sp.east_m, sp.north_m],
                    "heading_deg": heading_rad_to_compass_deg(sp.heading_rad),
                    "speed_mps": sp.speed_mps,
                    "wind_reserve_mps": self._wind_reserve_mps,
                    "tas_per_eas": self._tas_per_eas,
                    "wind_en_mps": list(self._wind_en),
                },
                "visited": sorted(self.visited),
                "threats": sorted(self.threats),
                "unreachable": unreachable_targets(out.tables, self.mission),
                "decision": type(decision).__name__.lower(),
            }
        )
        self._event(
            "plan",
            epoch=self.epoch,
            agreed=out.agreed,
            assignment=out.assignment,
            t_start_s=t_start,
            members=list(self.members_used),
            wall_s=wall_s,
            phase_s=phase_s,
            cpu_s=cpu_s,
            late_s=late,
            detail=out.detail,
        )
        if late > 0:
            log.warning("%s: epoch %d agreed %.2f s after its start", self.me, self.epoch, late)

    def _planning_fault(self, exc: Exception, trigger: Trigger) -> Phase:
        """A stage raised (or its worker died): log it with its inputs, hold, plan again."""
        self.faults += 1
        remote = getattr(exc, "remote_traceback", "")
        tb = remote or "".join(traceback.format_exception(exc))
        inputs = self._inputs
        log.error("%s: planning epoch %d failed: %s\n%s", self.me, self.epoch, exc, tb)
        self._event(
            "planning_fault",
            epoch=self.epoch,
            error=f"{type(exc).__name__}: {exc}",
            stage=getattr(exc, "stage", None),
            inputs={
                "trigger": vars(trigger),
                "proposal": vars(inputs["proposal"]) if "proposal" in inputs else None,
                "targets": inputs.get("targets"),
                "start": vars(self._start_at(self.link.clock.now())),
                "threats": {k: [list(p), r] for k, (p, r) in self.threats.items()},
                "visited": dict(self.visited),
            },
            traceback=tb[-4000:],
        )
        self._hold(self.link.clock.now(), f"planning fault in epoch {self.epoch}")
        self.pending.append(TeamEvent("retry", self.link.clock.now(), self.me))
        return Phase.HOLDING

    def _apply(self, decision: Decision) -> Phase:
        """Apply an epoch's decision to the reference; the state that follows."""
        match decision:
            case Keep():
                return Phase.FLYING if self.target is not None else Phase.HOLDING
            case Finish(t_start_s=t, reason=reason, ok=ok):
                self._hold(t, reason)
                return self._complete(reason, ok=ok)
            case Egress(t_start_s=t, why=why):
                return self._egress(t, why)
            case Hold(t_start_s=t, why=why, retry=retry, exclude=exclude):
                if exclude is not None:
                    self._exclude.add(exclude)
                    self._event("team_failed", target=exclude, reason=why)
                self._hold(t, why)
                if retry:
                    self.pending.append(TeamEvent("retry", self.link.clock.now(), self.me))
                return Phase.HOLDING
            case Fly(target=target) if target in self.visited:  # struck while it was planned
                return self._apply(Hold(decision.t_start_s, f"{target} visited", retry=True))
            case Fly():
                self._egresses, self._retry_at_s = 0, None
                return self._fly(decision)
        raise AssertionError(decision)

    #: Egress decisions in a row before the vehicle gives up.
    MAX_EGRESSES = 3

    def _egress(self, t_start: float, why: str) -> Phase:
        """Fly out of the clearance of the open targets this vehicle starts too close to
        plan for, hold at the end, then plan again (the team joins that epoch); a vehicle
        that is not too close holds. After ``MAX_EGRESSES`` in a row, nothing is reachable."""
        self._egresses += 1
        if self._egresses > self.MAX_EGRESSES:
            reason = f"no open target is reachable by any vehicle ({why})"
            self._hold(t_start, reason)
            return self._complete(reason, ok=False)
        assert self.reference is not None
        t_switch = self._switch_time(t_start)
        targets = [t.id for t in self.mission.targets if t.id not in self.visited]
        known = Threats.of(self.threats)
        out = egress_trajectory(self.mission, self.me, self._start_at(t_switch), targets,
                                known.positions_m, known.lethal_radius_m)
        if out is None:  # not too close itself: hold; plan again if no egress calls first
            self._hold(t_start, why)
            self._retry_at_s = t_switch + 2.0 * self._egress_bound_s(t_switch)
            return Phase.HOLDING
        target, traj = out
        self.reference.switch(t_switch, traj)
        end = traj.sample(traj.duration_s)
        self.reference.switch(
            t_switch + traj.duration_s,
            self._hold_orbit(end.east_m, end.north_m, end.heading_rad, self.uav.speed_min_mps),
        )
        self._set_leg(t_switch, None, None)
        self.team_members = ()
        self._retry_at_s = t_switch + traj.duration_s
        self._event("egress", why=why, away_from=target, length_m=float(traj.length_m),
                    t_s=t_switch)
        return Phase.HOLDING

    def _egress_bound_s(self, t_s: float) -> float:
        """The longest an egress flies: its initial U-turn, then out through the largest
        radar radius plus one and a half clearances, at the top speed."""
        start = self._start_at(t_s)
        clearance = start_clearance_m(self.mission, self.me, start)
        radar = max((t.radar_radius_m for t in self.mission.targets), default=0.0)
        turn = math.pi * clearance / 4.0
        return (turn + radar + 1.5 * clearance) / self.uav.speed_max_mps

    def _fly(self, plan: Fly) -> Phase:
        """Switch the reference to this vehicle's part of the team's plan."""
        team, cands, t_start = plan.team, plan.cands, plan.t_start_s
        assert team.tot is not None and self.reference is not None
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
                return self._apply(
                    Hold(t_switch, f"epoch {self.epoch} agreed too late to make TOT*", retry=True)
                )
            traj = late
        self.reference.switch(t_switch, traj)
        # past the boundary, hold (turning away from threats) until the next plan, rather than
        # flying on straight into the defended area around the target
        end = traj.sample(traj.duration_s)
        self.reference.switch(
            t_switch + traj.duration_s,
            self._hold_orbit(end.east_m, end.north_m, end.heading_rad, end.speed_mps),
        )
        self._set_leg(t_switch, plan.target, tot_abs)
        self.team_members = team.members
        choice = team.tot.choices[self.me]
        self.record.teams.append(
            {
                "epoch": self.epoch,
                "target": plan.target,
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
            self._log_plan(plan, traj, t_switch, tot_abs, choice.candidate)
        return Phase.FLYING

    def _log_plan(self, plan: Fly, traj: Any, t_switch: float, tot_abs: float, chosen: int) -> None:
        assert self.rr is not None
        samples = traj.sample_array(1.0)
        wide = plan.cands.wide[: self.mission.planner.k]
        self.rr.candidates(self.me, plan.target, [p.waypoints_m for p in wide], plan.t_start_s)
        path = plan.cands.boundary.waypoints[chosen]
        self.rr.chosen_path(self.me, plan.target, path, plan.t_start_s)
        self.rr.trajectory(self.me, samples["east_m"], samples["north_m"], t_switch)
        self.rr.team(
            plan.target,
            list(plan.team.members),
            tot_abs,
            {u: [list(s) for s in f.segments] for u, f in plan.team.functions.items()},
            plan.t_start_s,
        )
        self.rr.scalars(self.me, plan.t_start_s, tot_s=tot_abs)

    # -- reporting ------------------------------------------------------------------------
    def _event(self, kind: str, **fields: Any) -> None:
        t = fields.pop("t_s", None)
        if t is None:
            try:
                t = self.link.clock.now()
            except Exception:  # the clock may not be synced yet
                t = math.nan
        self.record.event(kind, t, **fields)
        log.info("%s %s %s", self.me, kind, fields)

    def _complete(self, reason: str, ok: bool = True) -> Phase:
        self.status = "complete" if ok else "stopped"
        self.reason = reason
        self._event("done", reason=reason)
        return Phase.DONE

    def _write_status(self, now: float, force: bool = False) -> None:
        wall = time.monotonic()
        if not force and wall - self._last_status_wall < 1.0:
            return
        self._last_status_wall = wall
        status = {
            "t_s": now,
            "phase": self.status if self.phase is Phase.DONE else self.phase.value,
            "epoch": self.epoch,
            "target": self.target,
            "tot_s": self.tot_s,
            "targets_done": sorted(self.visited),
            "visited": dict(self.visited),
            **self._pose,
        }
        self.channel.publish_status(status)
        if self.cfg.out_dir is not None:
            # an autopilot time sample against the host's monotonic clock (one for every
            # process of the host), the least delayed of the last seconds': the runner
            # compares the members' clocks with it (the newest was now and then received
            # late by a busy host, and read as a clock tens of ms behind)
            latest = self.link.clock.least_delayed()
            clock = None if latest is None else {"host_s": latest[0], "mission_s": latest[1]}
            write_json_atomic(
                self.cfg.out_dir / "vehicles" / f"{self.me}.status.json",
                {**status, "clock": clock},
            )

    def report(self) -> dict[str, Any]:
        """The per-vehicle report (schema in ``companion/run/report.py``)."""
        rec = self.record
        return {
            "uav": self.me,
            "status": self.status,
            "reason": self.reason,
            "events": rec.events,
            "teams": rec.teams,
            "epoch_log": rec.epochs,
            "arrivals_s": self.arrivals,
            "visited_s": self.visited,
            "track": rec.track.as_dict(),
            "commanded_turn_rate_max_deg_s": math.degrees(rec.max_cmd_turn_rate_rad_s),
            "turn_rate_limit_deg_s": self.uav.turn_rate_max_deg_s,
            "popups_known": {
                k: list(v[0]) for k, v in self.threats.items() if k in self.mission.popup_ids()
            },
            "replans": self.replans,
            "planning_faults": self.faults,
            "epochs": self.epoch,
            "tracking": rec.tracking(),
            # its mission clock against its autopilot's stamps (companion.link.clock)
            "clock": {"lead": self.link.clock.lead()},
            # messages the team's bus dropped per reason and what it carried (Zenoh only)
            "comms": self.channel.stats() if hasattr(self.channel, "stats") else {},
        }

    def _finish(self) -> None:
        self._epoch_thread.shutdown(wait=False, cancel_futures=True)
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
            write_json_atomic(self.cfg.out_dir / "vehicles" / f"{self.me}.json", self.report())


def _velocity(state: Any) -> tuple[float, float]:
    return float(state.vel_east_mps), float(state.vel_north_mps)
