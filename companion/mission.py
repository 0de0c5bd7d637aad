"""Mission files: schema, loading and validation.

A mission is a TOML file decoded into frozen :mod:`msgspec` Structs. Positions are ENU metres
``[east, north]`` from ``home``; headings are compass degrees (0 = north, clockwise); every key
that carries a unit names it (``_m``, ``_deg``, ``_mps``, ``_deg_s``...).

Tables (defaults in brackets)::

    [mission]   name, home = {lat_deg, lon_deg, alt_m},
                region_m = {east_min, east_max, north_min, north_max}
    [planner]   k [10] candidate paths per (vehicle, target); kappa [0.25] length weight of
                eq. (3); alpha [6.25e14] threat scale of eq. (1), unit m^4, so that a threat
                cost is a length in metres: at the default, one metre flown 5 km from a single
                threat costs as much as one metre of length ((5 km)^4 = 6.25e14 m^4)
    [assignment] epsilon [0.01] tie-break weight of V(G); selectivity [1.0] the b_i of eq. (6)
    [intercept] k_max [80] adaptive-k limit; max_orbits [4] loiter orbits a member may add;
                speed_margin [0.05] share of the speed range kept in reserve at each end
                when TOT* is chosen (it absorbs what the TG cannot length-match and
                leaves the autopilot speed to catch up with the reference);
                max_delay_s [900] longest loiter a member may add (as many orbits as the
                gap to its team needs) before the team fails and is re-assigned
    [trajectory] turn_rate_margin [0.9] TG turn rate c as a share of the vehicle's limit
                 accel_margin [0.8] TG speed-ramp acceleration as a share of accel_max_mps2
    [link]      setpoint_rate_hz [20]
    [[uav]]     id, start_m, heading_deg, altitude_m, speed_min_mps, speed_max_mps,
                turn_rate_max_deg_s, accel_max_mps2 [2.0], sysid [index + 1]
    [[target]]  id, position_m, radar_radius_m, priority [1.0]
    [[threat]]  position_m, lethal_radius_m [500.0], id [auto]        (known a priori)
    [[popup_threat]] position_m, detect_radius_m, lethal_radius_m [500.0], id [auto]
                (unknown until a vehicle comes within detect_radius_m)

Bad input raises :class:`MissionError`, whose message names the file, the field path (as
``uav[2].speed_min_mps``) and the offending value; the CLI turns it into exit code 2.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np

__all__ = [
    "Assignment",
    "Home",
    "Intercept",
    "Link",
    "Mission",
    "MissionError",
    "MissionInfo",
    "Planner",
    "PopupThreat",
    "Region",
    "Target",
    "Threat",
    "TrajectoryConfig",
    "Uav",
    "load_mission",
    "mission_from_dict",
]

Finite = Annotated[float, msgspec.Meta(ge=-1e9, le=1e9)]
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e9)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
Point = Annotated[list[Finite], msgspec.Meta(min_length=2, max_length=2)]
Ident = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]


class _Strict(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


class Home(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    lat_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)]
    alt_m: Annotated[float, msgspec.Meta(ge=-500.0, le=10000.0)] = 0.0

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.lat_deg, self.lon_deg, self.alt_m)


class Region(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    east_min: Finite
    east_max: Finite
    north_min: Finite
    north_max: Finite

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.east_min, self.east_max, self.north_min, self.north_max)

    def contains(self, point_m: Sequence[float]) -> bool:
        e, n = point_m
        return self.east_min <= e <= self.east_max and self.north_min <= n <= self.north_max


class MissionInfo(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    name: Ident
    home: Home
    region_m: Region


class Planner(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    k: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 10
    kappa: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.25
    alpha: Annotated[float, msgspec.Meta(gt=0.0, le=1e30)] = 6.25e14
    lethal_margin_m: NonNegative = 300.0


class Assignment(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    epsilon: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.01
    selectivity: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 1.0


class Intercept(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    k_max: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 80
    max_orbits: Annotated[int, msgspec.Meta(ge=0, le=100)] = 4
    speed_margin: Annotated[float, msgspec.Meta(ge=0.0, le=0.2)] = 0.05
    max_delay_s: Annotated[float, msgspec.Meta(ge=0.0, le=86400.0)] = 900.0


class TrajectoryConfig(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    turn_rate_margin: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.9
    accel_margin: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.8


class Link(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    setpoint_rate_hz: Annotated[float, msgspec.Meta(ge=1.0, le=200.0)] = 20.0


class Uav(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    id: Ident
    start_m: Point
    heading_deg: Annotated[float, msgspec.Meta(ge=0.0, lt=360.0)]
    altitude_m: Positive
    speed_min_mps: Positive
    speed_max_mps: Positive
    turn_rate_max_deg_s: Annotated[float, msgspec.Meta(gt=0.0, le=360.0)]
    accel_max_mps2: Positive = 2.0
    sysid: Annotated[int, msgspec.Meta(ge=1, le=254)] | None = None

    @property
    def speed_nom_mps(self) -> float:
        """Speed at which threat costs are computed (mid-range); V_nom of the intercept cost."""
        return 0.5 * (self.speed_min_mps + self.speed_max_mps)

    @property
    def turn_rate_max_rad_s(self) -> float:
        return math.radians(self.turn_rate_max_deg_s)


class Target(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    id: Ident
    position_m: Point
    radar_radius_m: NonNegative
    priority: Annotated[float, msgspec.Meta(gt=0.0, le=1e6)] = 1.0


class Threat(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    position_m: Point
    lethal_radius_m: NonNegative = 500.0
    id: Ident | None = None


class PopupThreat(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    position_m: Point
    detect_radius_m: Positive
    lethal_radius_m: NonNegative = 500.0
    id: Ident | None = None


class Mission(_Strict, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A validated mission. Lists keep file order; ids are unique."""

    mission: MissionInfo
    uavs: list[Uav] = msgspec.field(name="uav")
    targets: list[Target] = msgspec.field(name="target")
    planner: Planner = msgspec.field(default_factory=Planner)
    assignment: Assignment = msgspec.field(default_factory=Assignment)
    intercept: Intercept = msgspec.field(default_factory=Intercept)
    trajectory: TrajectoryConfig = msgspec.field(default_factory=TrajectoryConfig)
    link: Link = msgspec.field(default_factory=Link)
    threats: list[Threat] = msgspec.field(name="threat", default_factory=list)
    popup_threats: list[PopupThreat] = msgspec.field(name="popup_threat", default_factory=list)

    @property
    def name(self) -> str:
        return self.mission.name

    def threats_m(self) -> np.ndarray:
        """Known threat positions as a ``(P, 2)`` array (``(0, 2)`` when there are none)."""
        return np.array([t.position_m for t in self.threats], dtype=float).reshape(-1, 2)

    def uav(self, uav_id: str) -> Uav:
        for u in self.uavs:
            if u.id == uav_id:
                return u
        raise KeyError(uav_id)

    def sysid(self, uav_id: str) -> int:
        """MAVLink system id of a vehicle: its ``sysid`` or its 1-based position in the file."""
        for i, u in enumerate(self.uavs):
            if u.id == uav_id:
                return u.sysid if u.sysid is not None else i + 1
        raise KeyError(uav_id)

    def lethal_radii_m(self) -> np.ndarray:
        """Known threats' lethal radii, aligned with :meth:`threats_m`."""
        return np.array([t.lethal_radius_m for t in self.threats], dtype=float)

    def keep_out_radii_m(self) -> np.ndarray:
        """Known threats' hard keep-outs (lethal radius + ``planner.lethal_margin_m``), aligned
        with :meth:`threats_m`."""
        return self.lethal_radii_m() + self.planner.lethal_margin_m

    def threat_ids(self) -> list[str]:
        return [t.id or f"threat{i}" for i, t in enumerate(self.threats)]

    def popup_ids(self) -> list[str]:
        return [p.id or f"popup{i}" for i, p in enumerate(self.popup_threats)]


