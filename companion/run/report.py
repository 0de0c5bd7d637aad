"""The mission report: per-vehicle reports + the mission -> figures of merit and tables (pure).

``companion run`` reads the per-vehicle reports each ``companion fly`` writes, builds the
mission report with :func:`build_report`, writes it as ``DIR/report.json`` and prints
:func:`print_tables`. No file or network I/O here; numpy for the track computations.

Per-vehicle report (``DIR/vehicles/<uav>.json``, written by the agent when its process ends)
--------------------------------------------------------------------------------------------
Times ``*_s`` are mission time (the autopilot's clock, seconds) unless said otherwise::

    {
      "uav": "uav1",
      "status": "complete" | "stopped" | "failed" | ...,   # "complete": its mission ended well
      "reason": str | null,
      "events": [{"t_s": float, "kind": str, "uav": "uav1", ...}, ...],
          # kinds the agent logs: start, guided, epoch, popup_detected (threat, range_m),
          # target_visited (target), arrival (target, tot_s, error_s), team_failed, hold,
          # done (reason), failed (reason)
      "teams": [{"epoch": int, "target": "T1", "members": ["uav1", ...],
                 "t_start_s": float,        # epoch start (mission time)
                 "tot_s": float,            # the team's TOT* as mission time
                 "planned_length_m": float, "path_length_m": float, "speed_mps": float,
                 "orbits": int, "k_used": int}, ...],      # one entry per plan it flew
      "arrivals_s": {"T1": float},          # its own crossing of T1's radar boundary
      "visited_s": {"T1": float},           # when it learnt T1 was visited (first crossing)
      "track": {"t_s": [...], "east_m": [...], "north_m": [...], "heading_rad": [...]},
          # flown telemetry, ENU m and ENU heading (rad), ~10 Hz
      "commanded_turn_rate_max_deg_s": float,   # max |turn rate| of the setpoints it sent
      "turn_rate_limit_deg_s": float,           # optional (the mission's value is used)
      "popups_known": {"P1": [east_m, north_m]},  # optional: pop-ups it knew of
      "replans": int, "epochs": int,
      "tracking": {"cross_track_max_m": float, "cross_track_rms_m": float}   # optional
      "clock": {"lead": {"p50_s", "p90_s", "max_s", "windows"} | null}
          # optional: how far its clock ran ahead of its autopilot (MissionClock.lead)
      "comms": {"drops": {REASON: int}, "traffic": {"msgs_out", "bytes_out", "msgs_in",
                "bytes_in"}}      # optional: the Zenoh bus's counters
    }

Only ``uav``, ``status`` and ``track`` are required; a missing key is an empty value. Floats
may be NaN (unknown). Progress file (``DIR/vehicles/<uav>.status.json``, rewritten atomically
about once a second, read by the runner's progress display)::

    {"t_s": float, "phase": str, "target": str | null, "targets_done": ["T1", ...], ...}

Mission report (:func:`build_report`)
-------------------------------------
``{"mission", "mission_file" (the TOML flown, absolute; null if not given), "status":
"complete" | "incomplete", "reason",
"targets": {T: {"members", "tot_s", "arrivals_s": {UAV: t}, "spread_s", "tot_error_s":
{UAV: t - tot}, "missing": [members without an arrival], "dropped": [members that left the
team before flying its plan], "visited", "visited_s", "epoch"}},
"vehicles": {UAV: {"status", "reason", "distance_m", "flight_time_s",
"max_turn_rate_deg_s", "turn_rate_limit_deg_s", "max_commanded_turn_rate_deg_s",
"closest_threat_m", "closest_threat_id", "closest_threat_t_s", "lethal_margin_m",
"lethal_margin_threat_id", "lethal_margin_t_s", "inside_lethal", "cross_track_max_m",
"cross_track_rms_m", "clock_lead_p50_s", "clock_lead_p90_s", "clock_lead_max_s", "replans",
"epochs", "targets_visited", "popups_detected", "samples"}},
"events": [... every vehicle's events and the runner's, sorted by t_s (unknown last)],
"planned": {"epoch", "assignment": {UAV: T | null}, "teams": {T: {"members", "tot_s",
"t_start_s", "tot_from_start_s"}}, "starts": {UAV: {"position_m", "heading_deg", "speed_mps",
"wind_reserve_mps", "tas_per_eas", "wind_en_mps"}}},
"time_origin_s",
"popups": {P: {"detected", "detected_by", "t_s", "vehicle_m", "range_m", "reporter",
"position_m", "known_by"}},
"unreachable": {T: [{"uav", "reason", "threat"}]}, "sitl": {...}}``.

- ``unreachable`` names the targets left unvisited that the last epoch's tables could not
  reach, with the reason (which vehicle, which threat); ``sitl`` (from ``companion run``
  with the bundled SITL) gives the speed-up it sustained and the longest setpoint gap.

- ``popups`` (one entry per ``[[popup_threat]]``, empty without any) is the pop-up sensor
  service's account (``DIR/sensor.json``, :mod:`companion.run.sensor`): whether it detected
  the pop-up, which vehicle's track entered the detection circle (``detected_by``), when
  (``t_s``, mission time, interpolated between that vehicle's states) and where it was
  (``vehicle_m``, its range ``range_m``), the report's sender id (``reporter``); ``known_by``
  lists the vehicles whose own report says they knew of it (their ``popups_known``), i.e.
  that the report reached them.

Times in the report are the per-vehicle reports' mission times (the autopilots' clock: Unix
seconds with the bundled SITL); the tables print them relative to ``time_origin_s`` (T0: the
first plan's start, else the first telemetry sample).

- A team (per target) is the plan with the highest epoch that any vehicle flew to it and that
  started before the target was visited (a plan made by a member that had not yet heard of the
  visit is superseded before it is flown); its spread is max - min of its members'
  radar-boundary crossings. A member whose plan was agreed too late to make TOT* from where
  it was (its ``late_start`` event with ``flown`` false: it held and the team planned again)
  left the team before flying: it is listed under ``dropped``, not among the members.
- ``planned`` is the first epoch's plan; ``tot_from_start_s`` (TOT* minus the epoch start) is
  what ``companion plan`` reports as a team's ``tot_s``, and ``starts`` (each vehicle's state at
  that epoch's start, ``{UAV: {"position_m", "heading_deg", "speed_mps"}}``) is the
  ``--starts`` file that makes ``companion plan`` plan from the same states.
- Closest approach is measured from the flown track (segments between samples, exact
  point-segment distance, vectorised) to every threat of the mission: the known ones and all
  pop-ups (the SITL world's truth, detected or not). ``lethal_margin_m`` is the smallest
  ``distance - lethal_radius_m`` over those threats; ``inside_lethal`` is ``margin < 0``.
- Flown turn rate: heading change over windows of at least ``turn_window_s`` (0.5 s) of
  mission time, which keeps telemetry quantisation from dominating.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from companion.mission import Mission

__all__ = [
    "build_report",
    "closest_approach",
    "closest_approach_where",
    "json_safe",
    "print_tables",
    "report_markdown",
    "track_distance_m",
    "track_turn_rate_max_rad_s",
]


def track_distance_m(east_m: np.ndarray, north_m: np.ndarray) -> float:
    """Length of the flown polyline (m)."""
    e, n = np.asarray(east_m, dtype=float), np.asarray(north_m, dtype=float)
    return float(np.hypot(np.diff(e), np.diff(n)).sum()) if len(e) > 1 else 0.0


def track_turn_rate_max_rad_s(
    t_s: np.ndarray, heading_rad: np.ndarray, *, window_s: float = 0.5
) -> float:
    """Max |d heading / dt| over windows of at least ``window_s`` (unwrapped heading)."""
    t = np.asarray(t_s, dtype=float)
    psi = np.unwrap(np.asarray(heading_rad, dtype=float))
    if len(t) < 2:
        return 0.0
    j = np.searchsorted(t, t + window_s, side="left")
    ok = j < len(t)
    i, j = np.nonzero(ok)[0], j[ok]
    dt = t[j] - t[i]
    good = dt > 0
    if not np.any(good):
        return 0.0
    return float(np.max(np.abs(psi[j[good]] - psi[i[good]]) / dt[good]))


def closest_approach(east_m: np.ndarray, north_m: np.ndarray, threats_m: np.ndarray) -> np.ndarray:
    """Per threat, the smallest distance (m) from the track polyline to it, shape ``(P,)``.

    Exact point-to-segment distances over every segment of the track (one sample: the
    point), vectorised over segments x threats. ``inf`` for an empty track.
    """
    return closest_approach_where(east_m, north_m, threats_m)[0]


def closest_approach_where(
    east_m: np.ndarray, north_m: np.ndarray, threats_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`closest_approach` and where along the track it happens.

    Returns ``(distance_m (P,), where (P,))`` with ``where`` the fractional sample index of
    the closest point (``i + u`` on the segment from sample ``i`` to ``i + 1``), so its time
    is ``numpy.interp(where, arange(n), t_s)``. ``where`` is NaN for an empty track.
    """
    pts = np.column_stack([np.asarray(east_m, float), np.asarray(north_m, float)])
    c = np.asarray(threats_m, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return np.full(len(c), np.inf), np.full(len(c), np.nan)
    if len(pts) == 1:
        return np.hypot(*(c - pts[0]).T), np.zeros(len(c))
    a, b = pts[:-1, None, :], pts[1:, None, :]
    ab = b - a
    den = np.einsum("sij,sij->si", ab, ab)
    num = np.einsum("sij,sij->si", c[None, :, :] - a, ab)
    u = np.clip(np.divide(num, den, out=np.zeros_like(num), where=den > 0), 0.0, 1.0)
    closest = a + u[..., None] * ab
    d = np.hypot(closest[..., 0] - c[None, :, 0], closest[..., 1] - c[None, :, 1])
    seg = np.argmin(d, axis=0)
    cols = np.arange(len(c))
    return d[seg, cols], seg + u[seg, cols]


def _f(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def json_safe(doc: Any) -> Any:
    """A copy of ``doc`` with NaN/inf as None and numpy scalars/arrays as Python values."""
    if isinstance(doc, Mapping):
        return {str(k): json_safe(v) for k, v in doc.items()}
    if isinstance(doc, list | tuple):
        return [json_safe(v) for v in doc]
    if isinstance(doc, np.ndarray):
        return json_safe(doc.tolist())
    if isinstance(doc, bool | np.bool_):
        return bool(doc)
    if isinstance(doc, int | np.integer):
        return int(doc)
    if isinstance(doc, float | np.floating):
        return _f(doc)
    return doc


def _all_threats(mission: Mission) -> tuple[list[str], np.ndarray, np.ndarray]:
    ids = mission.threat_ids() + mission.popup_ids()
    pos = [t.position_m for t in mission.threats] + [p.position_m for p in mission.popup_threats]
    radii = [t.lethal_radius_m for t in mission.threats] + [
        p.lethal_radius_m for p in mission.popup_threats
    ]
    return ids, np.asarray(pos, dtype=float).reshape(-1, 2), np.asarray(radii, dtype=float)


def _vehicle(mission: Mission, uav_id: str, doc: Mapping[str, Any] | None) -> dict[str, Any]:
    limit = mission.uav(uav_id).turn_rate_max_deg_s
    if doc is None:
        return {
            "status": "missing",
            "reason": "no per-vehicle report",
            "turn_rate_limit_deg_s": limit,
        }
    track = doc.get("track") or {}
    t = np.asarray(track.get("t_s", []), dtype=float)
    e = np.asarray(track.get("east_m", []), dtype=float)
    n = np.asarray(track.get("north_m", []), dtype=float)
    psi = np.asarray(track.get("heading_rad", []), dtype=float)
    keep = np.isfinite(t) & np.isfinite(e) & np.isfinite(n)
    t, e, n = t[keep], e[keep], n[keep]
    psi = psi[keep] if len(psi) == len(keep) else np.zeros(0)
    ids, threats, radii = _all_threats(mission)
    d, where = closest_approach_where(e, n, threats)
    t_at = np.interp(where, np.arange(len(t)), t) if len(t) else np.full(len(where), np.nan)
    out: dict[str, Any] = {
        "status": doc.get("status"),
        "reason": doc.get("reason"),
        "distance_m": track_distance_m(e, n),
        "flight_time_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        "max_turn_rate_deg_s": math.degrees(track_turn_rate_max_rad_s(t, psi))
        if len(psi) == len(t)
        else None,
        "turn_rate_limit_deg_s": limit,
        "max_commanded_turn_rate_deg_s": _f(doc.get("commanded_turn_rate_max_deg_s")),
        "closest_threat_m": None,
        "closest_threat_id": None,
        "closest_threat_t_s": None,
        "lethal_margin_m": None,
        "lethal_margin_threat_id": None,
        "lethal_margin_t_s": None,
        "inside_lethal": False,
        "cross_track_max_m": _f((doc.get("tracking") or {}).get("cross_track_max_m")),
        "cross_track_rms_m": _f((doc.get("tracking") or {}).get("cross_track_rms_m")),
        **{f"clock_lead_{q}_s": _f(((doc.get("clock") or {}).get("lead") or {}).get(f"{q}_s"))
           for q in ("p50", "p90", "max")},
        "replans": int(doc.get("replans", 0) or 0),
        "epochs": int(doc.get("epochs", 0) or 0),
        "targets_visited": sorted((doc.get("arrivals_s") or {}).keys()),
        "popups_detected": sorted(
            {
                str(ev.get("threat"))
                for ev in doc.get("events", [])
                if ev.get("kind") == "popup_detected"
            }
        ),
        "samples": len(t),
    }
    if len(ids) and np.all(np.isfinite(d)):
        i = int(np.argmin(d))
        margin = d - radii
        k = int(np.argmin(margin))
        out.update(
            closest_threat_m=float(d[i]),
            closest_threat_id=ids[i],
            closest_threat_t_s=float(t_at[i]),
            lethal_margin_m=float(margin[k]),
            lethal_margin_threat_id=ids[k],
            lethal_margin_t_s=float(t_at[k]),
            inside_lethal=bool(margin[k] < 0.0),
        )
    return out


def _team_entries(vehicles: Mapping[str, Mapping[str, Any] | None]) -> list[dict[str, Any]]:
    out = []
    for uav, doc in sorted(vehicles.items()):
        for entry in (doc or {}).get("teams", []) or []:
            out.append({**entry, "_uav": uav})
    return out


def _dropped(doc: Mapping[str, Any] | None, epoch: int) -> bool:
    """The vehicle left this epoch's team before flying it: the plan was agreed too late for
    it to make TOT* (its ``late_start`` event with ``flown`` false; it held and replanned)."""
    return any(
        e.get("kind") == "late_start" and e.get("epoch") == epoch and not e.get("flown", True)
        for e in (doc or {}).get("events", []) or []
    )


def _targets(
    mission: Mission, vehicles: Mapping[str, Mapping[str, Any] | None]
) -> dict[str, dict[str, Any]]:
    entries = _team_entries(vehicles)
    arrivals = {u: dict((doc or {}).get("arrivals_s") or {}) for u, doc in vehicles.items()}
    out: dict[str, dict[str, Any]] = {}
    for target in mission.targets:
        tid = target.id
        got = _finite({u: arrivals[u][tid] for u in sorted(arrivals) if tid in arrivals[u]})
        told = {u: ((doc or {}).get("visited_s") or {}).get(tid) for u, doc in vehicles.items()}
        visited_at = list(_finite(told).values()) + list(got.values())
        mine = [x for x in entries if x.get("target") == tid]
        if visited_at:
            flown = [x for x in mine if (_f(x.get("t_start_s")) or -math.inf) <= min(visited_at)]
            mine = flown or mine
        last = max(mine, key=lambda x: (int(x.get("epoch", 0)), x["_uav"]), default=None)
        members = sorted(last.get("members", [])) if last else []
        epoch = int(last.get("epoch", 0)) if last else None
        dropped = [u for u in members if epoch is not None and _dropped(vehicles.get(u), epoch)]
        members = [u for u in members if u not in dropped]
        tot = _f(last.get("tot_s")) if last else None
        team_arr = [got[u] for u in members if u in got]
        out[tid] = {
            "members": members,
            "tot_s": tot,
            "epoch": epoch,
            "arrivals_s": got,
            "spread_s": float(max(team_arr) - min(team_arr)) if team_arr else None,
            "tot_error_s": {u: t - tot for u, t in got.items() if tot is not None},
            "missing": [u for u in members if u not in got],
            "dropped": dropped,
            "visited": bool(visited_at),
            "visited_s": min(visited_at) if visited_at else None,
        }
    return out


def _finite(values: Mapping[str, Any]) -> dict[str, float]:
    out = {k: _f(v) for k, v in values.items()}
    return {k: v for k, v in out.items() if v is not None}


def _planned(vehicles: Mapping[str, Mapping[str, Any] | None]) -> dict[str, Any]:
    entries = _team_entries(vehicles)
    if not entries:
        return {"epoch": None, "assignment": {u: None for u in sorted(vehicles)}, "teams": {}}
    first = min(int(x.get("epoch", 0)) for x in entries)
    now = [x for x in entries if int(x.get("epoch", 0)) == first]
    assignment: dict[str, str | None] = {u: None for u in sorted(vehicles)}
    teams: dict[str, dict[str, Any]] = {}
    for x in now:
        assignment[x["_uav"]] = x.get("target")
        tot, start = _f(x.get("tot_s")), _f(x.get("t_start_s"))
        teams.setdefault(
            str(x.get("target")),
            {
                "members": sorted(x.get("members", [])),
                "tot_s": tot,
                "t_start_s": start,
                "tot_from_start_s": tot - start if tot is not None and start is not None else None,
            },
        )
    starts = {}
    for u, doc in vehicles.items():
        for e in (doc or {}).get("epoch_log", []):
            if int(e.get("epoch", -1)) != first:
                continue
            if e.get("start"):
                starts[u] = e["start"]
            if e.get("agreed") and isinstance(e.get("assignment"), Mapping):
                # G* as agreed, also for members whose team then found no common TOT (they
                # held: no team entry) -- what companion plan reports as the assignment
                assignment.update({v: e["assignment"].get(v) for v in assignment})
    return {"epoch": first, "assignment": assignment, "teams": teams, "starts": starts}


def _time_origin(
    planned: Mapping[str, Any], vehicles: Mapping[str, Mapping[str, Any] | None]
) -> float:
    """T0 of the tables: the first plan's start, else the first telemetry sample, else 0."""
    starts = [_f(t.get("t_start_s")) for t in planned["teams"].values()]
    tracks = [((doc or {}).get("track") or {}).get("t_s") or [] for doc in vehicles.values()]
    firsts = [_f(t[0]) for t in tracks if t]
    for candidates in (starts, firsts):
        got = [t for t in candidates if t is not None]
        if got:
            return min(got)
    return 0.0


def _events(
    vehicles: Mapping[str, Mapping[str, Any] | None], extra: Iterable[Mapping[str, Any]]
) -> list[dict[str, Any]]:
    events = [
        {**ev, "uav": ev.get("uav", uav)}
        for uav, doc in vehicles.items()
        for ev in ((doc or {}).get("events") or [])
    ]
    events.extend(dict(ev) for ev in extra)

    def key(ev: Mapping[str, Any]) -> tuple[int, float, str]:
        t = _f(ev.get("t_s"))
        return (0, t, str(ev.get("uav", ""))) if t is not None else (1, 0.0, str(ev.get("uav")))

    return sorted(events, key=key)


def build_report(
    mission: Mission,
    vehicles: Mapping[str, Mapping[str, Any] | None],
    *,
    reason: str | None = None,
    extra_events: Sequence[Mapping[str, Any]] = (),
    mission_file: Path | None = None,
    sensor: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The mission report (schema in the module docstring), JSON-safe.

    Parameters
    ----------
    mission
        The mission flown.
    vehicles
        Per mission vehicle id, its per-vehicle report, or None when it wrote none.
    reason
        Why the run stopped early (a crash, a timeout...), or None. The status is
        ``"complete"`` only without a reason and with every target visited.
    extra_events
        The runner's own events (``{"t_s", "kind", ...}``), merged into ``events``.
    mission_file
        The mission's TOML file (tools such as ``tools/plot_run.py`` read it back).
    sensor
        The pop-up sensor service's detections file (``DIR/sensor.json``), or None.
    """
    vehicles = {u.id: vehicles.get(u.id) for u in mission.uavs}
    targets = _targets(mission, vehicles)
    planned = _planned(vehicles)
    unvisited = [t for t, v in targets.items() if not v["visited"]]
    if reason is None and unvisited:
        reason = f"targets not visited: {', '.join(unvisited)}"
    return json_safe(
        {
            "mission": mission.name,
            "mission_file": None if mission_file is None else str(Path(mission_file).resolve()),
            "status": "complete" if reason is None else "incomplete",
            "reason": reason,
            "targets": targets,
            "vehicles": {u: _vehicle(mission, u, doc) for u, doc in vehicles.items()},
            "events": _events(vehicles, extra_events),
            "planned": planned,
            "time_origin_s": _time_origin(planned, vehicles),
            "popups": _popups(mission, vehicles, sensor),
            "unreachable": _unreachable(targets, vehicles),
        }
    )


def _unreachable(
    targets: Mapping[str, Any], vehicles: Mapping[str, Mapping[str, Any] | None]
) -> dict[str, Any]:
    """The targets not visited that the last epoch's tables could not reach, with the reason
    (which vehicle, which threat): ``{target: [{"uav", "reason", "threat"}]}`` (never dropped
    silently: ``companion plan --json`` names them the same way)."""
    latest: dict[str, Any] = {}
    last_epoch = -1
    for doc in vehicles.values():
        for e in (doc or {}).get("epoch_log") or []:
            if e.get("unreachable") is not None and int(e.get("epoch", -1)) >= last_epoch:
                last_epoch, latest = int(e["epoch"]), e["unreachable"]
    return {t: why for t, why in latest.items() if not targets.get(t, {}).get("visited")}


def _popups(
    mission: Mission,
    vehicles: Mapping[str, Mapping[str, Any] | None],
    sensor: Mapping[str, Any] | None,
) -> dict[str, Any]:
    found = (sensor or {}).get("popups") or {}
    out = {}
    for pid, p in zip(mission.popup_ids(), mission.popup_threats, strict=True):
        d = found.get(pid) or {}
        detected = bool(d.get("detected"))
        out[pid] = {
            "detected": detected,
            "detected_by": d.get("observer") if detected else None,
            "t_s": _f(d.get("t_s")) if detected else None,
            "vehicle_m": d.get("vehicle_m") if detected else None,
            "range_m": _f(d.get("range_m")) if detected else None,
            "reporter": (sensor or {}).get("source") if detected else None,
            "position_m": list(p.position_m),
            "known_by": sorted(
                u for u, doc in vehicles.items() if pid in ((doc or {}).get("popups_known") or {})
            ),
        }
    return out


def _num(x: Any, fmt: str = ".2f", none: str = "-") -> str:
    return none if x is None else format(float(x), fmt)


def print_tables(console: Console, report: Mapping[str, Any]) -> None:
    """The per-target and per-vehicle tables and the outcome line."""
    t0 = float(report.get("time_origin_s") or 0.0)

    def rel(t: Any) -> Any:
        return None if t is None else float(t) - t0

    tt = Table(title=f"{report['mission']}: targets (times: s after T0 = the first plan's start)")
    for col in ("target", "team", "planned TOT", "arrivals on the radar boundary", "spread"):
        tt.add_column(col, justify="right" if col in ("planned TOT", "spread") else "left")
    for tid, t in report["targets"].items():
        arrivals = ", ".join(
            f"{u} {_num(rel(a))} ({_num(t['tot_error_s'].get(u), '+.2f')})"
            for u, a in t["arrivals_s"].items()
        )
        if t["missing"]:
            arrivals += ("; " if arrivals else "") + "none: " + ", ".join(t["missing"])
        if t.get("dropped"):
            arrivals += ("; " if arrivals else "") + "left (late plan): " + ", ".join(t["dropped"])
        spread = t["spread_s"]
        style = "" if spread is None else ("green" if spread < 1.0 else "red")
        tt.add_row(
            tid,
            ", ".join(t["members"]) or "-",
            _num(rel(t["tot_s"])),
            arrivals or ("-" if t["visited"] else "[red]not visited[/red]"),
            f"[{style}]{_num(spread, '.3f')}[/{style}]" if style else "-",
        )
    console.print(tt)
    vt = Table(title="vehicles")
    for col in (
        "uav",
        "status",
        "km flown",
        "max turn deg/s (cmd) / limit",
        "closest threat m",
        "lethal margin m",
        "cross-track max m",
        "replans",
        "targets",
    ):
        vt.add_column(col)
    for uav, v in report["vehicles"].items():
        margin = v.get("lethal_margin_m")
        m_style = "red" if v.get("inside_lethal") else "green"
        vt.add_row(
            uav,
            str(v.get("status")),
            _num(None if v.get("distance_m") is None else v["distance_m"] / 1000.0, ".1f"),
            f"{_num(v.get('max_turn_rate_deg_s'), '.1f')} "
            f"({_num(v.get('max_commanded_turn_rate_deg_s'), '.1f')}) / "
            f"{_num(v.get('turn_rate_limit_deg_s'), '.1f')}",
            f"{_num(v.get('closest_threat_m'), '.0f')} {v.get('closest_threat_id') or ''}",
            f"[{m_style}]{_num(margin, '.0f')}[/{m_style}]" if margin is not None else "-",
            _num(v.get("cross_track_max_m"), ".1f"),
            str(v.get("replans", "-")),
            ", ".join(v.get("targets_visited", [])) or "-",
        )
    console.print(vt)
    if report.get("popups"):
        pt = Table(title="pop-up threats (the sensor's reports)")
        for col in ("pop-up", "detected by", "at (s)", "vehicle at (m)", "known by"):
            pt.add_column(col)
        for pid, p in report["popups"].items():
            at = p.get("vehicle_m")
            pt.add_row(
                pid,
                str(p.get("detected_by") or "[red]not detected[/red]"),
                _num(rel(p.get("t_s"))),
                "-" if not at else f"({at[0]:.0f}, {at[1]:.0f})",
                ", ".join(p.get("known_by") or []) or "-",
            )
        console.print(pt)
    if report["status"] == "complete":
        console.print("[green]complete: every target visited[/green]")
    else:
        console.print(f"[red]incomplete: {report['reason']}[/red]")


def report_markdown(report: Mapping[str, Any]) -> str:
    """The report's outcome and tables as markdown (for the recording's ``/report``)."""
    outcome = (
        "complete: every target visited"
        if report["status"] == "complete"
        else (f"incomplete: {report['reason']}")
    )
    lines = [
        f"# {report['mission']}: {outcome}",
        "",
        "| target | team | planned TOT (s) | arrivals (s) | spread (s) |",
        "|---|---|---|---|---|",
    ]
    for tid, t in report["targets"].items():
        arrivals = ", ".join(f"{u} {_num(a)}" for u, a in t["arrivals_s"].items()) or "-"
        lines.append(
            f"| {tid} | {', '.join(t['members']) or '-'} | {_num(t['tot_s'])} | {arrivals} "
            f"| {_num(t['spread_s'], '.3f')} |"
        )
    lines += [
        "",
        "| uav | status | km flown | max turn (cmd) / limit deg/s | closest threat m "
        "| lethal margin m | replans |",
        "|---|---|---|---|---|---|---|",
    ]
    for uav, v in report["vehicles"].items():
        km = None if v.get("distance_m") is None else v["distance_m"] / 1000.0
        lines.append(
            f"| {uav} | {v.get('status')} | {_num(km, '.1f')} "
            f"| {_num(v.get('max_turn_rate_deg_s'), '.1f')} "
            f"({_num(v.get('max_commanded_turn_rate_deg_s'), '.1f')}) / "
            f"{_num(v.get('turn_rate_limit_deg_s'), '.1f')} "
            f"| {_num(v.get('closest_threat_m'), '.0f')} {v.get('closest_threat_id') or ''} "
            f"| {_num(v.get('lethal_margin_m'), '.0f')} | {v.get('replans', '-')} |"
        )
    return "\n".join(lines) + "\n"
