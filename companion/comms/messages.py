"""Wire messages of the team: versioned, tagged msgspec Structs encoded with msgpack.

Contract
--------
Every message carries ``version`` (:data:`WIRE_VERSION`), the ``mission`` id and the sending
``uav``; a ``type`` tag selects the Struct. Payloads that belong to the planning blocks (a
vehicle's cost table, a coordination function) travel as embedded msgpack
(:class:`msgspec.Raw`) and are decoded by the negotiator with the type its user supplies, so
this module holds no planning schema.

=====================  ==========================================  =========================
message                key (``companion.comms.keys``)               purpose
=====================  ==========================================  =========================
:class:`CostsMsg`      ``epoch/<n>/costs/<uav>``                    a vehicle's cost table
:class:`AssignmentDigest` ``epoch/<n>/assignment/<uav>``            G* it computed, per round
:class:`CoordinationMsg`  ``epoch/<n>/cf/<target>/<uav>``           its coordination function
:class:`TotDigest`     ``epoch/<n>/tot/<target>/<uav>``             TOT* it computed, per round
:class:`ThreatReport`  ``threats/<report-id>``                      a pop-up threat
:class:`StateMsg`      ``state/<uav>``                              state (status; samples)
=====================  ==========================================  =========================

:func:`decode` is strict (unknown fields, wrong types, wrong tag: rejected) and classifies a
rejection with a :class:`DropReason` instead of raising, so a receiver counts and logs it.
Digests (:func:`digest_of`) are SHA-256 over a canonical msgpack encoding (maps with sorted
keys), so equal content gives equal digests on every machine.
"""

from __future__ import annotations

import hashlib
from enum import StrEnum
from typing import Any

import msgspec

__all__ = [
    "WIRE_VERSION",
    "AssignmentDigest",
    "CoordinationMsg",
    "CostsMsg",
    "DecodeError",
    "DropReason",
    "Message",
    "StateMsg",
    "ThreatReport",
    "TotDigest",
    "canonical",
    "decode",
    "digest_of",
    "encode",
]

WIRE_VERSION = 1


class DropReason(StrEnum):
    """Why a received message was dropped (one counter each)."""

    MALFORMED = "malformed"
    BAD_VERSION = "bad_version"
    OTHER_MISSION = "other_mission"
    UNKNOWN_SENDER = "unknown_sender"
    IMPERSONATION = "impersonation"  # a remote message claiming to come from this vehicle
    KEY_MISMATCH = "key_mismatch"  # body disagrees with its key (kind, epoch, uav, target)
    UNKNOWN_KEY = "unknown_key"
    STALE_EPOCH = "stale_epoch"
    FUTURE_EPOCH = "future_epoch"
    BAD_PAYLOAD = "bad_payload"  # embedded table / coordination function of the wrong type


class _Wire(
    msgspec.Struct, frozen=True, kw_only=True, tag_field="type", forbid_unknown_fields=True
):
    version: int
    mission: str
    uav: str


class CostsMsg(_Wire, frozen=True, tag="costs"):
    """A vehicle's table for an epoch (``table``: msgpack of the caller's table type)."""

    epoch: int
    sent_t_s: float
    table: msgspec.Raw


class AssignmentDigest(_Wire, frozen=True, tag="assignment"):
    """The assignment a vehicle computed in one agreement round.

    ``members`` are the vehicles whose tables it used (sorted); ``digest`` is
    :func:`digest_of` over ``(epoch, members, assignment)``; ``final`` marks the message sent
    once the sender saw every live participant agree (late vehicles adopt it).
    """

    epoch: int
    round: int
    final: bool
    members: list[str]
    digest: str
    assignment: dict[str, str | None]


class CoordinationMsg(_Wire, frozen=True, tag="cf"):
    """A team member's coordination function (``abstain``: none, e.g. it is committed)."""

    epoch: int
    target: str
    cf: msgspec.Raw
    abstain: bool = False


class TotDigest(_Wire, frozen=True, tag="tot"):
    """The TOT* a team member computed in one agreement round (digest of the whole result)."""

    epoch: int
    target: str
    round: int
    final: bool
    members: list[str]
    digest: str
    tot_s: float | None
    failure: str | None = None


class ThreatReport(_Wire, frozen=True, tag="threat"):
    """A pop-up threat, ENU metres from the mission home; ``uav`` is the reporting source."""

    report_id: str
    east_m: float
    north_m: float
    lethal_radius_m: float
    detect_radius_m: float
    t_s: float


class StateMsg(_Wire, frozen=True, tag="state"):
    """A vehicle's state for monitors; ``epoch`` lets a newcomer learn the current epoch."""

    t_s: float
    epoch: int
    phase: str = ""
    east_m: float | None = None
    north_m: float | None = None
    heading_rad: float | None = None
    speed_mps: float | None = None
    target: str | None = None
    tot_s: float | None = None
    visited: dict[str, float] = {}


Message = CostsMsg | AssignmentDigest | CoordinationMsg | TotDigest | ThreatReport | StateMsg


class _Header(msgspec.Struct, kw_only=True):
    """What is read before the strict decode: enough to classify a rejection."""

    version: int
    mission: str
    uav: str


class DecodeError(Exception):
    """A rejected message; ``reason`` is its :class:`DropReason`."""

    def __init__(self, reason: DropReason, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


_ENCODER = msgspec.msgpack.Encoder()
_DECODER = msgspec.msgpack.Decoder(Message)
_HEADER = msgspec.msgpack.Decoder(_Header)


def encode(msg: Message) -> bytes:
    """msgpack bytes of a wire message."""
    return _ENCODER.encode(msg)


def decode(data: bytes, mission: str) -> Message:
    """Decode a message of ``mission``; raises :class:`DecodeError` with the drop reason."""
    try:
        head = _HEADER.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(DropReason.MALFORMED, str(exc)) from None
    if head.version != WIRE_VERSION:
        raise DecodeError(DropReason.BAD_VERSION, f"version {head.version}")
    if head.mission != mission:
        raise DecodeError(DropReason.OTHER_MISSION, f"mission {head.mission!r}")
    try:
        return _DECODER.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(DropReason.MALFORMED, str(exc)) from None


def canonical(obj: Any) -> bytes:
    """Canonical msgpack: builtins with map keys sorted (dataclasses and Structs included)."""
    return _ENCODER.encode(_sorted(msgspec.to_builtins(obj, str_keys=True)))


def _sorted(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _sorted(obj[k]) for k in sorted(obj)}
    if isinstance(obj, list | tuple):
        return [_sorted(v) for v in obj]
    return obj


def digest_of(*parts: Any) -> str:
    """Hex SHA-256 of the canonical encoding of ``parts``."""
    return hashlib.sha256(canonical(list(parts))).hexdigest()
