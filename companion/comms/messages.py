"""Wire messages of the team: versioned, compact msgspec Structs encoded with msgpack.

Contract
--------
In memory a message carries ``version`` (:data:`WIRE_VERSION`), the ``mission`` id, the
sending ``uav`` and, where its kind has them, the ``epoch`` and ``target``. On the wire
(:class:`WireCodec`) it is a msgpack *array* ``[kind, version, check, ...]`` without field
names, and without what its key already names: the mission, the sender (except for a threat
report, whose key names the report), the epoch and the target are taken from the key on
decoding. ``check`` binds the body to its key (16 bits of CRC-32 of the key), so a body
published under another key (another mission, vehicle, epoch or target) is refused as
:attr:`DropReason.KEY_MISMATCH`. Payloads that belong to the planning blocks (a vehicle's
cost table, a coordination function) travel as embedded msgpack (:class:`msgspec.Raw`) and are
decoded by the negotiator with the codec its user supplies, so this module holds no planning
schema.

=========================  ======================================  =============================
message                    key (``companion.comms.keys``)           purpose
=========================  ======================================  =============================
:class:`CostsMsg`          ``epoch/<n>/costs/<uav>``                a vehicle's cost table
:class:`AssignmentDigest`  ``epoch/<n>/assignment/<uav>``           G* it computed, per round
:class:`CoordinationMsg`   ``epoch/<n>/cf/<target>/<uav>``          its coordination function,
                                                                    with the G* digest it was
                                                                    computed under
:class:`TotDigest`         ``epoch/<n>/tot/<target>/<uav>``         TOT* it computed, per round
:class:`ThreatReport`      ``threats/<report-id>``                  a pop-up threat
:class:`StateMsg`          ``state/<uav>``                          status: phase, epoch, visits
:class:`PoseMsg`           ``pose/<uav>``                           position samples (monitors)
=========================  ======================================  =============================

A digest's ``members`` (vehicle ids) travel as a bit mask over the mission's vehicle ids in
sorted order (the roster every vehicle loads from the same mission); ``digest`` as its 8 bytes.

:meth:`WireCodec.decode` is strict (unknown kind, wrong arity, wrong types, a mask naming no
vehicle of the roster: rejected) and classifies a rejection with a :class:`DropReason`
instead of raising, so a receiver counts and logs it. A message of the first wire format (a
msgpack map with a ``version`` field) is :attr:`DropReason.BAD_VERSION`.

Digests (:func:`digest_of`) are the first 64 bits of SHA-256 over a canonical msgpack encoding
(maps with sorted keys), so equal content gives equal digests on every machine. 64 bits are
plenty for what a digest does here: compare two honest vehicles' results (an accidental
collision between two different results has probability 2**-64, about 5e-20, per comparison);
they are no defence against a vehicle that lies, which could lie about its table anyway
(authentication is the transport's: TLS, user/password).
"""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Iterable, Sequence
from enum import IntEnum, StrEnum
from typing import Annotated, Any

import msgspec

from companion.comms.keys import KeyKind, ParsedKey, parse_key

__all__ = [
    "DIGEST_BYTES",
    "WIRE_VERSION",
    "AssignmentDigest",
    "CoordinationMsg",
    "CostsMsg",
    "DecodeError",
    "DropReason",
    "Message",
    "PoseMsg",
    "StateMsg",
    "ThreatReport",
    "TotDigest",
    "WireCodec",
    "canonical",
    "digest_of",
    "key_check",
]

#: 1: msgpack maps with field names, mission and sender in every body, 32-byte digests.
#: 2: msgpack arrays, identity from the key, 16-bit key check, 8-byte digests, member masks.
WIRE_VERSION = 2
DIGEST_BYTES = 8


class DropReason(StrEnum):
    """Why a received message was dropped (one counter each)."""

    MALFORMED = "malformed"
    BAD_VERSION = "bad_version"
    OTHER_MISSION = "other_mission"
    UNKNOWN_SENDER = "unknown_sender"
    IMPERSONATION = "impersonation"  # a remote message claiming to come from this vehicle
    KEY_MISMATCH = "key_mismatch"  # body disagrees with its key (kind, or the key check)
    UNKNOWN_KEY = "unknown_key"
    STALE_EPOCH = "stale_epoch"
    FUTURE_EPOCH = "future_epoch"
    BAD_PAYLOAD = "bad_payload"  # embedded table / coordination function of the wrong type


# -- the messages, as the bus and the negotiator see them ----------------------------------------