class MissionError(ValueError):
    """An invalid mission: names the file, the field path and the value."""

    def __init__(self, source: str, field: str, value: Any, reason: str) -> None:
        self.source, self.field, self.value, self.reason = source, field, value, reason
        where = f"{field} = {value!r}" if field else "(file)"
        super().__init__(f"{source}: {where}: {reason}")


_MISSING = object()
_AT = re.compile(r"^(?P<msg>.*?)(?: - at `(?P<path>\$[^`]*)`)?$", re.S)
_FIELD = re.compile(r"field `([^`]+)`")


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission TOML file.

    Raises
    ------
    MissionError
        On unreadable or malformed TOML, unknown keys, wrong types, values out of range,
        duplicate ids, targets or vehicles outside the region, speed_min > speed_max.
    """
    source = str(path)
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(source, "", None, f"cannot read mission file: {exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(source, "", None, f"malformed TOML: {exc}") from None
    return mission_from_dict(raw, source=source)


def mission_from_dict(raw: dict[str, Any], *, source: str = "<mission>") -> Mission:
    """Validate an already-parsed mission mapping (same rules as :func:`load_mission`)."""
    try:
        mission = msgspec.convert(raw, type=Mission, strict=True)
    except msgspec.ValidationError as exc:
        raise _from_validation_error(source, raw, str(exc)) from None
    _check_semantics(mission, source)
    return mission


def _from_validation_error(source: str, raw: Any, text: str) -> MissionError:
    match = _AT.match(text)
    msg = match.group("msg") if match else text
    path = (match.group("path") if match else None) or "$"
    steps = _parse_path(path)
    named = _FIELD.search(msg)
    if named and ("unknown field" in msg or "missing required field" in msg):
        steps.append(named.group(1))
    value = _lookup(raw, steps)
    field = _format_path(steps)
    if value is _MISSING:
        value = None
    return MissionError(source, field or "(top level)", value, msg)


def _parse_path(path: str) -> list[str | int]:
    steps: list[str | int] = []
    for name, index in re.findall(r"\.([A-Za-z0-9_]+)|\[(\d+)\]", path[1:]):
        steps.append(int(index) if index else name)
    return steps


def _lookup(raw: Any, steps: list[str | int]) -> Any:
    node = raw
    for step in steps:
        try:
            node = node[step]
        except (KeyError, IndexError, TypeError):
            return _MISSING
    return node


def _format_path(steps: list[str | int]) -> str:
    out = ""
    for step in steps:
        out += f"[{step}]" if isinstance(step, int) else (f".{step}" if out else step)
    return out


def _check_semantics(m: Mission, source: str) -> None:
    def fail(field: str, value: Any, reason: str) -> None:
        raise MissionError(source, field, value, reason)

    r = m.mission.region_m
    if not r.east_min < r.east_max:
        fail("mission.region_m.east_max", r.east_max, f"must be > east_min ({r.east_min})")
    if not r.north_min < r.north_max:
        fail("mission.region_m.north_max", r.north_max, f"must be > north_min ({r.north_min})")
    if not m.uavs:
        fail("uav", [], "a mission needs at least one [[uav]]")
    if not m.targets:
        fail("target", [], "a mission needs at least one [[target]]")
    _unique(fail, "uav", [u.id for u in m.uavs])
    _unique(fail, "target", [t.id for t in m.targets])
    _unique(fail, "threat", [t.id for t in m.threats])
    _unique(fail, "popup_threat", [p.id for p in m.popup_threats])
    sysids = [m.sysid(u.id) for u in m.uavs]
    for i, s in enumerate(sysids):
        if sysids.index(s) != i:
            fail(f"uav[{i}].sysid", s, "duplicate MAVLink system id")
    for i, u in enumerate(m.uavs):
        if u.speed_min_mps >= u.speed_max_mps:
            fail(
                f"uav[{i}].speed_min_mps",
                u.speed_min_mps,
                f"must be < speed_max_mps ({u.speed_max_mps}): TOT coordination needs a range",
            )
        if not r.contains(u.start_m):
            fail(f"uav[{i}].start_m", u.start_m, "vehicle starts outside mission.region_m")
    for i, t in enumerate(m.targets):
        if not r.contains(t.position_m):
            fail(f"target[{i}].position_m", t.position_m, "target lies outside mission.region_m")


def _unique(fail: Any, table: str, ids: Sequence[str | None]) -> None:
    seen: set[str] = set()
    for i, ident in enumerate(ids):
        if ident is None:
            continue
        if ident in seen:
            fail(f"{table}[{i}].id", ident, f"duplicate id in [[{table}]]")
        seen.add(ident)
