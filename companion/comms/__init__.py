"""The team's communication manager over Zenoh (the paper's Sec. III): the only Zenoh importer.

Contract
--------
- ``config``: ``--zenoh-*`` options and :func:`zenoh_config` (peer mode on loopback by default,
  multicast scouting off, explicit endpoints, router / TLS / user-password pass-through).
- ``keys``: the key space ``coop/<mission>/...`` (built and parsed in one place).
- ``messages``: versioned, compact msgspec wire messages; strict decoding with drop reasons.
- ``bus``: :class:`CoopBus`, one vehicle's session: liveliness membership, validated inbox,
  threat reports, state, retained copies served to late vehicles.
- ``negotiate``: :class:`Negotiator`, one epoch (tables -> agreed G* -> per team agreed TOT*).
- ``local``: a whole team of loopback peers in one process (tests, benchmarks).

The agent's channel on top of these is ``companion.vehicle.team.ZenohChannel``.
"""

from companion.comms.bus import BusEvent, Clock, CoopBus, MembershipChange, MonotonicClock
from companion.comms.config import (
    DEFAULT_LEASE_MS,
    add_zenoh_arguments,
    loopback_mesh,
    peer_config,
    zenoh_config,
)
from companion.comms.keys import KeyKind, ParsedKey, TeamKeys, parse_key
from companion.comms.messages import (
    WIRE_VERSION,
    AssignmentDigest,
    CoordinationMsg,
    CostsMsg,
    DropReason,
    PoseMsg,
    StateMsg,
    ThreatReport,
    TotDigest,
    WireCodec,
)
from companion.comms.negotiate import EpochResult, Negotiator, PhaseResult

__all__ = [
    "DEFAULT_LEASE_MS",
    "WIRE_VERSION",
    "AssignmentDigest",
    "BusEvent",
    "Clock",
    "CoopBus",
    "CoordinationMsg",
    "CostsMsg",
    "DropReason",
    "EpochResult",
    "KeyKind",
    "MembershipChange",
    "MonotonicClock",
    "Negotiator",
    "ParsedKey",
    "PhaseResult",
    "PoseMsg",
    "StateMsg",
    "TeamKeys",
    "ThreatReport",
    "TotDigest",
    "WireCodec",
    "add_zenoh_arguments",
    "loopback_mesh",
    "parse_key",
    "peer_config",
    "zenoh_config",
]
