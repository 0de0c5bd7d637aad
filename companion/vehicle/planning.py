"""One epoch as the vehicle runs it: propose, negotiate, decide (the agent's *planning* state).

Contract
--------
:func:`propose` turns what triggered the epoch into a :class:`Proposal` (its start on the
``lead_s / 4`` grid, the commit rule); :class:`EpochWork` binds the epoch pipeline's stages
(``companion.epoch.pipeline``, run by a :class:`~companion.vehicle.worker.Planner`) to this
vehicle for the channel's negotiation, and keeps what they found; :func:`decide` reads the
negotiated :class:`~companion.vehicle.channel.EpochOutcome` into a :class:`Decision`, a
value the agent then applies to its reference:

- :class:`Fly`: the team agreed TOT*; fly this member's part (target, team, candidates);
- :class:`Keep`: the vehicle is committed (its TOT is within ``commit_s``): nothing changes;
- :class:`Hold`: orbit where the reference will be; ``retry`` plans again at once (the epoch
  was not agreed, or the team found no common TOT: ``exclude`` names the target the vehicle
  leaves out of its next table, so the target manager assigns without that team);
- :class:`Egress`: nobody can plan for the open targets, but only because some start too
  close to them (:func:`~companion.epoch.plan.too_close`): the vehicles that do fly out of
  their clearance (:func:`~companion.epoch.plan.egress_trajectory`) and plan again, the others hold;
- :class:`Finish`: nothing reachable is left for anyone.

Rules (times in mission seconds):

- the start proposed is the first point of the ``lead_s / 4`` grid at least ``lead_s``
  after the event: members reacting to one event propose the same start; never earlier than
  ``planning_s`` from now (a slow computer must not start an epoch before it can agree it);
- the commit rule is evaluated on the event's grid point, which every member reacting to the
  event shares (proposals floored by each member's own planning time may differ by a step),
  even when the event is older than ``lead_s`` (the start proposed is then taken from now).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from companion.comms.negotiate import MoreInputs
from companion.epoch.pipeline import (
    CostTable,
    MemberCandidates,
    TeamMessage,
    Threats,
    epoch_start,
)
from companion.epoch.plan import TeamResult, VehicleStart, too_close
from companion.vehicle.channel import EpochOutcome
from companion.vehicle.worker import Planner

__all__ = [
    "Decision",
    "Egress",
    "EpochWork",
    "Finish",
    "Fly",
    "Hold",
    "Keep",
    "Proposal",
    "Trigger",
    "decide",
    "propose",
]


@dataclass(frozen=True)
class Trigger:
    """Why an epoch starts: the event's mission time (``-inf``: now), the kinds of events
    that called for it, and a start every member already knows (the first epoch's)."""

    t_event_s: float
    why: str
    t_start_s: float | None = None


@dataclass(frozen=True)
class Proposal:
    t_propose_s: float  # the start this vehicle proposes (the epoch's is the latest)
    t_event_grid_s: float  # the event's grid point: where the commit rule is evaluated
    committed: bool


def propose(
    trigger: Trigger,
    now_s: float,
    lead_s: float,
    planning_s: float,
    committed: Callable[[float], bool],
) -> Proposal:
    """The epoch start this vehicle proposes (see the module's rules)."""
    if trigger.t_start_s is not None:
        t = trigger.t_start_s
        return Proposal(t, t, committed(t))
    t_ev = trigger.t_event_s
    grid = lead_s / 4.0
    t_now = math.ceil((now_s + lead_s) / grid) * grid
    # the event's grid point, however late this member learned of the event: a member that
    # took it from now committed on another point than its team mates and could leave the
    # team alone (random 20 x 30: an epoch triggered while the last was being agreed kept one
    # of T24's four members on it and took the other three away)
    t_grid = math.ceil((t_ev + lead_s) / grid) * grid if math.isfinite(t_ev) else t_now
    start = t_grid if math.isfinite(t_ev) and t_ev > now_s - lead_s else t_now
    t_prop = max(start, math.ceil((now_s + planning_s) / grid) * grid)
    return Proposal(t_prop, t_grid, committed(t_grid))


# -- the decision ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Fly:
    t_start_s: float
    target: str
    team: TeamResult
    cands: MemberCandidates


@dataclass(frozen=True)
class Keep:
    pass


@dataclass(frozen=True)
class Hold:
    t_start_s: float
    why: str
    retry: bool = False
    exclude: str | None = None


@dataclass(frozen=True)
class Egress:
    t_start_s: float
    why: str


@dataclass(frozen=True)
class Finish:
    t_start_s: float
    reason: str
    ok: bool


Decision = Fly | Keep | Hold | Egress | Finish


@dataclass
class EpochWork:
    """The pipeline's stages bound to one vehicle for one epoch's negotiation.

    The channel calls :meth:`assignment`, :meth:`team_message` and :meth:`tot` (pure and
    deterministic: every member computes them on the same inputs); what they found
    (this member's candidates, the teams' results) is kept for :func:`decide`.
    """

    planner: Planner
    uav: str
    threats: Threats
    committed: bool
    start_at: Callable[[float], VehicleStart]  # where the reference will be then
    cands: MemberCandidates | None = None
    teams: dict[str, TeamResult] = field(default_factory=dict)

    def assignment(self, tables: Mapping[str, CostTable]) -> dict[str, str | None]:
        return self.planner.assignment(dict(tables)).assigned

    def team_message(
        self, assignment: dict[str, str | None], tables: Mapping[str, CostTable]
    ) -> TeamMessage | None:
        mine = assignment.get(self.uav)
        if self.committed or mine is None:
            return None
        start = self.start_at(epoch_start(dict(tables)))
        out = self.planner.team_message(self.uav, start, mine, self.threats)
        if out is None:  # no flyable candidate from the agreed start: abstain
            return None
        msg, self.cands = out
        return msg

    def whole_team_message(self) -> TeamMessage | None:
        """The team message again, with every candidate (the team's TOT* needs them)."""
        if self.cands is None:
            return None
        c = self.cands
        out = self.planner.team_message(self.uav, c.start, c.target, self.threats, True)
        if out is None:
            return None
        msg, self.cands = out
        return msg

    def tot(self, target: str, messages: Mapping[str, TeamMessage]) -> Any:
        team = self.planner.team(target, dict(messages))
        self.teams[target] = team
        if team.needs:  # members that sent their first candidates only must send them all
            raise MoreInputs(team.needs, team.failure or "")
        if team.tot is None:
            raise RuntimeError(team.failure or f"no common TOT for {target}")
        return team.tot


def decide(
    out: EpochOutcome, work: EpochWork, proposal: Proposal, *, all_visited: bool
) -> Decision:
    """What the vehicle does with an epoch's outcome (see the module docstring)."""
    t_start = epoch_start(out.tables) if out.tables else proposal.t_propose_s
    me = work.uav
    if not out.agreed:  # never fly a disagreement
        return Hold(t_start, f"epoch {out.epoch} not agreed: {out.detail}", retry=True)
    if proposal.committed:
        return Keep()
    mine = out.assignment.get(me)
    if not any(out.assignment.values()) and not all_visited:
        near = sorted({t for tab in out.tables.values() for t, why in tab.unreachable.items()
                       if too_close(why)})
        if near:  # the same on every member: the tables are the team's
            return Egress(t_start, f"too close to plan for {', '.join(near)}: out, then again")
        return Finish(t_start, "no open target is reachable by any vehicle", ok=False)
    if mine is not None and work.cands is None:  # abstained: no flyable candidate from the
        # agreed start (e.g. a hold orbit heading away, its first turn into a keep-out); a
        # later start, further round the orbit, may have one: plan again, never hold forever
        return Hold(t_start, f"no flyable candidate to {mine} from the agreed start", retry=True)
    if mine is None or work.cands is None or work.cands.target != mine:
        return Hold(t_start, "unassigned")
    team = work.teams.get(mine)
    if team is None:  # the team's TOT was agreed without this member's own computation
        team = work.planner.team(mine, dict(out.cfs))
    if out.tot is None or team.tot is None:
        why = out.tot_failure or team.failure or f"no common TOT for {mine}"
        # the members whose feasible sets block the team leave the target out of their next
        # tables (all of them when none is named): the target manager assigns without them
        blocking = not team.blocking or me in team.blocking
        return Hold(
            t_start,
            f"no common TOT for {mine}: {why}",
            retry=True,
            exclude=mine if blocking else None,
        )
    if me not in team.tot.choices:  # the team agreed without this member's message
        return Hold(t_start, f"left out of {mine}'s team", retry=True)
    return Fly(t_start, mine, team, work.cands)
