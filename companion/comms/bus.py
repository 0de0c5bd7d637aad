"""One vehicle's attachment to the team's Zenoh key space: membership, inbox, publications.

Contract
--------
:class:`CoopBus` wraps a :class:`zenoh.Session` for one vehicle (``uav``) of one mission:

- *membership*: it declares the liveliness token ``coop/<mission>/alive/<uav>`` and follows
  every token of the mission (``history=True``, so tokens older than the bus count too). A
  vehicle is a member while its token lives. :meth:`members` is the live set (the bus's own
  vehicle always in it); :meth:`on_membership` registers callbacks, :meth:`drain_events`
  returns the changes (and new threat reports, new peer states) in arrival order.
- *inbox*: a subscriber on ``coop/<mission>/**`` (remote publications only) decodes every
  sample strictly (``companion.comms.messages.WireCodec``: the body must match its key) and
  checks it against the mission's vehicle ids and the epoch window. A rejected sample is
  dropped, counted per :class:`~companion.comms.messages.DropReason` (:attr:`drops`) and
  logged (the first few of each reason at WARNING, then every 100th), never raised. Accepted
  negotiation messages are stored per epoch under a condition variable; :meth:`wait` blocks
  until a predicate over the store holds or a deadline of the bus's clock passes (no sleeps
  as synchronisation). A coordination function's assignment digest is filed with the
  assignment digests too.
- *retention*: what the bus publishes is kept (threat reports, its latest state, the
  negotiation messages of the current and previous epoch) and served by a queryable, so a
  vehicle that connected late or missed a message fetches it (:meth:`fetch`). A message
  nobody is known to wait for can be retained without being sent (``publish(push=False)``).
- *traffic*: messages, payload bytes and key bytes published, in all (:attr:`traffic`) and
  per kind of key (:attr:`traffic_by_kind`): what the team's radio carries, less Zenoh's own
  framing (about 10 bytes a message, ``tools/bench_comms.py`` measures it).
- *threats*: reports on ``threats/<report-id>`` merged by report id (the earliest ``t_s``
  wins, ties by reporter id, so every vehicle keeps the same one). A report is accepted from
  a vehicle of the mission or one of ``extra_sources`` (a pop-up sensor, a ground station);
  from anyone else it is an unknown sender (dropped and logged).
- *monitor mode* (``member=False``): a named source that is not a vehicle (the pop-up sensor
  service, ``companion.run.sensor``) follows the team and publishes threat reports without
  joining it: no liveliness token, so no vehicle ever counts it as a member, and
  :meth:`members` holds only the vehicles.

Zenoh callbacks run on Zenoh's threads; everything they touch is behind one lock.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import msgspec
import zenoh

from companion.comms.keys import KeyKind, ParsedKey, TeamKeys, check_id, parse_key
from companion.comms.messages import (
    WIRE_VERSION,
    AssignmentDigest,
    CoordinationMsg,
    CostsMsg,
    DecodeError,
    DropReason,
    Message,
    PoseMsg,
    StateMsg,
    ThreatReport,
    TotDigest,
    WireCodec,
)

__all__ = [
    "BusEvent",
    "Clock",
    "CoopBus",
    "MembershipChange",
    "MonotonicClock",
]

log = logging.getLogger(__name__)

_LOG_FIRST = 5  # drops logged at WARNING per reason before thinning out
_LOG_EVERY = 100
_EPOCH_WINDOW = 1024  # epochs ahead of the current one still buffered
_POLL_S = 0.02  # longest real wait between deadline checks on a clock of unknown rate
_MAX_WAIT_S = 1.0  # ... on a clock that says how many host seconds its time takes
_KIND_TYPES: dict[KeyKind, type] = {
    KeyKind.COSTS: CostsMsg,
    KeyKind.ASSIGNMENT: AssignmentDigest,
    KeyKind.CF: CoordinationMsg,
    KeyKind.TOT: TotDigest,
    KeyKind.THREAT: ThreatReport,
    KeyKind.STATE: StateMsg,
    KeyKind.POSE: PoseMsg,
}


class Clock(Protocol):
    """Seconds on some monotonic time base (mission time, or wall time for networking)."""

    def now(self) -> float: ...


class MonotonicClock:
    """The host's monotonic clock: the default time base for negotiation deadlines."""

    def now(self) -> float:
        return time.monotonic()

    def host_seconds(self, clock_s: float) -> float:
        """Host seconds that ``clock_s`` of this clock take (the same)."""
        return clock_s