class _Msg(msgspec.Struct, frozen=True, kw_only=True):
    version: int
    mission: str
    uav: str


class CostsMsg(_Msg, frozen=True):
    """A vehicle's table for an epoch (``table``: msgpack of the caller's table codec)."""

    epoch: int
    table: msgspec.Raw


class AssignmentDigest(_Msg, frozen=True):
    """The assignment a vehicle computed in one agreement round.

    ``members`` are the vehicles whose tables it used (sorted); ``digest`` is
    :func:`digest_of` over ``(epoch, members, assignment)``; ``final`` marks the message sent
    once the sender saw every live participant agree (late vehicles adopt it). The assignment
    itself is not sent: every vehicle computes it from the members' tables.
    """

    epoch: int
    round: int
    final: bool
    members: list[str]
    digest: str


class CoordinationMsg(_Msg, frozen=True):
    """A team member's coordination function (``abstain``: none, e.g. it is committed).

    ``round``, ``final``, ``members`` and ``digest`` are those of the assignment digest it was
    computed under: sent with the round's digest (``final`` False) or, when the agreement
    came later, with the agreed one (``final`` True). A function computed for an assignment
    that was not agreed is ignored; the digest also counts as the sender's assignment digest,
    so a vehicle on a team sends one message, not two. ``extended``: the function sent again
    with every input the team's TOT* asked for (``companion.comms.negotiate.MoreInputs``).
    """

    epoch: int
    target: str
    round: int
    final: bool
    members: list[str]
    digest: str
    cf: msgspec.Raw | None
    extended: bool = False

    @property
    def abstain(self) -> bool:
        return self.cf is None

    def as_assignment_digest(self) -> AssignmentDigest:
        """The assignment digest this message carries."""
        return AssignmentDigest(
            version=self.version, mission=self.mission, uav=self.uav, epoch=self.epoch,
            round=self.round, final=self.final, members=self.members, digest=self.digest,
        )  # fmt: skip


class TotDigest(_Msg, frozen=True):
    """The TOT* a team member computed in one agreement round (digest of the whole result)."""

    epoch: int
    target: str
    round: int
    final: bool
    members: list[str]
    digest: str


class ThreatReport(_Msg, frozen=True):
    """A pop-up threat, ENU metres from the mission home; ``uav`` is the reporting source."""

    report_id: str
    east_m: float
    north_m: float
    lethal_radius_m: float
    detect_radius_m: float
    t_s: float


class StateMsg(_Msg, frozen=True):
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


class PoseMsg(_Msg, frozen=True):
    """A vehicle's position sample for monitors (``pose/<uav>``: no vehicle subscribes)."""

    t_s: float
    epoch: int
    east_m: float
    north_m: float
    heading_rad: float | None = None
    speed_mps: float | None = None


Message = (
    CostsMsg | AssignmentDigest | CoordinationMsg | TotDigest | ThreatReport | StateMsg | PoseMsg
)


class DecodeError(Exception):
    """A rejected message; ``reason`` is its :class:`DropReason`."""

    def __init__(self, reason: DropReason, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# -- the wire form ---------------------------------------------------------------------------


class _Kind(IntEnum):
    COSTS = 1
    ASSIGNMENT = 2
    CF = 3
    TOT = 4
    THREAT = 5
    STATE = 6
    POSE = 7


_U16 = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF)]
_UINT = Annotated[int, msgspec.Meta(ge=0)]
_DIGEST = Annotated[bytes, msgspec.Meta(min_length=DIGEST_BYTES, max_length=DIGEST_BYTES)]


class _Wire(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True,
            tag_field="kind"):  # fmt: skip
    version: int
    check: _U16


class _WCosts(_Wire, frozen=True, tag=int(_Kind.COSTS)):
    table: msgspec.Raw


class _WDigest(_Wire, frozen=True):
    round: _UINT
    final: bool
    members: _UINT
    digest: _DIGEST


class _WAssignment(_WDigest, frozen=True, tag=int(_Kind.ASSIGNMENT)):
    pass


class _WCoordination(_WDigest, frozen=True, tag=int(_Kind.CF), omit_defaults=True):
    cf: msgspec.Raw  # msgpack nil: an abstention
    extended: bool = False


class _WTot(_WDigest, frozen=True, tag=int(_Kind.TOT)):
    pass


class _WThreat(_Wire, frozen=True, tag=int(_Kind.THREAT)):
    source: str
    east_m: float
    north_m: float
    lethal_radius_m: float
    detect_radius_m: float
    t_s: float


