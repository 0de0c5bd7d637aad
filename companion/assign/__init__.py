"""Target manager (the paper's Sec. III-B): satisficing sets and the team's assignment G*.

Pure: numpy in, frozen dataclasses out. Pipeline::

    med_len, med_thr = median_costs(lengths_m, threats)       # k-best paths -> medians
    sat = satisficing(med_len, med_thr, selectivity=1.0)      # eq. (5), eq. (6)
    res = solve_assignment(sat, priority=p, epsilon=0.01)     # eq. (7) + epsilon, exact

See :mod:`companion.assign.satisficing`, :mod:`companion.assign.value` and
:mod:`companion.assign.search` for the rules (degenerate cases, selectivity lowering,
priority weight, tie-breaking).
"""

from companion.assign.satisficing import (
    DEFAULT_SELECTIVITY,
    Satisficing,
    median_costs,
    satisficing,
)
from companion.assign.search import (
    DEFAULT_EPSILON,
    VALUE_QUANTUM,
    AssignmentResult,
    solve_assignment,
)
from companion.assign.value import (
    assignment_value,
    priority_weights,
    team_configuration_values,
    team_utility,
)

__all__ = [
    "DEFAULT_EPSILON",
    "DEFAULT_SELECTIVITY",
    "VALUE_QUANTUM",
    "AssignmentResult",
    "Satisficing",
    "assignment_value",
    "median_costs",
    "priority_weights",
    "satisficing",
    "solve_assignment",
    "team_configuration_values",
    "team_utility",
]
