"""Shared set-up of the intercept-manager studies (Fig. 8, Fig. 10 of Beard et al. 2002).

Candidate paths come from ``companion.planner``: the threat Voronoi graph
(``build_threat_graph``) and its k-best paths (``k_best_paths``). Every path is cut where it
enters the target's radar circle and re-costed there (``truncate_at_circle`` +
``polyline_threat_cost``), since TOT is measured to that boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.geometry import truncate_at_circle
from companion.planner import ThreatGraph, build_threat_graph, k_best_paths, polyline_threat_cost

PLANNER = "companion.planner.k_best_paths"
ALPHA_M4 = 6.25e14
KAPPA = 0.25
SPEED_MIN_MPS, SPEED_MAX_MPS = 100.0, 150.0
SPEED_NOM_MPS = 0.5 * (SPEED_MIN_MPS + SPEED_MAX_MPS)
TURN_RATE_RAD_S = 0.9 * math.radians(12.0)  # TG's c: 90 % of a 12 deg/s vehicle limit
ORBIT_TIME_S = 2.0 * math.pi / TURN_RATE_RAD_S


@dataclass(frozen=True)
class Layout:
    """A fixed world: region, vehicle starts, one target with its radar radius (ENU metres)."""

    region_m: tuple[float, float, float, float]
    starts_m: dict[str, tuple[float, float]]
    target_m: tuple[float, float]
    radar_radius_m: float
    clearance_m: float = 2000.0  # no random threat closer than this to a start or the target

    def random_threats(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` uniform threats in the region, away from the starts and the target."""
        e0, e1, n0, n1 = self.region_m
        keep = np.array([self.target_m, *self.starts_m.values()])
        out = np.empty((0, 2))
        while out.shape[0] < n:
            p = rng.uniform([e0, n0], [e1, n1], size=(2 * n, 2))
            d = np.hypot(*(p[:, None, :] - keep[None, :, :]).transpose(2, 0, 1)).min(axis=1)
            out = np.vstack([out, p[d > self.clearance_m]])
        return out[:n]


@dataclass
class Candidates:
    """Boundary-truncated candidates of every vehicle of a layout for one threat set."""

    layout: Layout
    threats_m: np.ndarray
    graph: ThreatGraph = field(init=False)
    _asked: dict[str, int] = field(init=False, default_factory=dict)
    _paths: dict[str, list[np.ndarray]] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.graph = build_threat_graph(
            self.threats_m, self.layout.region_m, alpha=ALPHA_M4, kappa=KAPPA
        )

    def waypoints(self, uav: str, k: int) -> list[np.ndarray]:
        """The ``k`` best paths of ``uav`` (fewer if there are no more), cut at the radar.

        k-best lists are prefixes of each other, so a larger ``k`` recomputes and extends.
        """
        have = self._paths.get(uav, [])
        if len(have) < k and (uav not in self._paths or len(have) == self._asked[uav]):
            goal = np.asarray(self.layout.target_m, dtype=float)
            paths = k_best_paths(self.graph, np.asarray(self.layout.starts_m[uav]), goal, k)
            r = self.layout.radar_radius_m
            have = [truncate_at_circle(np.asarray(p.waypoints_m), goal, r) for p in paths]
            self._paths[uav] = have
            self._asked[uav] = k
        return have[:k]

    def __call__(self, uav: str, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``plan_team``'s candidate source: (lengths_m, threat_costs) of the k best."""
        paths = self.waypoints(uav, k)
        lengths = np.array([np.hypot(*np.diff(w, axis=0).T).sum() for w in paths])
        threats = np.array([polyline_threat_cost(w, self.threats_m, ALPHA_M4) for w in paths])
        return lengths, threats


def limits(_uav: str) -> dict[str, float]:
    """``plan_team``'s limits: the same speed range and turn rate for every vehicle."""
    return {
        "speed_min_mps": SPEED_MIN_MPS,
        "speed_max_mps": SPEED_MAX_MPS,
        "speed_nom_mps": SPEED_NOM_MPS,
        "orbit_time_s": ORBIT_TIME_S,
    }
