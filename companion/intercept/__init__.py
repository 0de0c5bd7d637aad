"""Intercept manager (Beard et al. 2002, Sec. III-C): coordination functions and TOT*.

Pure core (numpy + msgspec). Inputs are each vehicle's candidate paths to its target as
lengths and threat costs **truncated at the target's radar boundary** (the TOT is the time the
vehicle crosses that boundary, measured from the plan start); outputs are the team's TOT*, and
per member the candidate path, speed and optional loiter orbits that meet it.

- :func:`coordination_function` -> :class:`CoordinationFunction` (one vehicle; msgspec Struct,
  sent over the network),
- :func:`team_tot` -> :class:`TeamTOT` with a :class:`MemberChoice` per member, or raises
  :class:`NoCommonTOT`,
- :func:`plan_team`: adaptive k, then loiter orbits, -> :class:`TeamPlan`.
"""

__all__ = [
    "CoordinationFunction",
    "MemberChoice",
    "NoCommonTOT",
    "TeamPlan",
    "TeamTOT",
    "coordination_function",
    "plan_team",
    "segment_cost",
    "team_tot",
]

from companion.intercept.adaptive import TeamPlan, plan_team
from companion.intercept.coordination import (
    CoordinationFunction,
    coordination_function,
    segment_cost,
)
from companion.intercept.team import MemberChoice, NoCommonTOT, TeamTOT, team_tot
