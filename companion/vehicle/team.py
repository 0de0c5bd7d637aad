"""The Zenoh team channel: ``companion.comms`` (bus + negotiator) as the agent's Channel.

Contract
--------
:class:`ZenohChannel` implements :class:`companion.vehicle.agent.Channel` for one vehicle:

- ``run_epoch`` runs :class:`companion.comms.Negotiator` with the agent's pure functions
  (tables -> G*, the own coordination function, the team's TOT*) and returns an
  :class:`~companion.vehicle.agent.EpochOutcome`; a disagreement comes back ``agreed=False``;
- ``next_epoch(at_least)``: the team's current epoch if it is ahead (join it), else
  ``at_least`` (start a new one);
- events in (:meth:`poll_events`): liveliness changes (joined / lost), pop-up threat reports of
  any source, targets visited (from the members' states), the team moving to a later epoch;
- events out: pop-up detections (``threats/<id>``), visits and status (``state/<uav>``);
- state samples out (:meth:`ZenohChannel.publish_state_sample`, on ``pose/<uav>``, which
  no vehicle subscribes to): the vehicle's position at least once per ``state_period_s`` of
  mission time (default 1 s), whatever the SITL speed-up, for the pop-up sensor service
  (``companion sensor``) and other monitors; at most
  ``max_state_rate_hz`` (20) of host time on average (a token bucket: a burst of replayed
  samples after a long planning step still goes out).

:class:`SoloZenohChannel` is a team of one (plans like ``SoloChannel``) that still publishes
its state and hears threat reports, so ``companion fly --solo`` with Zenoh options learns
pop-ups from a sensor service.

It holds no planning logic and imports no Zenoh itself (``companion.comms`` does).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from typing import Any

from companion.comms.bus import CoopBus, MembershipChange
from companion.comms.messages import StateMsg, ThreatReport
from companion.comms.negotiate import Negotiator, PayloadCodec
from companion.epoch.pipeline import CostTable, TeamMessage
from companion.epoch.wire import TableCodec, TeamMessageCodec
from companion.mission import Mission
from companion.vehicle.channel import (
    AssignmentFn,
    EpochOutcome,
    SoloChannel,
    TeamMessageFn,
    TotFn,
    WholeMessageFn,
)
from companion.vehicle.events import TeamEvent

__all__ = ["SoloZenohChannel", "ZenohChannel"]

log = logging.getLogger(__name__)


class ZenohChannel:
    """One vehicle's team channel over a :class:`CoopBus` (see the module docstring).

    Parameters
    ----------
    bus : CoopBus
        The vehicle's bus; closed with the channel.
    deadline_s, first_deadline_s : float
        Longest wait of each negotiation phase (bus clock: host seconds); the first epoch's.
    popup_detect_radius_m : dict, optional
        Detection radius to put in the reports of the mission's pop-ups.
    state_period_s : float
        Mission seconds between two state samples (:meth:`publish_state_sample`).
    max_state_rate_hz : float
        Average cap on state samples per host second (bus clock); bursts up to one second's
        worth pass.
    status_heartbeat_s : float
        Host seconds (bus clock) after which an unchanged status is published again; a
        changed one (phase, epoch, target, TOT, a visit) goes out at once. A status with 30
        visits is 456 B: sent every second by 20 vehicles it alone would fill a 64 kbit/s
        radio.
    mission : Mission, optional
        The mission: tables and team messages then travel in their compact radio form
        (``companion.epoch.wire``); without it as their plain msgpack.
    """

    def __init__(
        self,
        bus: CoopBus,
        *,
        deadline_s: float = 2.0,
        first_deadline_s: float = 10.0,
        popup_detect_radius_m: dict[str, float] | None = None,
        state_period_s: float = 1.0,
        max_state_rate_hz: float = 20.0,
        status_heartbeat_s: float = 10.0,
        mission: Mission | None = None,
    ) -> None:
        if not state_period_s > 0 or not max_state_rate_hz > 0:
            raise ValueError("state_period_s and max_state_rate_hz must be > 0")
        self.bus = bus
        self.state_period_s = state_period_s
        self.max_state_rate_hz = max_state_rate_hz
        self._last_sample_t_s = -math.inf
        self._tokens = max_state_rate_hz  # token bucket of host-rate budget (samples)
        self._tokens_at = bus.clock.now()
        self.deadline_s = deadline_s
        # vehicles come up seconds apart: the first epoch waits longer for stragglers (a dead
        # member leaves the roster at once, so this costs nothing when everyone is there)
        self._next_deadline_s = first_deadline_s
        tables: type[CostTable] | PayloadCodec[CostTable] = CostTable
        messages: type[TeamMessage] | PayloadCodec[TeamMessage] = TeamMessage
        if mission is not None:
            tables, messages = TableCodec(mission), TeamMessageCodec(mission)
        self.negotiator: Negotiator[CostTable, TeamMessage] = Negotiator(bus, tables, messages)
        self._detect = dict(popup_detect_radius_m or {})
        self._visited: dict[str, float] = {}
        self._epoch_reported = -1
        self._status: dict[str, Any] = {}
        self.status_heartbeat_s = status_heartbeat_s
        self._published: tuple[Any, ...] | None = None  # what the last status said
        self._published_at = -math.inf

    def gather(self, expected: Iterable[str], timeout_s: float) -> tuple[str, ...]:
        """Wait (up to ``timeout_s``) for the expected vehicles; return the live members."""
        self.bus.wait_for_members(expected, timeout_s)
        self.bus.discover_epoch(timeout_s=min(1.0, timeout_s))
        return tuple(sorted(self.bus.members()))

    def next_epoch(self, at_least: int) -> int:
        return max(at_least, self.bus.highest_epoch())

    def run_epoch(
        self,
        epoch: int,
        table: CostTable,
        compute_assignment: AssignmentFn,
        make_team_message: TeamMessageFn,
        compute_tot: TotFn,
        whole_team_message: WholeMessageFn | None = None,
    ) -> EpochOutcome:
        r = self.negotiator.run_epoch(
            epoch,
            table,
            compute_assignment,
            make_team_message,
            compute_tot,
            deadline_s=self._next_deadline_s,
            extend_my_cf=whole_team_message,
        )
        self._next_deadline_s = self.deadline_s
        notes = []
        if r.left_out:
            notes.append(f"left out {list(r.left_out)}")
        for phase in (r.assignment_phase, r.tot_phase):
            if phase is not None and not phase.agreed:
                notes.append(f"disagreeing {list(phase.disagreeing)} silent {list(phase.silent)}")
        return EpochOutcome(
            epoch=r.epoch,
            tables=dict(r.tables),
            assignment=dict(r.assignment),
            agreed=r.agreed,
            target=r.target,
            cfs=dict(r.cfs),
            tot=r.tot,
            tot_failure=r.tot_failure,
            detail="; ".join(notes),
            phase_s=dict(r.phase_s),
        )

    def publish_event(self, event: TeamEvent) -> None:
        if event.kind == "popup" and event.position_m is not None:
            self.bus.report_threat(
                event.subject,
                event.position_m,
                lethal_radius_m=event.lethal_radius_m,
                detect_radius_m=self._detect.get(event.subject, 0.0),
                t_s=event.t_s,
            )
        elif event.kind == "visited":
            self._visited.setdefault(event.subject, event.t_s)
            self._publish_state()

    def poll_events(self) -> list[TeamEvent]:
        out: list[TeamEvent] = []
        for e in self.bus.drain_events():
            if isinstance(e, MembershipChange):
                out.append(TeamEvent("joined" if e.joined else "lost", -math.inf, e.uav))
            elif isinstance(e, ThreatReport):
                out.append(
                    TeamEvent("popup", e.t_s, e.report_id, (e.east_m, e.north_m), e.lethal_radius_m)
                )
            elif isinstance(e, StateMsg):
                for target, t_s in e.visited.items():
                    if target not in self._visited:
                        self._visited[target] = t_s
                        out.append(TeamEvent("visited", t_s, target))
        highest = self.bus.highest_epoch()
        if highest > self._epoch_reported:
            self._epoch_reported = highest
            out.append(TeamEvent("epoch", -math.inf, str(highest)))
        return out

    def publish_status(self, status: dict[str, Any]) -> None:
        """Publish the vehicle's status if it changed (its position aside) or the heartbeat
        is due (``status_heartbeat_s``)."""
        self._status = status
        self._visited.update(
            {k: v for k, v in status.get("visited", {}).items() if k not in self._visited}
        )
        said = (status.get("phase"), status.get("epoch"), status.get("target"),
                status.get("tot_s"), tuple(sorted(self._visited)))  # fmt: skip
        now = self.bus.clock.now()
        if said == self._published and now - self._published_at < self.status_heartbeat_s:
            return
        self._published, self._published_at = said, now
        self._publish_state()

    def publish_state_sample(
        self,
        t_s: float,
        east_m: float,
        north_m: float,
        heading_rad: float | None = None,
        speed_mps: float | None = None,
    ) -> bool:
        """Publish the vehicle's state at mission time ``t_s`` if it is due; True if sent.

        Due when ``t_s`` is at least ``state_period_s`` after the last sample sent and the
        host-rate budget allows. Call it with every telemetry sample (ENU m, ENU heading rad,
        ground speed m/s); the other fields (phase, target, TOT, visits) are those last
        published (``CoopBus.publish_pose``). Never raises.
        """
        if not t_s - self._last_sample_t_s >= self.state_period_s:
            return False
        now = self.bus.clock.now()
        cap = self.max_state_rate_hz
        self._tokens = min(cap, self._tokens + (now - self._tokens_at) * cap)
        self._tokens_at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        self._last_sample_t_s = t_s
        try:
            self.bus.publish_pose(t_s, east_m, north_m, heading_rad, speed_mps)
        except Exception:  # a monitor message is never worth a crash
            log.exception("%s: could not publish a state sample", self.bus.uav)
            return False
        return True

    def _publish_state(self) -> None:
        s = self._status
        try:
            self.bus.publish_state(
                t_s=float(s.get("t_s", math.nan)),
                phase=str(s.get("phase", "")),
                east_m=s.get("east_m"),
                north_m=s.get("north_m"),
                heading_rad=s.get("heading_rad"),
                speed_mps=s.get("speed_mps"),
                target=s.get("target"),
                tot_s=s.get("tot_s"),
                visited=dict(self._visited),
            )
        except Exception:  # a monitor message is never worth a crash
            log.exception("%s: could not publish state", self.bus.uav)

    def stats(self) -> dict[str, dict[str, int]]:
        """What the bus dropped (per reason) and carried: the report's ``comms``."""
        return {"drops": self.bus.drops, "traffic": self.bus.traffic}

    def close(self) -> None:
        self.bus.close()


