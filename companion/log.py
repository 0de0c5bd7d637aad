"""Rerun logging of a mission: entity paths, blueprint and thin logging calls in one place.

This is the only module of ``companion`` that imports :mod:`rerun`. One :class:`MissionLog` per
process writes one ``.rrd`` file (no viewer, no network). Every process of a mission logs with
the same application id (:data:`APPLICATION_ID`) and the same recording id, chosen by the
caller (``companion run`` passes one id to every ``companion fly``), so the per-process files
are parts of ONE recording: :func:`merge_recordings` concatenates them (``rerun rrd merge``)
into the mission's ``mission.rrd``, which ``rerun mission.rrd`` opens.

Frames and units
----------------
The map is the mission's ENU plane in metres, logged in a screen frame: 2D x = east,
y = -north, because rerun's 2D views always draw y downwards (so north is up on screen);
:func:`_screen` is the one place that converts. Headings are ENU radians (0 = east,
counter-clockwise). Time is the mission clock (the autopilot's) on the :data:`TIMELINE`
timeline ``sim_time``: Unix seconds (the bundled SITL and GPS-timed autopilots give them;
any ``t_s >= UNIX_TIME_MIN_S``) are logged as timestamps, boot/simulation seconds as
durations; every process of one mission uses the same clock, so the parts agree. A
non-finite ``t_s`` logs at the stream's previous time. Static data (region, known threats,
targets, graph) has no time.

Entity paths (see the ``PATH_*`` constants)::

    /map/region                      Boxes2D, static
    /map/threats/known               Points2D (labels = threat ids), static
    /map/threats/known/lethal        Ellipses2D lethal circles, static
    /map/threats/popup/<id>          Points2D + .../lethal Ellipses2D, at detection time
    /map/targets                     Points2D (labels = target ids), static
    /map/targets/radar               Ellipses2D radar circles, static
    /map/graph                       LineStrips2D Voronoi graph edges, static
    /map/uavs/<uav>/candidates/<T>   LineStrips2D k-best candidates of an epoch
    /map/uavs/<uav>/path             LineStrips2D chosen (waypoint) path
    /map/uavs/<uav>/trajectory       LineStrips2D TG plan (sampled trajectory)
    /map/uavs/<uav>/track            LineStrips2D flown track, the piece being flown
    /map/uavs/<uav>/track/<k>        LineStrips2D flown track, finished piece k
    /map/uavs/<uav>/pose             Arrows2D current pose (10 Hz, batched)
    /coordination/<T>/<uav>          LineStrips2D coordination function segments (x: TOT
                                     from the epoch start, s)
    /coordination/<T>/tot            LineStrips2D vertical marker at TOT*
    /map/uavs/<uav>/start            Points2D start position, static
    /plots/<quantity>/<uav or T>     Scalars (tot_s, tracking_error_m, arrival_spread_s...)
    /assignment                      TextDocument (markdown) of the agreed assignment
    /teams/<T>                       TextDocument (markdown) of a team's TOT and functions
    /events/<process>                TextLog
    /report                          TextDocument (markdown) of the mission report

The coordination functions are drawn in a 2D plot space with x = TOT (s) and y = cost scaled
so the plot is about square (:func:`coordination_strips`); the true costs are in the team's
text document.

Batching: :meth:`MissionLog.pose` and :meth:`MissionLog.scalars` are called at ~10 Hz; they
are buffered and written with ``send_columns`` every ``batch_size`` samples (and on
:meth:`MissionLog.close`). The flown track is decimated to one point per ``track_step_s``
of mission time and logged in pieces: the current piece is re-logged at every batch, and
once it holds ``track_piece_points`` points it is logged once as ``track/<k>`` (at its last
point's time, so scrubbing the timeline shows the track flown so far) and a new piece
starts. The file grows linearly with the flight, not quadratically.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zlib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

__all__ = [
    "APPLICATION_ID",
    "PATH_ASSIGNMENT",
    "PATH_COORDINATION",
    "PATH_EVENTS",
    "PATH_GRAPH",
    "PATH_MAP",
    "PATH_PLOTS",
    "PATH_POPUP",
    "PATH_REGION",
    "PATH_REPORT",
    "PATH_TARGETS",
    "PATH_TEAMS",
    "PATH_THREATS",
    "PLOT_QUANTITIES",
    "TIMELINE",
    "UNIX_TIME_MIN_S",
    "MissionLog",
    "RecordingError",
    "coordination_strips",
    "default_blueprint",
    "merge_recordings",
    "recording_entities",
    "recording_rows",
    "rerun_cli",
    "uav_path",
    "verify_recording",
]

APPLICATION_ID = "coop_strike"
TIMELINE = "sim_time"
#: Mission times from this value on are Unix seconds (logged as timestamps), below it boot
#: or simulation seconds (logged as durations). 1e9 s is 2001-09-09.
UNIX_TIME_MIN_S = 1e9

PATH_MAP = "/map"
PATH_REGION = "/map/region"
PATH_THREATS = "/map/threats/known"
PATH_POPUP = "/map/threats/popup"
PATH_TARGETS = "/map/targets"
PATH_GRAPH = "/map/graph"
PATH_UAVS = "/map/uavs"
PATH_COORDINATION = "/coordination"
PATH_PLOTS = "/plots"
PATH_ASSIGNMENT = "/assignment"
PATH_TEAMS = "/teams"
PATH_EVENTS = "/events"
PATH_REPORT = "/report"

#: Quantities that get their own plot in the default blueprint (the names the agent and the
#: runner log; any other name is logged too and shows in the "all plots" view).
PLOT_QUANTITIES = ("tot_s", "arrival_spread_s", "tracking_error_m", "turn_rate_cmd_deg_s")

_PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
    (127, 127, 127),
)
_THREAT_RGB = (200, 40, 40)
_POPUP_RGB = (255, 0, 160)
_TARGET_RGB = (30, 30, 30)
_RADAR_RGB = (240, 170, 0)
_GRAPH_RGB = (170, 170, 170)
_ARROW_M = 600.0


class RecordingError(RuntimeError):
    """A .rrd file failed verification, or the rerun CLI failed."""


def uav_path(uav_id: str, leaf: str) -> str:
    """Entity path of one vehicle's ``leaf`` (``path``, ``pose``, ``candidates/T3``...)."""
    return f"{PATH_UAVS}/{uav_id}/{leaf}"


