"""How a vehicle reaches its team: the :class:`Channel` protocol and a team of one.

Contract
--------
A channel runs one epoch's negotiation with the planning passed in as pure, deterministic
functions (tables -> G*, the own team message, the team's TOT*); its job is that every
member computes them on the same inputs (``companion.comms.negotiate``). ``run_epoch``
blocks until the epoch is decided and returns an :class:`EpochOutcome`. Events (members,
pop-up reports, visits, later epochs) come in through ``poll_events`` as
:class:`~companion.vehicle.events.TeamEvent` values and go out through ``publish_event``.

- :class:`SoloChannel` (here): a team of one, no network (``companion fly --solo``);
- :class:`~companion.vehicle.team.ZenohChannel`: the team over Zenoh.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from companion.comms.negotiate import MoreInputs
from companion.epoch.pipeline import CostTable, TeamMessage
from companion.vehicle.events import TeamEvent

__all__ = [
    "AssignmentFn",
    "Channel",
    "EpochOutcome",
    "SoloChannel",
    "TeamMessageFn",
    "TotFn",
    "WholeMessageFn",
]

AssignmentFn = Callable[[Mapping[str, CostTable]], Mapping[str, str | None]]
TeamMessageFn = Callable[[dict[str, str | None], Mapping[str, CostTable]], TeamMessage | None]
TotFn = Callable[[str, Mapping[str, TeamMessage]], Any]
WholeMessageFn = Callable[[], TeamMessage | None]  # the own message with every candidate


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
    # wall seconds of each phase of the negotiation (``EpochResult.phase_s``); solo: none
    phase_s: dict[str, float] = field(default_factory=dict)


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
        whole_team_message: WholeMessageFn | None = None,
    ) -> EpochOutcome: ...

    def publish_event(self, event: TeamEvent) -> None: ...

    def poll_events(self) -> list[TeamEvent]: ...

    def publish_status(self, status: dict[str, Any]) -> None: ...

    def publish_state_sample(
        self,
        t_s: float,
        east_m: float,
        north_m: float,
        heading_rad: float | None = None,
        speed_mps: float | None = None,
    ) -> bool: ...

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
        whole_team_message: WholeMessageFn | None = None,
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
            try:
                tot = compute_tot(target, cfs)
            except MoreInputs:  # the whole message, as a team asks for it
                whole = whole_team_message() if whole_team_message is not None else None
                if whole is None:
                    raise
                cfs = {self._uav: whole}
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

    def publish_state_sample(
        self,
        t_s: float,
        east_m: float,
        north_m: float,
        heading_rad: float | None = None,
        speed_mps: float | None = None,
    ) -> bool:
        return False

    def close(self) -> None:
        pass