class SoloZenohChannel(ZenohChannel):
    """A team of one that still listens: plans alone, hears threat reports, publishes state.

    What ``companion fly --solo`` uses when given Zenoh options: the vehicle plans like
    :class:`~companion.vehicle.agent.SoloChannel` (no negotiation, no waiting for anyone) and
    its only events are pop-up threat reports (from a sensor service or any accepted source).
    """

    def __init__(self, bus: CoopBus, **kwargs: Any) -> None:
        super().__init__(bus, **kwargs)
        self._solo = SoloChannel(bus.uav)

    def gather(self, expected: Iterable[str], timeout_s: float) -> tuple[str, ...]:
        return self._solo.gather(expected, timeout_s)

    def next_epoch(self, at_least: int) -> int:
        return at_least

    def run_epoch(
        self,
        epoch: int,
        table: CostTable,
        compute_assignment: AssignmentFn,
        make_team_message: TeamMessageFn,
        compute_tot: TotFn,
        whole_team_message: WholeMessageFn | None = None,
    ) -> EpochOutcome:
        return self._solo.run_epoch(
            epoch, table, compute_assignment, make_team_message, compute_tot, whole_team_message
        )

    def poll_events(self) -> list[TeamEvent]:
        return [e for e in super().poll_events() if e.kind == "popup"]
