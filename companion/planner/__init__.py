"""Path planner (Beard et al. 2002, Sec. III-A): threat Voronoi graph, eq. (1)-(3), k-best paths.

Pure: numpy and scipy only, no I/O. Build the graph once per threat set with
:func:`build_threat_graph`, then ask :func:`k_best_paths` for any start/goal pair.
Units: ENU metres; ``alpha`` in m^4 (threat costs then in m); ``kappa`` in [0, 1].
"""

from companion.planner.costs import edge_costs, edge_threat_costs, polyline_threat_cost
from companion.planner.kbest import k_shortest_simple_paths
from companion.planner.paths import (
    CandidatePath,
    QueryGraph,
    k_best_paths,
    prepare_goals,
    query_graph,
)
from companion.planner.voronoi import Region, ThreatGraph, build_threat_graph

__all__ = [
    "CandidatePath",
    "QueryGraph",
    "Region",
    "ThreatGraph",
    "build_threat_graph",
    "edge_costs",
    "edge_threat_costs",
    "k_best_paths",
    "k_shortest_simple_paths",
    "polyline_threat_cost",
    "prepare_goals",
    "query_graph",
]