def _color(key: str) -> tuple[int, int, int]:
    # crc32, not hash(): the colour of a vehicle must be the same in every process.
    return _PALETTE[zlib.crc32(key.encode()) % len(_PALETTE)]


def _screen(a: Any) -> np.ndarray:
    """ENU points ``(..., 2)`` to the map's screen frame: x = east, y = -north.

    Rerun's 2D views always draw y downwards (rerun issue #1387), so north is negated to put
    it up on screen. Every map position goes through here.
    """
    p = np.array(a, dtype=float)
    p = p.reshape(-1, 2) if p.ndim < 2 else p
    p[..., 1] *= -1.0
    return p


def coordination_strips(
    segments_by_member: Mapping[str, Sequence[Sequence[float]]], tot_s: float | None
) -> tuple[dict[str, list[np.ndarray]], np.ndarray | None, float]:
    """Coordination functions as 2D line strips in a square-ish plot space (pure numpy).

    Parameters
    ----------
    segments_by_member
        Per member, segments ``[[tot_lo_s, tot_hi_s, cost_at_lo, cost_at_hi], ...]``.
    tot_s
        The team's TOT* (s, same origin as the segments) or None.

    Returns
    -------
    strips, tot_marker, cost_scale
        Per member a list of ``(2, 2)`` strips ``[[tot, y], [tot, y]]`` with
        ``y = -cost * cost_scale`` (negated: rerun's 2D views draw y downwards, so a higher
        cost is drawn higher); a vertical ``(2, 2)`` strip at TOT* spanning the plotted
        costs (None without TOT*); ``cost_scale`` makes the y extent equal the x extent.
    """
    segs = {
        m: np.asarray(s, dtype=float).reshape(-1, 4) for m, s in sorted(segments_by_member.items())
    }
    every = np.concatenate([s for s in segs.values()] + [np.zeros((0, 4))])
    every = every[np.all(np.isfinite(every), axis=1)]
    if len(every) == 0:
        return {m: [] for m in segs}, None, 1.0
    x_span = float(np.ptp(every[:, :2])) or 1.0
    c_lo, c_hi = float(every[:, 2:].min()), float(every[:, 2:].max())
    scale = x_span / ((c_hi - c_lo) or max(abs(c_hi), 1.0))
    strips = {
        m: [np.array([[a, -ca * scale], [b, -cb * scale]]) for a, b, ca, cb in s if np.isfinite(ca)]
        for m, s in segs.items()
    }
    marker = None
    if tot_s is not None and np.isfinite(tot_s):
        marker = np.array([[tot_s, -c_lo * scale], [tot_s, -c_hi * scale]])
    return strips, marker, scale


