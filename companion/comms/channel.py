"""The agent's team channel over Zenoh: ``companion.agent.Channel`` on a :class:`CoopBus`.

Contract
--------
:class:`ZenohChannel` gives ``companion.agent.Agent`` what its ``Channel`` protocol asks:

- ``negotiate(epoch, table, make_team_message) -> (tables, team_messages)`` runs one epoch
  with :class:`~companion.comms.negotiate.Negotiator`: G* by ``compute_assignment`` and
  TOT* by ``compute_team`` (both from ``companion.agent``, passed in), both agreed by digest.
  The tables returned are exactly the agreed member set's, the team messages exactly the
  agreed team's, so the agent's own recomputation gives the agreed plan. The epoch start is
  the largest ``t_propose_s`` among the agreed tables (the agent's rule). A disagreement
  raises :class:`NegotiationError` (never flown).
- Team epoch numbers: the first epoch of a vehicle that joins a running team is the team's
  current epoch if it is still being negotiated, else the next one; afterwards every epoch
  is one above the last one and never below one another vehicle has started.
- ``publish_event``: pop-up threats go to ``threats/<id>``; a visited target goes out in the
  vehicle's state (``state/<uav>``, its ``visited`` map). ``poll_events`` turns received
  threats, peers' visited targets and membership changes into ``TeamEvent`` objects
  (joined / lost carry ``t_s = 0``: "now" for the agent).
- ``publish_status`` publishes the state at the agent's 1 Hz.

:func:`open_team_channel` builds it from the ``--zenoh-*`` options of ``companion fly``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

import msgspec

from companion.comms.bus import Clock, CoopBus, MembershipChange, MonotonicClock
from companion.comms.config import zenoh_config
from companion.comms.messages import AssignmentDigest, CostsMsg, StateMsg, ThreatReport
from companion.comms.negotiate import EpochResult, Negotiator

__all__ = ["NegotiationError", "ZenohChannel", "open_team_channel"]

log = logging.getLogger(__name__)

DEFAULT_DEADLINE_S = 3.0
DEFAULT_TEAM_WAIT_S = 10.0


class NegotiationError(RuntimeError):
    """The team did not agree on an epoch (the caller holds and tries another epoch)."""

    def __init__(self, result: EpochResult[Any, Any]) -> None:
        phase = result.assignment_phase
        if phase.agreed and result.tot_phase is not None:
            phase = result.tot_phase
        super().__init__(
            f"epoch {result.epoch} not agreed after {phase.rounds} rounds "
            f"(differing: {list(phase.disagreeing)}, silent: {list(phase.silent)})"
        )
        self.result = result


class ZenohChannel:
    """A vehicle's team channel (see the module docstring).

    Parameters
    ----------
    bus : CoopBus
        The vehicle's bus (the channel closes it).
    table_type, message_type : type
        ``companion.agent.CostTable`` and ``companion.agent.TeamMessage``.
    compute_assignment : callable
        ``tables -> {uav: target or None}`` (pure, deterministic).
    compute_team : callable
        ``(target, team messages) -> result`` (pure, deterministic, msgspec-encodable
        summary: what is digested for the TOT agreement).
    deadline_s : float
        Negotiation wait per phase (the bus's clock: wall seconds by default).
    """

    def __init__(
        self,
        bus: CoopBus,
        table_type: type,
        message_type: type,
        compute_assignment: Callable[[Mapping[str, Any]], Mapping[str, str | None]],
        compute_team: Callable[[str, Mapping[str, Any]], Any],
        *,
        deadline_s: float = DEFAULT_DEADLINE_S,
        discover_timeout_s: float = 1.0,
    ) -> None:
        from companion.agent import TeamEvent  # the agent's event type (imported lazily)

        self._event_type = TeamEvent
        self.bus = bus
        self.negotiator: Negotiator[Any, Any] = Negotiator(bus, table_type, message_type)
        self._compute_assignment = compute_assignment
        self._compute_team = compute_team
        self.deadline_s = deadline_s
        self._discover_timeout_s = discover_timeout_s
        self._next_epoch: int | None = None
        self._visited: dict[str, float] = {}
        self._peer_visited: dict[str, dict[str, float]] = {}
        self.last_result: EpochResult[Any, Any] | None = None
        self._status: dict[str, Any] = {}

    def members(self) -> tuple[str, ...]:
        return tuple(sorted(self.bus.members()))

    # -- epochs ----------------------------------------------------------------------------
    def team_epoch(self) -> int:
        """The epoch number the next negotiation uses (see the module docstring)."""
        bus = self.bus
        if self._next_epoch is None:
            bus.discover_epoch(self._discover_timeout_s)
            top = bus.highest_epoch()
            self._next_epoch = top if top >= 0 and self._in_progress(top) else top + 1
        return max(self._next_epoch, bus.highest_epoch())

    def _in_progress(self, epoch: int) -> bool:
        """Someone negotiates ``epoch`` and nobody has announced it agreed yet."""
        states = [s for s in self.bus.states().values() if s.epoch == epoch]
        if any(s.phase == "negotiating" for s in states):
            return True
        finals = [
            m for rounds in self.bus.received(AssignmentDigest, epoch).values()
            for m in rounds.values() if m.final
        ]
        return bool(self.bus.received(CostsMsg, epoch)) and not finals

    def negotiate(
        self,
        epoch: int,
        table: Any,
        make_team_message: Callable[[dict[str, str | None], float], Any],
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """One epoch, agreed; ``epoch`` is the agent's count (the team's number may differ)."""
        n = self.team_epoch()
        self._state(n, "negotiating")

        def make_cf(assignment: dict[str, str | None], tables: Mapping[str, Any]) -> Any:
            t_start = max(float(t.t_propose_s) for t in tables.values())
            return make_team_message(assignment, t_start)

        result = self.negotiator.run_epoch(
            n, table, self._compute_assignment, make_cf, self._compute_team, self.deadline_s
        )
        self._next_epoch = n + 1
        self.last_result = result
        log.info(
            "%s: team epoch %d (agent epoch %d) %s in %.3f s: %s",
            self.bus.uav, n, epoch, "agreed" if result.agreed else "NOT agreed",
            result.elapsed_s, result.assignment,
        )
        self._state(n, "agreed" if result.agreed else "failed")
        if not result.agreed:
            raise NegotiationError(result)
        return dict(result.tables), dict(result.cfs)

    # -- events ----------------------------------------------------------------------------
    def publish_event(self, event: Any) -> None:
        if event.kind == "popup":
            assert event.position_m is not None
            self.bus.report_threat(
                event.subject,
                event.position_m,
                lethal_radius_m=event.lethal_radius_m,
                detect_radius_m=0.0,
                t_s=event.t_s,
            )
        elif event.kind == "visited":
            self._visited.setdefault(event.subject, float(event.t_s))
            self._state(self.bus.highest_epoch(), self._status.get("phase", "flying"))

    def poll_events(self) -> list[Any]:
        out: list[Any] = []
        for ev in self.bus.drain_events():
            if isinstance(ev, MembershipChange):
                out.append(self._event_type("joined" if ev.joined else "lost", 0.0, ev.uav))
            elif isinstance(ev, ThreatReport):
                out.append(
                    self._event_type(
                        "popup", ev.t_s, ev.report_id, (ev.east_m, ev.north_m), ev.lethal_radius_m
                    )
                )
            elif isinstance(ev, StateMsg):
                seen = self._peer_visited.setdefault(ev.uav, {})
                for target, t_s in sorted(ev.visited.items()):
                    if target not in seen:
                        seen[target] = t_s
                        out.append(self._event_type("visited", t_s, target))
        return out

    def publish_status(self, status: dict[str, Any]) -> None:
        self._status = dict(status)
        self._state(max(self.bus.highest_epoch(), self._next_epoch or 0), status.get("phase", ""))

    def _state(self, epoch: int, phase: str) -> None:
        st = self._status
        self.bus.publish_state(
            epoch=max(epoch, 0),
            phase=phase,
            t_s=float(st.get("t_s", self.bus.clock.now())),
            target=st.get("target"),
            tot_s=st.get("tot_s"),
            visited=dict(self._visited),
        )

    def close(self) -> None:
        self.bus.close()


def open_team_channel(
    args: Any, mission: Any, uav_id: str, *, clock: Clock | None = None
) -> ZenohChannel:
    """The Zenoh channel of ``companion fly`` (wired to ``companion.agent``'s pure functions).

    ``args`` carries the ``--zenoh-*`` options (:func:`companion.comms.add_zenoh_arguments`);
    it waits up to ``--team-wait-s`` for every vehicle of the mission to be live.
    """
    from companion import agent  # the composition lives in the agent; imported lazily

    uavs = [u.id for u in mission.uavs]
    bus = CoopBus.open(
        zenoh_config(args), mission.mission.name, uav_id, uavs, clock or MonotonicClock()
    )
    try:
        wait_s = getattr(args, "team_wait_s", None)
        if not bus.wait_for_members(uavs, DEFAULT_TEAM_WAIT_S if wait_s is None else wait_s):
            log.warning("%s: starting without %s", uav_id, sorted(set(uavs) - bus.members()))
        deadline = getattr(args, "negotiation_deadline_s", None)
        return ZenohChannel(
            bus,
            agent.CostTable,
            agent.TeamMessage,
            lambda tables: agent.compute_assignment(mission, tables)[0],
            lambda target, msgs: team_summary(agent.compute_team(mission, target, msgs)),
            deadline_s=DEFAULT_DEADLINE_S if deadline is None else deadline,
        )
    except BaseException:
        bus.close()
        raise


def team_summary(team: Any) -> dict[str, Any]:
    """What a team agrees on: members, TOT*, each member's choice, k used, failure."""
    return {
        "members": list(team.members),
        "tot_s": None if team.tot is None else float(team.tot.tot_s),
        "tot": None if team.tot is None else msgspec.to_builtins(team.tot),
        "k_used": int(team.k_used),
        "failure": team.failure,
    }
