"""The team's Zenoh key space: one place that builds and parses every key.

Contract
--------
All keys live under one mission id (``../shared/DESIGN.md``, "Zenoh key space")::

    coop/<mission>/alive/<uav>                       liveliness token: membership
    coop/<mission>/threats/<report-id>               pop-up threat reports (merged by everyone)
    coop/<mission>/epoch/<n>/costs/<uav>             per-target median length/threat table
    coop/<mission>/epoch/<n>/assignment/<uav>        the assignment each computed (agreement)
    coop/<mission>/epoch/<n>/cf/<target>/<uav>       coordination function (or an abstention)
    coop/<mission>/epoch/<n>/tot/<target>/<uav>      TOT* each computed (agreement)
    coop/<mission>/state/<uav>                       state (phase, epoch, visits): ~1 Hz host
    coop/<mission>/pose/<uav>                        position: >= 1 per mission second, for
                                                     monitors (the vehicles do not subscribe)

Ids (mission, uav, target, report id) are single key chunks: non-empty, no ``/`` and none of
Zenoh's wildcard or reserved characters ``* $ ? #``. :func:`parse_key` returns ``None`` for
a key outside this space (the caller counts and drops it); it never raises.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

__all__ = [
    "PREFIX",
    "KeyKind",
    "ParsedKey",
    "TeamKeys",
    "check_id",
    "parse_key",
]

PREFIX = "coop"
_FORBIDDEN = frozenset("/*$?#")


class KeyKind(StrEnum):
    """What a key carries."""

    ALIVE = "alive"
    THREAT = "threats"
    COSTS = "costs"
    ASSIGNMENT = "assignment"
    CF = "cf"
    TOT = "tot"
    STATE = "state"
    POSE = "pose"


@dataclass(frozen=True)
class ParsedKey:
    """A key of the team's space, split into its parts (``None`` where a kind has no part)."""

    kind: KeyKind
    mission: str
    uav: str | None = None
    epoch: int | None = None
    target: str | None = None
    report_id: str | None = None


def check_id(value: str, what: str = "id") -> str:
    """Return ``value`` if it is a valid single key chunk, else raise ``ValueError``."""
    if not value or any(c in _FORBIDDEN for c in value) or value != value.strip():
        raise ValueError(f"{what} {value!r} is not a valid Zenoh key chunk")
    return value


@dataclass(frozen=True)
class TeamKeys:
    """Builder of the keys (and subscription expressions) of one mission."""

    mission: str

    def __post_init__(self) -> None:
        check_id(self.mission, "mission id")

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.mission}"

    @property
    def everything(self) -> str:
        """Expression matching every key of the mission."""
        return f"{self.root}/**"

    def alive(self, uav: str) -> str:
        return f"{self.root}/alive/{check_id(uav, 'uav id')}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/*"

    def threat(self, report_id: str) -> str:
        return f"{self.root}/threats/{check_id(report_id, 'report id')}"

    @property
    def threats_all(self) -> str:
        return f"{self.root}/threats/*"

    def state(self, uav: str) -> str:
        return f"{self.root}/state/{check_id(uav, 'uav id')}"

    @property
    def state_all(self) -> str:
        return f"{self.root}/state/*"

    def pose(self, uav: str) -> str:
        return f"{self.root}/pose/{check_id(uav, 'uav id')}"

    @property
    def pose_all(self) -> str:
        return f"{self.root}/pose/*"

    @property
    def team(self) -> tuple[str, ...]:
        """What a vehicle subscribes to: every key but the pose stream (``everything`` is a
        monitor's)."""
        return (f"{self.root}/epoch/**", self.threats_all, self.state_all)

    def _epoch(self, epoch: int) -> str:
        if epoch < 0:
            raise ValueError(f"epoch {epoch} is negative")
        return f"{self.root}/epoch/{int(epoch)}"

    def costs(self, epoch: int, uav: str = "*") -> str:
        return f"{self._epoch(epoch)}/costs/{_chunk_or_star(uav, 'uav id')}"

    def assignment(self, epoch: int, uav: str = "*") -> str:
        return f"{self._epoch(epoch)}/assignment/{_chunk_or_star(uav, 'uav id')}"

    def cf(self, epoch: int, target: str, uav: str = "*") -> str:
        t = _chunk_or_star(target, "target id")  # "*": every target's
        return f"{self._epoch(epoch)}/cf/{t}/{_chunk_or_star(uav, 'uav id')}"

    def tot(self, epoch: int, target: str, uav: str = "*") -> str:
        t = check_id(target, "target id")
        return f"{self._epoch(epoch)}/tot/{t}/{_chunk_or_star(uav, 'uav id')}"


def _chunk_or_star(value: str, what: str) -> str:
    return value if value == "*" else check_id(value, what)


def parse_key(key: str) -> ParsedKey | None:
    """Split a key of the team's space; ``None`` if it is not one (never raises)."""
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != PREFIX or not all(_valid(p) for p in parts):
        return None
    mission, kind = parts[1], parts[2]
    rest = parts[3:]
    if kind == "alive" and len(rest) == 1:
        return ParsedKey(KeyKind.ALIVE, mission, uav=rest[0])
    if kind == "threats" and len(rest) == 1:
        return ParsedKey(KeyKind.THREAT, mission, report_id=rest[0])
    if kind in ("state", "pose") and len(rest) == 1:
        return ParsedKey(KeyKind(kind), mission, uav=rest[0])
    if kind != "epoch" or len(rest) < 3 or not rest[0].isdigit() or not rest[0].isascii():
        return None
    epoch = int(rest[0])
    sub, tail = rest[1], rest[2:]
    if sub in ("costs", "assignment") and len(tail) == 1:
        return ParsedKey(KeyKind(sub), mission, uav=tail[0], epoch=epoch)
    if sub in ("cf", "tot") and len(tail) == 2:
        return ParsedKey(KeyKind(sub), mission, uav=tail[1], epoch=epoch, target=tail[0])
    return None


def _valid(chunk: str) -> bool:
    return bool(chunk) and not any(c in _FORBIDDEN for c in chunk)