def _time_column(t_s: np.ndarray) -> rr.TimeColumn:
    """The :data:`TIMELINE` column of a batch (timestamps for Unix times, else durations)."""
    if len(t_s) and float(np.min(t_s)) >= UNIX_TIME_MIN_S:
        return rr.TimeColumn(TIMELINE, timestamp=t_s)
    return rr.TimeColumn(TIMELINE, duration=t_s)


def _circle_half_sizes(radii_m: Iterable[float]) -> np.ndarray:
    r = np.asarray(list(radii_m), dtype=float).reshape(-1, 1)
    return np.hstack([r, r])


def default_blueprint() -> rrb.Blueprint:
    """Map (2D) on the left; plots, coordination functions and text on the right."""
    plots = [rrb.TimeSeriesView(origin=f"{PATH_PLOTS}/{q}", name=q) for q in PLOT_QUANTITIES]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin=PATH_MAP, name="Map (ENU m)"),
            rrb.Vertical(
                rrb.Tabs(
                    *plots,
                    rrb.TimeSeriesView(origin=PATH_PLOTS, name="all plots"),
                    rrb.Spatial2DView(origin=PATH_COORDINATION, name="Coordination (TOT s)"),
                ),
                rrb.Tabs(
                    rrb.TextLogView(origin=PATH_EVENTS, name="Events"),
                    rrb.TextDocumentView(origin=PATH_ASSIGNMENT, name="Assignment"),
                    rrb.TextDocumentView(origin=PATH_TEAMS, name="Teams"),
                    rrb.TextDocumentView(origin=PATH_REPORT, name="Report"),
                ),
                row_shares=[3, 2],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class _Series:
    """Buffered samples of one entity, flushed with ``send_columns``."""

    def __init__(self) -> None:
        self.t_s: list[float] = []
        self.values: list[Any] = []

    def add(self, t_s: float, value: Any) -> None:
        self.t_s.append(float(t_s))
        self.values.append(value)

    def take(self) -> tuple[np.ndarray, list[Any]]:
        t, v = np.asarray(self.t_s, dtype=float), self.values
        self.t_s, self.values = [], []
        return t, v


class MissionLog:
    """One process's part of a mission recording, written to a ``.rrd`` file.

    Parameters
    ----------
    path
        Output file (its folder is created). Nothing is sent over the network.
    recording_id
        Shared by every process of one mission, so their files merge into one recording.
    process_name
        Names this process's text log (``/events/<process_name>``).
    blueprint
        Store :func:`default_blueprint` as the file's default blueprint.
    batch_size
        Pose/scalar samples buffered per entity before they are written.
    track_step_s
        Mission-time spacing of the points of the flown track.
    track_piece_points
        Points per finished piece of the flown track.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        recording_id: str,
        process_name: str,
        blueprint: bool = True,
        batch_size: int = 100,
        track_step_s: float = 1.0,
        track_piece_points: int = 200,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.process_name = process_name
        self._batch = max(1, int(batch_size))
        self._track_step_s = float(track_step_s)
        self._piece_points = max(2, int(track_piece_points))
        self._pieces: dict[str, int] = {}
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        self._rec.save(self.path, default_blueprint=default_blueprint() if blueprint else None)
        self._poses: dict[str, _Series] = {}
        self._tracks: dict[str, list[tuple[float, float, float]]] = {}
        self._scalars: dict[str, _Series] = {}
        self._closed = False

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> MissionLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Write the buffered samples, flush and close the file (idempotent)."""
        if self._closed:
            return
        self.flush()
        self._rec.flush()
        self._rec.disconnect()
        self._closed = True

    def flush(self) -> None:
        """Write every buffered pose and scalar sample now."""
        for uav_id in list(self._poses):
            self._flush_pose(uav_id)
        for path in list(self._scalars):
            self._flush_scalar(path)

    def _at(self, t_s: float) -> None:
        t = float(t_s)
        if not np.isfinite(t):
            return  # unknown time: the entry keeps the stream's previous time
        if t >= UNIX_TIME_MIN_S:
            self._rec.set_time(TIMELINE, timestamp=t)
        else:
            self._rec.set_time(TIMELINE, duration=t)

    # -- static world ------------------------------------------------------------------------
    def world(self, mission: Any, graph_edges_m: np.ndarray | None = None) -> None:
        """Region, known threats, targets with radar circles and the Voronoi graph (static).

        ``mission`` is a :class:`companion.mission.Mission`; ``graph_edges_m`` an ``(E, 2, 2)``
        array of edge end points (``graph.nodes_m[graph.edges]``) or None.
        """
        log = self._rec.log
        r = mission.mission.region_m
        log(
            PATH_REGION,
            rr.Boxes2D(
                mins=_screen([[r.east_min, r.north_max]]),
                sizes=[[r.east_max - r.east_min, r.north_max - r.north_min]],
                labels=[mission.name],
                colors=[(90, 90, 90)],
            ),
            static=True,
        )
        threats = _screen([t.position_m for t in mission.threats])
        log(
            PATH_THREATS,
            rr.Points2D(threats, labels=mission.threat_ids(), colors=[_THREAT_RGB], radii=150.0),
            static=True,
        )
        log(
            f"{PATH_THREATS}/lethal",
            rr.Ellipses2D(
                centers=threats,
                half_sizes=_circle_half_sizes(t.lethal_radius_m for t in mission.threats),
                colors=[_THREAT_RGB],
            ),
            static=True,
        )
        targets = _screen([t.position_m for t in mission.targets])
        log(
            PATH_TARGETS,
            rr.Points2D(
                targets,
                labels=[t.id for t in mission.targets],
                colors=[_TARGET_RGB],
                radii=250.0,
                show_labels=True,
            ),
            static=True,
        )
        log(
            f"{PATH_TARGETS}/radar",
            rr.Ellipses2D(
                centers=targets,
                half_sizes=_circle_half_sizes(t.radar_radius_m for t in mission.targets),
                colors=[_RADAR_RGB],
            ),
            static=True,
        )
        if graph_edges_m is not None:
            edges = _screen(np.asarray(graph_edges_m, dtype=float).reshape(-1, 2, 2))
            log(
                PATH_GRAPH,
                rr.LineStrips2D(list(edges), colors=[_GRAPH_RGB], radii=20.0, draw_order=-10.0),
                static=True,
            )
        for u in mission.uavs:
            self._rec.log(
                uav_path(u.id, "start"),
                rr.Points2D(
                    _screen([u.start_m]), labels=[u.id], colors=[_color(u.id)], radii=200.0
                ),
                static=True,
            )

    def popup(
        self, threat_id: str, position_m: Sequence[float], lethal_radius_m: float, t_s: float
    ) -> None:
        """A pop-up threat, appearing at its detection time ``t_s``."""
        self._at(t_s)
        path = f"{PATH_POPUP}/{threat_id}"
        self._rec.log(
            path,
            rr.Points2D(_screen(position_m), labels=[threat_id], colors=[_POPUP_RGB], radii=200.0),
        )
        self._rec.log(
            f"{path}/lethal",
            rr.Ellipses2D(
                centers=_screen(position_m),
                half_sizes=_circle_half_sizes([lethal_radius_m]),
                colors=[_POPUP_RGB],
            ),
        )

    # -- plans -------------------------------------------------------------------------------
    def candidates(
        self, uav_id: str, target_id: str, waypoints_list: Sequence[Any], t_s: float
    ) -> None:
        """A vehicle's k-best candidate paths (each ``(n, 2)`` ENU m) to one target."""
        self._at(t_s)
        strips = [_screen(w) for w in waypoints_list]
        rgb = _color(uav_id)
        self._rec.log(
            uav_path(uav_id, f"candidates/{target_id}"),
            rr.LineStrips2D(strips, colors=[(*rgb, 70)], radii=25.0, draw_order=-5.0),
        )

    def chosen_path(self, uav_id: str, target_id: str, waypoints_m: Any, t_s: float) -> None:
        """The waypoint path a vehicle flies to ``target_id`` (cut at its radar boundary)."""
        self._at(t_s)
        self._rec.log(
            uav_path(uav_id, "path"),
            rr.LineStrips2D(
                [_screen(waypoints_m)],
                colors=[_color(uav_id)],
                radii=45.0,
                labels=[f"{uav_id} -> {target_id}"],
            ),
        )

    def trajectory(self, uav_id: str, east_m: Any, north_m: Any, t_s: float) -> None:
        """The TG's planned trajectory (sampled positions, ENU m)."""
        self._at(t_s)
        pts = _screen(np.column_stack([np.asarray(east_m, float), np.asarray(north_m, float)]))
        self._rec.log(
            uav_path(uav_id, "trajectory"),
            rr.LineStrips2D([pts], colors=[(*_color(uav_id), 160)], radii=25.0),
        )

    def assignment(self, assigned: Mapping[str, str | None], value: float, t_s: float) -> None:
        """The agreed target assignment ``{uav: target or None}`` and its value V(G)."""
        self._at(t_s)
        rows = "\n".join(f"| {u} | {t or '-'} |" for u, t in sorted(assigned.items()))
        text = f"## Assignment at t = {t_s:.1f} s\n\nV(G) = {value:.4g}\n\n| UAV | target |\n"
        self._rec.log(
            PATH_ASSIGNMENT,
            rr.TextDocument(text + "|---|---|\n" + rows, media_type="text/markdown"),
        )

    def team(
        self,
        target_id: str,
        members: Sequence[str],
        tot_s: float | None,
        coordination: Mapping[str, Sequence[Sequence[float]]],
        t_s: float,
    ) -> None:
        """A team's TOT* and its members' coordination functions, logged at the epoch start.

        ``t_s`` is the epoch's start (mission time) and ``tot_s`` the team's TOT* as mission
        time; ``coordination`` maps each member to segments ``[[tot_lo_s, tot_hi_s,
        cost_at_lo, cost_at_hi], ...]`` whose TOTs are durations from the epoch start (as
        :mod:`companion.intercept` returns them). The plot's x axis is that duration.
        """
        self._at(t_s)
        tot_rel_s = None if tot_s is None else float(tot_s) - float(t_s)
        strips, marker, scale = coordination_strips(coordination, tot_rel_s)
        for member, member_strips in strips.items():
            self._rec.log(
                f"{PATH_COORDINATION}/{target_id}/{member}",
                rr.LineStrips2D(
                    member_strips,
                    colors=[_color(member)],
                    radii=0.004 * max(1.0, _span(strips)),
                    labels=[member] * len(member_strips),
                ),
            )
        if marker is not None:
            self._rec.log(
                f"{PATH_COORDINATION}/{target_id}/tot",
                rr.LineStrips2D(
                    [marker], colors=[(0, 0, 0)], labels=[f"TOT* = start + {tot_rel_s:.2f} s"]
                ),
            )
        tot_text = (
            "none (no common TOT)"
            if tot_s is None
            else f"{tot_s:.2f} s (epoch start + {tot_rel_s:.2f} s)"
        )
        lines = [
            f"## Team {target_id}, epoch start t = {t_s:.2f} s",
            "",
            f"members: {', '.join(members)}; TOT* = {tot_text}",
            f"(plot: x = TOT from the epoch start, y = cost x {scale:.3g})",
            "",
            "| member | TOT lo (s from start) | TOT hi | cost lo | cost hi |",
            "|---|---|---|---|---|",
        ]
        for member, segs in sorted(coordination.items()):
            for lo, hi, c_lo, c_hi in np.asarray(segs, dtype=float).reshape(-1, 4):
                lines.append(f"| {member} | {lo:.2f} | {hi:.2f} | {c_lo:.1f} | {c_hi:.1f} |")
        self._rec.log(
            f"{PATH_TEAMS}/{target_id}",
            rr.TextDocument("\n".join(lines), media_type="text/markdown"),
        )

    # -- flight ------------------------------------------------------------------------------
    def pose(
        self, uav_id: str, t_s: float, east_m: float, north_m: float, heading_rad: float
    ) -> None:
        """One pose sample (ENU m, ENU heading rad); buffered, written every ``batch_size``."""
        if uav_id not in self._poses:
            self._poses[uav_id] = _Series()
            self._rec.log(
                uav_path(uav_id, "pose"),
                rr.Arrows2D.from_fields(colors=[_color(uav_id)], radii=40.0, labels=[uav_id]),
                static=True,
            )
        series = self._poses[uav_id]
        series.add(t_s, (float(east_m), float(north_m), float(heading_rad)))
        track = self._tracks.setdefault(uav_id, [])
        if not track or t_s - track[-1][0] >= self._track_step_s:
            track.append((float(t_s), float(east_m), float(north_m)))
        if len(series.t_s) >= self._batch:
            self._flush_pose(uav_id)

    def _flush_pose(self, uav_id: str) -> None:
        t, values = self._poses[uav_id].take()
        if len(t) == 0:
            return
        v = np.asarray(values, dtype=float)
        vectors = _ARROW_M * _screen(np.column_stack([np.cos(v[:, 2]), np.sin(v[:, 2])]))
        self._rec.send_columns(
            uav_path(uav_id, "pose"),
            indexes=[_time_column(t)],
            columns=rr.Arrows2D.columns(origins=_screen(v[:, :2]), vectors=vectors),
        )
        piece = self._tracks[uav_id]
        rgb = _color(uav_id)
        if len(piece) >= self._piece_points:
            k = self._pieces.get(uav_id, 0)
            self._at(piece[-1][0])
            self._rec.log(
                uav_path(uav_id, f"track/{k}"),
                rr.LineStrips2D([_screen([p[1:] for p in piece])], colors=[rgb], radii=30.0),
            )
            self._pieces[uav_id] = k + 1
            self._tracks[uav_id] = piece = [piece[-1]]
        track = _screen([p[1:] for p in piece] + [tuple(v[-1, :2])])
        self._at(float(t[-1]))
        self._rec.log(
            uav_path(uav_id, "track"),
            rr.LineStrips2D([track], colors=[rgb], radii=30.0, labels=[uav_id]),
        )

    def scalars(self, uav_id: str, t_s: float, **values: float) -> None:
        """Scalar samples of one vehicle, each under ``/plots/<name>/<uav_id>``; buffered."""
        for name, value in values.items():
            path = f"{PATH_PLOTS}/{name}/{uav_id}"
            series = self._scalars.setdefault(path, _Series())
            series.add(t_s, float(value))
            if len(series.t_s) >= self._batch:
                self._flush_scalar(path)

    def _flush_scalar(self, path: str) -> None:
        t, values = self._scalars[path].take()
        if len(t) == 0:
            return
        self._rec.send_columns(
            path,
            indexes=[_time_column(t)],
            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)),
        )

    def report(self, markdown: str, t_s: float) -> None:
        """The mission report (markdown), shown from mission time ``t_s`` on."""
        self._at(t_s)
        self._rec.log(PATH_REPORT, rr.TextDocument(markdown, media_type="text/markdown"))

    def event(self, t_s: float, text: str, *, level: str = "INFO") -> None:
        """A text log entry of this process at mission time ``t_s``."""
        self._at(t_s)
        self._rec.log(f"{PATH_EVENTS}/{self.process_name}", rr.TextLog(text, level=level))