class _WState(_Wire, frozen=True, tag=int(_Kind.STATE)):
    t_s: float
    epoch: _UINT
    phase: str
    east_m: float | None
    north_m: float | None
    heading_rad: float | None
    speed_mps: float | None
    target: str | None
    tot_s: float | None
    visited: dict[str, float]


class _WPose(_Wire, frozen=True, tag=int(_Kind.POSE)):
    t_s: float
    epoch: _UINT
    east_m: float
    north_m: float
    heading_rad: float | None
    speed_mps: float | None


_AnyWire = _WCosts | _WAssignment | _WCoordination | _WTot | _WThreat | _WState | _WPose


class _Head(msgspec.Struct, array_like=True):
    """What is read before the strict decode (the rest of the array is ignored)."""

    kind: int
    version: int


class _HeadV1(msgspec.Struct):
    """The first wire format's header (a map): enough to say it is another version."""

    version: int


_ENCODER = msgspec.msgpack.Encoder()
_NIL = msgspec.Raw(_ENCODER.encode(None))
_DECODER = msgspec.msgpack.Decoder(_AnyWire)
_HEAD = msgspec.msgpack.Decoder(_Head)
_HEAD_V1 = msgspec.msgpack.Decoder(_HeadV1)


def key_check(key: str) -> int:
    """The 16-bit check that binds a body to its key (low half of CRC-32 of the key)."""
    return zlib.crc32(key.encode()) & 0xFFFF


