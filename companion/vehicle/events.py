"""What happens to a vehicle that may start a new epoch: events are values.

A :class:`TeamEvent` comes from the team channel (a member joined or was lost, a pop-up
threat report of any source, a target visited, the team moving on to a later epoch) or from
the vehicle itself (its own arrival, a plan that could not be flown: ``retry``). The agent
folds each into what it knows and decides whether it calls for a new epoch.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EVENT_KINDS", "TeamEvent"]

EVENT_KINDS = ("popup", "visited", "joined", "lost", "epoch", "retry")


@dataclass(frozen=True)
class TeamEvent:
    """Something that may start a new epoch.

    ``kind`` is one of :data:`EVENT_KINDS`: ``popup`` (threat ``subject`` at ``position_m``,
    lethal within ``lethal_radius_m``), ``visited`` (target ``subject``), ``joined`` /
    ``lost`` (member ``subject``), ``epoch`` (the team is in epoch ``subject``), ``retry``
    (the last epoch was not agreed or its plan could not be flown). ``t_s`` is the mission
    time it happened (``-inf``: unknown, treat as now).
    """

    kind: str
    t_s: float
    subject: str
    position_m: tuple[float, float] | None = None
    lethal_radius_m: float = 0.0