def _span(strips: Mapping[str, list[np.ndarray]]) -> float:
    pts = [s for member in strips.values() for s in member]
    return float(np.ptp(np.vstack(pts)[:, 0])) if pts else 1.0


# -- files ----------------------------------------------------------------------------------
def rerun_cli() -> str:
    """Path of the ``rerun`` executable: beside this Python, on PATH, or rerun_cli's binary."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    found = shutil.which("rerun")
    if found:
        return found
    import rerun_cli as _cli  # the wheel that ships the binary

    return str(Path(_cli.__file__).with_name("rerun"))


def _run_cli(args: Sequence[str], *, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    try:
        proc = subprocess.run(
            [rerun_cli(), *args], capture_output=True, text=True, timeout=timeout_s, check=False
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise RecordingError(f"rerun {' '.join(args)}: {exc}") from exc
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
        raise RecordingError(f"rerun {' '.join(args)} exited {proc.returncode}: {tail}")
    return proc


def merge_recordings(parts: Sequence[Path], out: Path) -> Path:
    """Merge per-process ``.rrd`` parts into one file with ``rerun rrd merge``.

    A part cut short (its process was killed: no footer) is merged as far as it can be read
    (``--continue-on-error``). Writes through a temporary file, so ``out`` is never partial.
    """
    parts = [Path(p) for p in parts]
    if not parts:
        raise RecordingError("no .rrd parts to merge")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.rrd")
    try:
        _run_cli(["rrd", "merge", "--continue-on-error", "-o", str(tmp), *map(str, parts)])
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def verify_recording(path: Path) -> None:
    """Run ``rerun rrd verify`` on ``path``; raise :class:`RecordingError` on failure."""
    if not Path(path).is_file():
        raise RecordingError(f"{path}: no such file")
    _run_cli(["rrd", "verify", str(path)])


_CHUNK = re.compile(
    r"^Chunk\(\S+\) with (?P<rows>\d+) rows \(.*?\) - (?P<path>/\S*) - data columns: \[(.*)\]"
)
_STORE_KIND = re.compile(r"^\s*(Recording|Blueprint),\s*$")
_STORE_ID = re.compile(r'^\s*"(?P<id>[^"]*)",\s*$')


def recording_entities(path: Path) -> dict[str, dict[str, set[str]]]:
    """Entity paths and component names of the recordings in a ``.rrd`` (via ``rrd print``).

    Returns ``{recording_id: {entity_path: {"Points2D:positions", ...}}}`` for the
    ``Recording`` stores only (blueprints are left out). Meant for tests and checks.
    """
    out: dict[str, dict[str, set[str]]] = {}
    for store, entity, _rows, components in _chunks(path):
        out.setdefault(store, {}).setdefault(entity, set()).update(components)
    return out


def recording_rows(path: Path) -> dict[str, dict[str, int]]:
    """Rows (log calls or ``send_columns`` rows) per entity: ``{recording_id: {path: n}}``."""
    out: dict[str, dict[str, int]] = {}
    for store, entity, rows, _components in _chunks(path):
        per = out.setdefault(store, {})
        per[entity] = per.get(entity, 0) + rows
    return out


def _chunks(path: Path) -> list[tuple[str, str, int, list[str]]]:
    """``(recording_id, entity_path, rows, components)`` of every chunk of a Recording store."""
    text = _run_cli(["rrd", "print", str(path)]).stdout
    chunks: list[tuple[str, str, int, list[str]]] = []
    pending: str | None = None  # kind of the StoreInfo being read
    quoted: list[str] = []  # its quoted fields: application id, then store id
    store: str | None = None  # recording id of the chunks that follow (None: a blueprint)
    for line in text.splitlines():
        if (kind := _STORE_KIND.match(line)) is not None:
            pending, quoted = kind.group(1), []
        elif pending is not None and (q := _STORE_ID.match(line)) is not None:
            quoted.append(q.group("id"))
            if len(quoted) == 2:
                store = quoted[1] if pending == "Recording" else None
                pending = None
        elif store is not None and (c := _CHUNK.match(line)) is not None:
            chunks.append((store, c.group("path"), int(c.group("rows")), c.group(3).split()))
    return chunks