@dataclass(frozen=True)
class MembershipChange:
    """A vehicle's token appeared (``joined``) or vanished; ``members`` after the change."""

    uav: str
    joined: bool
    members: frozenset[str]
    t_s: float


BusEvent = MembershipChange | ThreatReport | StateMsg | PoseMsg


class CoopBus:
    """A vehicle's view of the team over one Zenoh session (see the module docstring).

    Parameters
    ----------
    session : zenoh.Session
        An open session. The bus closes it in :meth:`close` only if ``own_session``.
    mission : str
        Mission id: the key space root ``coop/<mission>``.
    uav : str
        This vehicle's id (one of ``mission_uavs``).
    mission_uavs : iterable of str
        Every vehicle id of the mission; anything else is an unknown sender.
    clock : Clock
        Time base of deadlines and timestamps.
    extra_sources : iterable of str
        Non-vehicle ids allowed to send threat reports (a ground station, a sensor).
    member : bool
        True (a vehicle): declare this vehicle's liveliness token. False (monitor mode):
        ``uav`` is the id of a source that is not a vehicle of the mission; no token.
    """

    def __init__(
        self,
        session: zenoh.Session,
        mission: str,
        uav: str,
        mission_uavs: Iterable[str],
        clock: Clock,
        *,
        extra_sources: Iterable[str] = (),
        own_session: bool = False,
        member: bool = True,
    ) -> None:
        self.keys = TeamKeys(mission)
        self.mission = mission
        self.uav = check_id(uav, "source id")
        self.uavs = frozenset(mission_uavs)
        self.member = member
        if member and uav not in self.uavs:
            raise ValueError(f"uav {uav!r} is not a vehicle of the mission ({sorted(self.uavs)})")
        if not member and uav in self.uavs:
            raise ValueError(f"monitor {uav!r} would impersonate a vehicle of the mission")
        self.sources = self.uavs | frozenset(extra_sources)
        self.wire = WireCodec(mission, self.uavs)
        self.clock = clock
        self.session = session
        self._own_session = own_session
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._closed = False
        self._members: set[str] = {uav} if member else set()
        self._callbacks: list[Callable[[MembershipChange], None]] = []
        self._events: deque[BusEvent] = deque()
        self._drops: Counter[str] = Counter()
        self._floor = 0
        self._epoch_seen: dict[str, int] = {}
        # (kind, epoch, target) -> (uav, round) -> message: what a wait predicate scans
        self._store: dict[tuple[Any, ...], dict[tuple[str, int], Message]] = {}
        self._threats: dict[str, ThreatReport] = {}
        self._states: dict[str, StateMsg] = {}
        self._poses: dict[str, PoseMsg] = {}
        self._retained: dict[str, bytes] = {}
        self._last_state: StateMsg | None = None
        self._bytes_out = 0
        self._key_bytes_out = 0
        self._bytes_in = 0
        self._msgs_out = 0
        self._msgs_in = 0
        self._out_by_kind: dict[str, list[int]] = {}  # kind -> [messages, key bytes, payload]
        # a vehicle hears the team's keys, not the pose stream meant for monitors (each
        # member decoding every other's samples grew with the square of the team)
        self._subs = [
            session.declare_subscriber(expr, self._on_sample,
                                       allowed_origin=zenoh.Locality.REMOTE)
            for expr in (self.keys.team if member else (self.keys.everything,))
        ]  # fmt: skip
        self._queryable = session.declare_queryable(
            self.keys.everything, self._on_query, allowed_origin=zenoh.Locality.REMOTE
        )
        self._alive_sub = session.liveliness().declare_subscriber(
            self.keys.alive_all, self._on_alive, history=True
        )
        self._token = session.liveliness().declare_token(self.keys.alive(uav)) if member else None

    @classmethod
    def open(
        cls,
        config: zenoh.Config,
        mission: str,
        uav: str,
        mission_uavs: Iterable[str],
        clock: Clock,
        **kwargs: Any,
    ) -> CoopBus:
        """Open a session from ``config`` and attach a bus to it (closed with the bus)."""
        session = zenoh.open(config)
        try:
            return cls(session, mission, uav, mission_uavs, clock, own_session=True, **kwargs)
        except BaseException:
            session.close()
            raise

    def close(self) -> None:
        """Withdraw the token (the team sees this vehicle leave) and undeclare everything."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        for entity in (self._token, self._alive_sub, self._queryable, *self._subs):
            if entity is None:
                continue
            try:
                entity.undeclare()
            except Exception:  # the session may already be gone
                log.debug("undeclare failed", exc_info=True)
        if self._own_session:
            self.session.close()

    def __enter__(self) -> CoopBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- membership -------------------------------------------------------------------------
    def members(self) -> frozenset[str]:
        """Vehicles whose liveliness token currently lives (this one included, unless a
        monitor)."""
        with self._lock:
            return frozenset(self._members)

    def on_membership(self, callback: Callable[[MembershipChange], None]) -> None:
        """Call ``callback(change)`` on every join / loss (from a Zenoh thread: keep it short)."""
        with self._lock:
            self._callbacks.append(callback)

    def wait_for_members(self, expected: Iterable[str], timeout_s: float) -> bool:
        """Wait until every id of ``expected`` is a member (or ``timeout_s`` on the clock)."""
        want = frozenset(expected)
        return self.wait(lambda: want <= self._members, self.clock.now() + timeout_s)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parsed = parse_key(str(sample.key_expr))
        if parsed is None or parsed.kind is not KeyKind.ALIVE or parsed.uav is None:
            self.count_drop(DropReason.UNKNOWN_KEY, str(sample.key_expr), "liveliness")
            return
        uav = parsed.uav
        if uav not in self.uavs:
            self.count_drop(DropReason.UNKNOWN_SENDER, str(sample.key_expr), "liveliness token")
            return
        if uav == self.uav:
            return
        joined = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if joined == (uav in self._members):
                return
            if joined:
                self._members.add(uav)
            else:
                self._members.discard(uav)
            change = MembershipChange(uav, joined, frozenset(self._members), self.clock.now())
            self._events.append(change)
            callbacks = list(self._callbacks)
            self._cond.notify_all()
        log.info(
            "%s: %s %s the team (%s)",
            self.uav,
            uav,
            "joined" if joined else "left",
            sorted(change.members),
        )
        for cb in callbacks:
            try:
                cb(change)
            except Exception:
                log.exception("membership callback failed")

    # -- receiving --------------------------------------------------------------------------
    @property
    def drops(self) -> dict[str, int]:
        """Dropped messages per reason so far."""
        with self._lock:
            return dict(self._drops)

    @property
    def traffic(self) -> dict[str, int]:
        """Messages and payload bytes published and accepted by this bus (``key_bytes_out``:
        the keys they were published under, which travel with each of them)."""
        with self._lock:
            return {
                "msgs_out": self._msgs_out,
                "bytes_out": self._bytes_out,
                "key_bytes_out": self._key_bytes_out,
                "msgs_in": self._msgs_in,
                "bytes_in": self._bytes_in,
            }

    @property
    def traffic_by_kind(self) -> dict[str, dict[str, int]]:
        """Per kind of key (``costs``, ``cf``, ...): ``msgs``, ``key_bytes`` and
        ``payload_bytes`` published by this bus so far (retained-only copies not counted)."""
        with self._lock:
            return {
                kind: {"msgs": n, "key_bytes": k, "payload_bytes": p}
                for kind, (n, k, p) in sorted(self._out_by_kind.items())
            }

    def count_drop(self, reason: DropReason, key: str, detail: str) -> None:
        """Count and log a dropped message (also for payloads rejected downstream)."""
        with self._lock:
            self._drops[reason.value] += 1
            n = self._drops[reason.value]
        # a straggler of the previous epoch is routine; anything else is worth a warning
        level = logging.INFO if reason is DropReason.STALE_EPOCH else logging.WARNING
        if n <= _LOG_FIRST or n % _LOG_EVERY == 0:
            log.log(
                level,
                "%s: dropped %s on %s (%s; %d so far)",
                self.uav, reason.value, key, detail[:200], n,
            )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            self.ingest(key, sample.payload.to_bytes())
        except Exception:  # a bug here must not kill Zenoh's thread
            log.exception("%s: failed to handle a sample on %s", self.uav, key)

    def ingest(self, key: str, data: bytes) -> Message | None:
        """Validate and store one received message; ``None`` if it was dropped."""
        parsed = parse_key(key)
        if parsed is None or parsed.kind is KeyKind.ALIVE:
            self.count_drop(DropReason.UNKNOWN_KEY, key, "not a key of the team's space")
            return None
        if parsed.mission != self.mission:
            self.count_drop(DropReason.OTHER_MISSION, key, "key of another mission")
            return None
        try:
            msg = self.wire.decode(key, data)
        except DecodeError as exc:
            self.count_drop(exc.reason, key, exc.detail)
            return None
        reason = self._check(parsed, msg)
        if reason is not None:
            self.count_drop(reason, key, f"{type(msg).__name__} from {msg.uav!r}")
            return None
        self._accept(parsed, msg, len(data))
        return msg

    def _check(self, parsed: ParsedKey, msg: Message) -> DropReason | None:
        # the body's kind and its key check were verified by the decoder; its identity
        # (sender, epoch, target) is the key's, and these checks are on it
        if not isinstance(msg, _KIND_TYPES[parsed.kind]):
            return DropReason.KEY_MISMATCH
        allowed = self.sources if isinstance(msg, ThreatReport) else self.uavs
        if msg.uav not in allowed:
            return DropReason.UNKNOWN_SENDER
        if msg.uav == self.uav:
            return DropReason.IMPERSONATION
        if isinstance(msg, ThreatReport | StateMsg | PoseMsg):
            return None
        with self._lock:
            if msg.epoch < self._floor:
                return DropReason.STALE_EPOCH
            if msg.epoch > self._floor + _EPOCH_WINDOW:
                return DropReason.FUTURE_EPOCH
        return None

    def _accept(self, parsed: ParsedKey, msg: Message, size: int) -> None:
        event: BusEvent | None = None
        with self._lock:
            self._msgs_in += 1
            self._bytes_in += size
            if isinstance(msg, ThreatReport):
                event = self._merge_threat(msg)
            elif isinstance(msg, StateMsg | PoseMsg):
                if isinstance(msg, StateMsg):
                    self._states[msg.uav] = msg
                else:
                    self._poses[msg.uav] = msg
                self._note_epoch(msg.uav, msg.epoch)
                event = msg
            else:
                self._file(msg)
                if isinstance(msg, CoordinationMsg):
                    # the assignment digest it was computed under counts as one the sender
                    # published (a vehicle on a team sends that one message, not two)
                    self._file(msg.as_assignment_digest())
                self._note_epoch(msg.uav, msg.epoch)
            if event is not None:
                self._events.append(event)
            self._cond.notify_all()

    def _file(self, msg: Message) -> None:
        """Store a negotiation message (of a round's digests a final one is kept)."""
        kind, epoch, target, uav, rnd = _store_key(msg)
        slot = self._store.setdefault((kind, epoch, target), {})
        old = slot.get((uav, rnd))
        if old is not None and getattr(old, "final", False) and not getattr(msg, "final", False):
            return
        slot[(uav, rnd)] = msg

    def _note_epoch(self, uav: str, epoch: int) -> None:
        if epoch > self._epoch_seen.get(uav, -1):
            self._epoch_seen[uav] = epoch

    def _merge_threat(self, report: ThreatReport) -> ThreatReport | None:
        old = self._threats.get(report.report_id)
        if old is not None and (old.t_s, old.uav) <= (report.t_s, report.uav):
            return None
        self._threats[report.report_id] = report
        return report if old is None else None

    # -- the store, for the negotiator (all under the lock; predicates may call these) ------
    def wait(self, predicate: Callable[[], bool], deadline_t_s: float) -> bool:
        """Block until ``predicate()`` holds (True) or the clock passes the deadline (False).

        The predicate runs under the bus's lock, re-evaluated whenever a message or a
        membership change arrives, and at the deadline: a clock with ``host_seconds`` (the
        host's, or a SITL's at its rate) is waited on to the deadline in one sleep (at most
        ``_MAX_WAIT_S``), another one polled every ``_POLL_S``. (Polling the host's clock
        every 20 ms re-ran the negotiation's predicates about a hundred times in an epoch
        of 2 s, for nothing.)
        """
        host_seconds = getattr(self.clock, "host_seconds", None)
        with self._cond:
            while True:
                if predicate():
                    return True
                remaining = deadline_t_s - self.clock.now()
                if remaining <= 0 or self._closed:
                    return False
                if host_seconds is None:
                    self._cond.wait(min(remaining, _POLL_S))
                else:
                    self._cond.wait(min(host_seconds(remaining), _MAX_WAIT_S))

    def begin_epoch(self, epoch: int) -> None:
        """Messages of older epochs are stale from now on; forget them."""
        with self._lock:
            self._floor = max(self._floor, epoch)
            self._store = {k: m for k, m in self._store.items() if k[1] >= self._floor}
            keep = self._floor - 1
            self._retained = {
                k: v
                for k, v in self._retained.items()
                if (p := parse_key(k)) is None or p.epoch is None or p.epoch >= keep
            }
        self.note_phase("negotiating")

    def note_phase(self, phase: str) -> None:
        """Set the epoch and phase a newcomer's state query gets back (nothing is published)."""
        with self._lock:
            last = self._last_state or StateMsg(**self.header(), t_s=self.clock.now(), epoch=0)
            state = msgspec.structs.replace(last, epoch=self._floor, phase=phase)
            self._last_state = state
            key = self.keys.state(self.uav)
            self._retained[key] = self.wire.encode(key, state)

    def received(self, kind: type, epoch: int, target: str | None = None) -> dict[str, Any]:
        """Latest message of ``kind`` per sender for an epoch (and target), this one excluded.

        For digests, the value is a dict ``round -> message``.
        """
        out: dict[str, Any] = {}
        with self._lock:
            for (uav, rnd), msg in self._store.get((kind, epoch, target), {}).items():
                if kind in (AssignmentDigest, TotDigest):
                    out.setdefault(uav, {})[rnd] = msg
                else:
                    out[uav] = msg
        return out

    def epoch_seen(self, uav: str) -> int:
        """Highest epoch seen in any message of ``uav`` (-1: none)."""
        with self._lock:
            return self._epoch_seen.get(uav, -1)

    def highest_epoch(self) -> int:
        """Highest epoch seen from any other vehicle (-1: none)."""
        with self._lock:
            return max(self._epoch_seen.values(), default=-1)

    # -- publishing ---------------------------------------------------------------------------
    def publish(
        self, key: str, msg: Message, *, droppable: bool = False, push: bool = True
    ) -> int:
        """Publish (reliably, without batching delay) and retain; returns the bytes sent.

        ``droppable`` (a state sample for monitors and the sensor, superseded by the next):
        dropped when the transport is congested rather than blocking the publishing thread
        (a blocked put stalled a companion's threads, its setpoint stream included).
        ``push=False``: only retain it (served to whoever asks, :meth:`fetch`), for a message
        nobody is known to wait for; nothing is sent and 0 returned."""
        data = self.wire.encode(key, msg)
        with self._lock:
            if self._closed:
                return 0
            self._retained[key] = data
            if isinstance(msg, ThreatReport):
                self._merge_threat(msg)
            if not push:
                return 0
            key_bytes = len(key.encode())
            self._msgs_out += 1
            self._bytes_out += len(data)
            self._key_bytes_out += key_bytes
            kind = parsed.kind.value if (parsed := parse_key(key)) is not None else "other"
            tally = self._out_by_kind.setdefault(kind, [0, 0, 0])
            tally[0] += 1
            tally[1] += key_bytes
            tally[2] += len(data)
        congestion = zenoh.CongestionControl.DROP if droppable else zenoh.CongestionControl.BLOCK
        self.session.put(key, data, congestion_control=congestion, express=True)
        return len(data)

    def header(self) -> dict[str, Any]:
        """The common fields of a message sent by this vehicle."""
        return {"version": WIRE_VERSION, "mission": self.mission, "uav": self.uav}

    def report_threat(
        self,
        report_id: str,
        position_m: tuple[float, float],
        *,
        lethal_radius_m: float,
        detect_radius_m: float,
        t_s: float,
    ) -> ThreatReport:
        """Publish a pop-up threat (ENU metres) under ``threats/<report_id>``."""
        msg = ThreatReport(
            **self.header(),
            report_id=report_id,
            east_m=float(position_m[0]),
            north_m=float(position_m[1]),
            lethal_radius_m=float(lethal_radius_m),
            detect_radius_m=float(detect_radius_m),
            t_s=float(t_s),
        )
        self.publish(self.keys.threat(report_id), msg)
        return msg

    def threats(self) -> dict[str, ThreatReport]:
        """Every threat report known (own and received), by report id."""
        with self._lock:
            return dict(self._threats)

    def publish_state(self, **fields: Any) -> StateMsg:
        """Publish this vehicle's state (``StateMsg`` fields; ``epoch`` defaults to current)."""
        fields.setdefault("epoch", self._floor)
        fields.setdefault("t_s", self.clock.now())
        msg = StateMsg(**self.header(), **fields)
        with self._lock:
            self._last_state = msg
        self.publish(self.keys.state(self.uav), msg)
        return msg

    def publish_pose(
        self,
        t_s: float,
        east_m: float,
        north_m: float,
        heading_rad: float | None = None,
        speed_mps: float | None = None,
    ) -> PoseMsg:
        """Publish a position sample at ``t_s`` (ENU m, rad, m/s) on ``pose/<uav>``: for
        monitors (the sensor, a ground station); vehicles do not subscribe to it, and the
        state (phase, epoch, visits) a newcomer reads stays on ``state/<uav>``."""
        msg = PoseMsg(
            **self.header(),
            t_s=float(t_s),
            epoch=self._floor,
            east_m=float(east_m),
            north_m=float(north_m),
            heading_rad=None if heading_rad is None else float(heading_rad),
            speed_mps=None if speed_mps is None else float(speed_mps),
        )
        self.publish(self.keys.pose(self.uav), msg, droppable=True)
        return msg

    def states(self) -> dict[str, StateMsg]:
        """Latest state of every other vehicle heard from."""
        with self._lock:
            return dict(self._states)

    def poses(self) -> dict[str, PoseMsg]:
        """Latest position sample of every vehicle heard from (a monitor's: a vehicle does
        not subscribe to them)."""
        with self._lock:
            return dict(self._poses)

    def drain_events(self) -> list[BusEvent]:
        """Membership changes, new threat reports and peer states since the last call."""
        with self._lock:
            out = list(self._events)
            self._events.clear()
            return out

    def wait_events(self, deadline_t_s: float) -> list[BusEvent]:
        """:meth:`drain_events` once there is one (or the clock passes the deadline: ``[]``)."""
        self.wait(lambda: bool(self._events), deadline_t_s)
        return self.drain_events()

    # -- fetching what was missed ---------------------------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        try:
            wanted = query.key_expr
            with self._lock:
                items = list(self._retained.items())
            for key, data in items:
                if zenoh.KeyExpr(key).intersects(wanted):
                    query.reply(key, data)
        except Exception:
            log.exception("%s: failed to answer a query", self.uav)

    def fetch(self, selector: str, timeout_s: float = 2.0) -> None:
        """Ask the team for retained messages matching ``selector``; replies are ingested."""
        if self._closed:
            return
        self.session.get(selector, self._on_reply, timeout=timeout_s)

    def fetch_now(self, selector: str, timeout_s: float) -> int:
        """Like :meth:`fetch`, but block until every peer answered (or ``timeout_s``, wall)."""
        n = 0
        for reply in self.session.get(selector, timeout=timeout_s):
            if reply.ok is not None:
                self._on_sample(reply.ok)
                n += 1
        return n

    def _on_reply(self, reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            self._on_sample(reply.ok)

    def discover_epoch(self, timeout_s: float = 1.0) -> int:
        """Highest epoch the team is in (-1 when nobody answers): asks every state and threat."""
        self.fetch_now(self.keys.threats_all, timeout_s)
        self.fetch_now(self.keys.state_all, timeout_s)
        return self.highest_epoch()

    def join_epoch(self, timeout_s: float = 1.0) -> int:
        """The epoch a vehicle joining a running team starts with.

        The team's current epoch while some member is still negotiating it (the newcomer may
        still be counted in), else the next one; 0 for a team nobody has started.
        """
        top = self.discover_epoch(timeout_s)
        if top < 0:
            return 0
        with self._lock:
            busy = any(
                s.epoch == top and s.phase == "negotiating" for s in self._states.values()
            )
        return top if busy else top + 1


def _store_key(msg: Message) -> tuple[Any, ...]:
    target = getattr(msg, "target", None)
    # digests are kept per round; of a coordination function only the latest counts
    rnd = getattr(msg, "round", 0) if isinstance(msg, AssignmentDigest | TotDigest) else 0
    return (type(msg), getattr(msg, "epoch", -1), target, msg.uav, rnd)