class WireCodec:
    """Encoder and strict decoder of one mission's wire messages.

    Parameters
    ----------
    mission : str
        The mission id (the key space root).
    uavs : iterable of str
        Every vehicle id of the mission: the roster the member masks index (sorted).
    """

    def __init__(self, mission: str, uavs: Iterable[str]) -> None:
        self.mission = mission
        self.roster = tuple(sorted(set(uavs)))
        self._index = {u: i for i, u in enumerate(self.roster)}

    # -- members as a bit mask over the roster ------------------------------------------------
    def mask(self, members: Sequence[str]) -> int:
        """Bit ``i`` set for the ``i``-th vehicle of the sorted roster."""
        out = 0
        for u in members:
            out |= 1 << self._index[u]  # KeyError: not a vehicle of the mission (a bug here)
        return out

    def unmask(self, mask: int) -> list[str]:
        """Inverse of :meth:`mask` (sorted ids); ``ValueError`` for a bit beyond the roster."""
        if mask >> len(self.roster):
            raise ValueError(f"member mask {mask:#x} names a vehicle beyond the roster")
        return [u for i, u in enumerate(self.roster) if mask >> i & 1]

    # -- encoding ---------------------------------------------------------------------------------
    def encode(self, key: str, msg: Message) -> bytes:
        """The wire bytes of ``msg`` published under ``key``."""
        head = {"version": msg.version, "check": key_check(key)}
        wire: _AnyWire
        if isinstance(msg, CostsMsg):
            wire = _WCosts(**head, table=msg.table)
        elif isinstance(msg, AssignmentDigest | TotDigest):
            kind = _WAssignment if isinstance(msg, AssignmentDigest) else _WTot
            wire = kind(**head, round=msg.round, final=msg.final,
                        members=self.mask(msg.members), digest=bytes.fromhex(msg.digest))
        elif isinstance(msg, CoordinationMsg):
            cf = _NIL if msg.cf is None else msg.cf
            wire = _WCoordination(**head, round=msg.round, final=msg.final,
                                  members=self.mask(msg.members),
                                  digest=bytes.fromhex(msg.digest), cf=cf,
                                  extended=msg.extended)
        elif isinstance(msg, ThreatReport):
            wire = _WThreat(**head, source=msg.uav, east_m=msg.east_m, north_m=msg.north_m,
                            lethal_radius_m=msg.lethal_radius_m,
                            detect_radius_m=msg.detect_radius_m, t_s=msg.t_s)
        elif isinstance(msg, PoseMsg):
            wire = _WPose(**head, t_s=msg.t_s, epoch=msg.epoch, east_m=msg.east_m,
                          north_m=msg.north_m, heading_rad=msg.heading_rad,
                          speed_mps=msg.speed_mps)  # fmt: skip
        else:
            wire = _WState(**head, t_s=msg.t_s, epoch=msg.epoch, phase=msg.phase,
                           east_m=msg.east_m, north_m=msg.north_m, heading_rad=msg.heading_rad,
                           speed_mps=msg.speed_mps, target=msg.target, tot_s=msg.tot_s,
                           visited=msg.visited)  # fmt: skip
        return _ENCODER.encode(wire)

    # -- decoding ---------------------------------------------------------------------------------
    def decode(self, key: str, data: bytes) -> Message:
        """Decode ``data`` received under ``key``; raises :class:`DecodeError` (drop reason).

        The key must be one of this mission's (the bus checks it first); identity fields
        come from it.
        """
        parsed = parse_key(key)
        if parsed is None or parsed.mission != self.mission:
            raise DecodeError(DropReason.UNKNOWN_KEY, f"{key!r} is not a key of this mission")
        version = _version(data)
        if version != WIRE_VERSION:
            raise DecodeError(DropReason.BAD_VERSION, f"version {version}")
        try:
            wire = _DECODER.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise DecodeError(DropReason.MALFORMED, str(exc)) from None
        if _KIND_OF[type(wire)] is not parsed.kind:
            raise DecodeError(DropReason.KEY_MISMATCH, f"a {type(wire).__name__[2:]} body")
        if wire.check != key_check(key):
            raise DecodeError(DropReason.KEY_MISMATCH, "its key check names another key")
        try:
            return self._message(parsed, wire)
        except ValueError as exc:
            raise DecodeError(DropReason.MALFORMED, str(exc)) from None

    def _message(self, k: ParsedKey, w: _AnyWire) -> Message:
        head: dict[str, Any] = {"version": w.version, "mission": k.mission, "uav": k.uav}
        if isinstance(w, _WCosts):
            return CostsMsg(**head, epoch=_given(k.epoch), table=w.table)
        if isinstance(w, _WAssignment):
            return AssignmentDigest(**head, epoch=_given(k.epoch), round=w.round, final=w.final,
                                    members=self.unmask(w.members), digest=w.digest.hex())
        if isinstance(w, _WCoordination):
            return CoordinationMsg(**head, epoch=_given(k.epoch), target=_given(k.target),
                                   round=w.round, final=w.final,
                                   members=self.unmask(w.members), digest=w.digest.hex(),
                                   cf=None if bytes(w.cf) == bytes(_NIL) else w.cf,
                                   extended=w.extended)
        if isinstance(w, _WTot):
            return TotDigest(**head, epoch=_given(k.epoch), target=_given(k.target),
                             round=w.round, final=w.final, members=self.unmask(w.members),
                             digest=w.digest.hex())
        if isinstance(w, _WThreat):
            return ThreatReport(**{**head, "uav": w.source}, report_id=_given(k.report_id),
                                east_m=w.east_m, north_m=w.north_m,
                                lethal_radius_m=w.lethal_radius_m,
                                detect_radius_m=w.detect_radius_m, t_s=w.t_s)
        if isinstance(w, _WPose):
            return PoseMsg(**head, t_s=w.t_s, epoch=w.epoch, east_m=w.east_m,
                           north_m=w.north_m, heading_rad=w.heading_rad,
                           speed_mps=w.speed_mps)  # fmt: skip
        return StateMsg(**head, t_s=w.t_s, epoch=w.epoch, phase=w.phase, east_m=w.east_m,
                        north_m=w.north_m, heading_rad=w.heading_rad, speed_mps=w.speed_mps,
                        target=w.target, tot_s=w.tot_s, visited=w.visited)  # fmt: skip


_KIND_OF: dict[type, KeyKind] = {
    _WCosts: KeyKind.COSTS,
    _WAssignment: KeyKind.ASSIGNMENT,
    _WCoordination: KeyKind.CF,
    _WTot: KeyKind.TOT,
    _WThreat: KeyKind.THREAT,
    _WState: KeyKind.STATE,
    _WPose: KeyKind.POSE,
}


def _version(data: bytes) -> int:
    """The version a body claims (an array of this format, or a map of the first one)."""
    for decoder in (_HEAD, _HEAD_V1):
        try:
            return decoder.decode(data).version
        except (msgspec.DecodeError, msgspec.ValidationError):
            continue
    raise DecodeError(DropReason.MALFORMED, "neither a message array nor a versioned map")


def _given(value: Any) -> Any:
    if value is None:  # parse_key gives every part its kind has; this is a guard
        raise ValueError("the key lacks a part this kind of message needs")
    return value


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
    """Hex of the first :data:`DIGEST_BYTES` bytes of SHA-256 of the canonical ``parts``."""
    return hashlib.sha256(canonical(list(parts))).digest()[:DIGEST_BYTES].hex()
