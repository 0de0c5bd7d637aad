"""Negotiation of one planning epoch: cost tables -> agreed G* -> per team agreed TOT*.

Contract
--------
:class:`Negotiator` drives one vehicle's side of an epoch over a :class:`CoopBus`. The planning
itself is passed in as pure, deterministic functions (the paper's target manager and intercept
manager, Sec. III-B/C); this module only makes every vehicle compute them on the same inputs
and checks that they did (the paper's communication manager, Sec. III: "the decisions reached
by these functional blocks must be synchronized among the different UAVs").

Protocol of epoch ``n`` (keys in ``companion.comms.keys``):

1. *Tables.* Publish the own table on ``epoch/n/costs/<uav>``. Wait until a table is in from
   every vehicle of the *roster* (members live when the epoch began) that is still live and
   not already in a later epoch, or until ``deadline_s`` passes: the missing are left out
   (:attr:`EpochResult.left_out`). Tables of vehicles that are no longer live are not used.
2. *Assignment agreement* (rounds ``r = 0, 1, ...``). Compute ``compute_assignment(tables)``
   and publish its digest (round ``r``, the table senders used, 64 bits of SHA-256 of
   ``(epoch, members, assignment)``): a vehicle that the round's assignment puts on a target
   with team mates computes its coordination function at once (``make_my_cf``) and
   publishes it with the digest in one :class:`CoordinationMsg` on ``epoch/n/cf/T/<uav>``
   (the digest counts as its round-``r`` assignment digest), the others an
   :class:`AssignmentDigest`. Wait for the
   round-``r`` digest of every live participant (anyone whose table or digest was seen, or
   who is named in a digest).

   - All equal to the own digest: agreed. The ``final`` digest is published (pushed) only
     if some vehicle expected to take part (a live vehicle of the roster, a participant) has
     not shown the same digest; otherwise it is only retained, for whoever asks.
   - Some differ: *resolution*. Next round from the union of the member sets named in the
     round's digests (and the own tables), restricted to live vehicles; missing tables are
     fetched from their senders' retained copies; every vehicle re-derives G* from that union.
     Views differ only transiently (a table in flight, a token not yet gone), so the rounds
     converge once they settle.
   - A ``final`` digest seen from anyone (a vehicle that already saw everyone agree) is
     adopted: its member set's tables are fetched, G* recomputed, and the digest checked
     (a mismatch is a disagreement, never adopted blindly).
   - Still differing after ``max_rounds`` rounds or the deadline: the result is *not agreed*
     (:attr:`EpochResult.agreed` False, the differing members named); the caller must not fly
     it (hold and start another epoch).

3. *Coordination functions.* A vehicle assigned to target ``T`` by the agreed assignment has
   published its function with that assignment's digest already (step 2), unless the
   agreement came in a later round or by adoption: then it publishes ``make_my_cf`` now, on
   the same key, marked final (it doubles as the final assignment digest). ``None`` = it
   abstains (e.g. committed). Only functions carrying the agreed digest are used. It waits
   for its live team mates' functions (or the deadline), computes ``compute_tot(T, cfs)`` and
   agrees on its digest (``epoch/n/tot/T/<uav>``) exactly as in step 2. A team of one sends
   neither: its function and digests are only retained (nobody waits for them).

   A live participant that stays silent until the deadline does not block the others: they
   agree among themselves and name it in :attr:`PhaseResult.silent` (it adopts their final
   digest when it catches up).

   *More inputs.* A function may be sent in part first (``companion.epoch``: a member's
   first k candidates, which decide TOT* for most teams). Where ``compute_tot`` needs more of
   some members, it raises :class:`MoreInputs` naming them: each of them sends its function
   again, whole (``extend_my_cf``, the same key, ``extended``), the team waits for those, and
   TOT* is computed and agreed on what then came in (every member computes the same from the
   same functions; a part and its whole give the same TOT* where the part suffices).

The cost table and the coordination function travel in the form their codecs give them
(``table_codec``, ``cf_codec``: a msgspec type, sent as its msgpack, or a
:class:`PayloadCodec`, e.g. ``companion.epoch.wire``'s compact forms). Every vehicle computes
from the *decoded* inputs, its own included, so a lossy codec changes nothing about the
agreement: all compute on the same numbers.

Epoch numbers are the caller's: the same ``n`` on every vehicle (:meth:`Negotiator.next_epoch`
after an event, :meth:`CoopBus.join_epoch` for a vehicle joining a running team). Deadlines
are on the bus's clock (``deadline_s`` per phase and per resolution round); nothing sleeps:
waits are condition waits woken by arriving messages and membership changes. After a wait of
0.3 s the missing messages are asked for once more (retained copies, served by queryables).

Limits: agreement is checked, not proven (no consensus protocol survives arbitrary faults).
A vehicle whose view of a dying member lags may end "not agreed" while the others agreed;
the member's loss starts a new epoch anyway, which re-agrees.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Generic, Protocol, TypeVar

import msgspec

from companion.comms.bus import CoopBus
from companion.comms.messages import (
    AssignmentDigest,
    CoordinationMsg,
    CostsMsg,
    DropReason,
    TotDigest,
    digest_of,
)

__all__ = ["EpochResult", "MoreInputs", "MsgpackCodec", "Negotiator", "PayloadCodec",
           "PhaseResult"]

log = logging.getLogger(__name__)

T = TypeVar("T")
C = TypeVar("C")
V = TypeVar("V")

Assignment = dict[str, str | None]
_REFETCH_S = 0.3  # ask the team for retained copies when a wait lasts this long


class MoreInputs(Exception):  # noqa: N818 - a request, not an error
    """Raised by ``compute_tot``: these members must send their whole functions first."""

    def __init__(self, members: Sequence[str], why: str = "") -> None:
        super().__init__(why or f"the whole functions of {sorted(members)} are needed")
        self.members = tuple(sorted(members))


class PayloadCodec(Protocol[V]):
    """How a planning payload (a cost table, a coordination function) crosses the wire.

    ``decode`` gets the sender and, for a coordination function, the target (the key names
    them, so the payload need not) and raises ``ValueError`` or a msgspec error on anything
    malformed (counted as :attr:`DropReason.BAD_PAYLOAD`). ``encode`` must give msgpack.
    """

    def encode(self, value: V) -> bytes: ...

    def decode(self, data: bytes, sender: str, target: str | None) -> V: ...


class MsgpackCodec(Generic[V]):
    """A msgspec type as its plain msgpack (lossless; the default codec)."""

    def __init__(self, typ: type[V]) -> None:
        self.typ = typ
        self._decoder = msgspec.msgpack.Decoder(typ)

    def encode(self, value: V) -> bytes:
        return msgspec.msgpack.encode(value)

    def decode(self, data: bytes, sender: str, target: str | None) -> V:
        return self._decoder.decode(data)


def _codec(spec: type[V] | PayloadCodec[V]) -> PayloadCodec[V]:
    return MsgpackCodec(spec) if isinstance(spec, type) else spec


@dataclass(frozen=True)
class PhaseResult:
    """Outcome of one agreement (assignment, or one team's TOT*).

    Attributes
    ----------
    agreed : bool
        Every live participant published the same digest (or a final one was adopted).
    digest : str
        The digest this vehicle ended with.
    members : tuple of str
        Vehicles whose inputs the agreed result used.
    rounds : int
        Agreement rounds run (1 = agreed at once).
    adopted_from : str or None
        Vehicle whose final digest was adopted (None: agreed in a round).
    disagreeing : tuple of str
        Live participants whose last digest differed (non-empty only when not agreed).
    silent : tuple of str
        Live participants that sent no digest before the deadline.
    """

    agreed: bool
    digest: str
    members: tuple[str, ...]
    rounds: int
    adopted_from: str | None = None
    disagreeing: tuple[str, ...] = ()
    silent: tuple[str, ...] = ()


@dataclass(frozen=True)
class EpochResult(Generic[T, C]):
    """What one vehicle ends an epoch with (see :meth:`Negotiator.run_epoch`)."""

    epoch: int
    tables: dict[str, T]
    assignment: Assignment
    assignment_phase: PhaseResult
    left_out: tuple[str, ...]
    target: str | None = None
    cfs: dict[str, C] = field(default_factory=dict)
    tot: Any = None
    tot_failure: str | None = None
    tot_phase: PhaseResult | None = None
    elapsed_s: float = 0.0
    phase_s: dict[str, float] = field(default_factory=dict)

    @property
    def agreed(self) -> bool:
        """Assignment agreed and, if this vehicle has a team, its TOT* agreed too."""
        return self.assignment_phase.agreed and (self.tot_phase is None or self.tot_phase.agreed)


@dataclass
class _Phase:
    """One agreement: which digest messages, which inputs, how to compute."""

    kind: type  # AssignmentDigest or TotDigest
    epoch: int
    target: str | None
    inputs: Callable[[], dict[str, Any]]  # live senders' decoded inputs (own included)
    selector: str  # where the inputs can be fetched from
    compute: Callable[[dict[str, Any]], tuple[str, dict[str, Any]]]  # -> digest, msg fields
    expected: Callable[[], set[str]]  # vehicles expected to take part (besides those seen)
    # publishes a round's digest inside another message (True) instead of a digest message
    announce: Callable[[int, dict[str, Any], dict[str, Any]], bool] | None = None
    results: dict[str, Any] = field(default_factory=dict)  # digest -> computed result


class Negotiator(Generic[T, C]):
    """One vehicle's negotiation of epochs (see the module docstring).

    Parameters
    ----------
    bus : CoopBus
        The vehicle's bus (membership, inbox, clock).
    table_codec, cf_codec : type or PayloadCodec
        The cost table's and the coordination function's codecs, or msgspec types sent as
        their msgpack (for example ``companion.epoch.pipeline.CostTable`` and
        ``...TeamMessage``, or ``companion.epoch.wire.TableCodec(mission)`` and
        ``...TeamMessageCodec(mission)``).
    max_rounds : int
        Agreement rounds before giving up on a disagreement.
    """

    def __init__(
        self,
        bus: CoopBus,
        table_codec: type[T] | PayloadCodec[T],
        cf_codec: type[C] | PayloadCodec[C],
        *,
        max_rounds: int = 4,
    ) -> None:
        self.bus = bus
        self.table_codec: PayloadCodec[T] = _codec(table_codec)
        self.cf_codec: PayloadCodec[C] = _codec(cf_codec)
        self.max_rounds = max_rounds
        self._decoded: dict[tuple[Any, ...], Any] = {}

    # -- the epoch -------------------------------------------------------------------------------
    def run_epoch(
        self,
        epoch: int,
        my_table: T,
        compute_assignment: Callable[[Mapping[str, T]], Mapping[str, str | None]],
        make_my_cf: Callable[[Assignment, Mapping[str, T]], C | None],
        compute_tot: Callable[[str, Mapping[str, C]], Any],
        deadline_s: float = 2.0,
        extend_my_cf: Callable[[], C | None] | None = None,
    ) -> EpochResult[T, C]:
        """Run epoch ``epoch`` to its end (agreed or not); blocks, on the bus's clock.

        Parameters
        ----------
        epoch : int
            Epoch number (the same on every vehicle; see :meth:`next_epoch`).
        my_table : T
            This vehicle's table (msgspec-encodable).
        compute_assignment : callable
            ``tables -> {uav: target or None}``, pure and deterministic.
        make_my_cf : callable
            ``(assignment, tables) -> coordination function or None`` (None: abstain).
        compute_tot : callable
            ``(target, {uav: cf}) -> result``, pure and deterministic; the result must be
            msgspec-encodable (its canonical encoding is digested); an exception is a failure
            every member computes alike (``tot_failure``), except :class:`MoreInputs`.
        deadline_s : float
            Longest wait of each phase (and of each resolution round) on the bus's clock.
        extend_my_cf : callable, optional
            ``() -> coordination function``: this vehicle's whole function, when the one
            ``make_my_cf`` gave was a part and ``compute_tot`` asks for more
            (:class:`MoreInputs`); None: functions are sent whole.
        """
        bus = self.bus
        clock = bus.clock
        t0 = clock.now()
        bus.begin_epoch(epoch)
        self._decoded = {k: v for k, v in self._decoded.items() if k[1] >= epoch}
        roster = bus.members()
        me = bus.uav
        table_raw = self.table_codec.encode(my_table)
        bus.publish(
            bus.keys.costs(epoch, me),
            CostsMsg(**bus.header(), epoch=epoch, table=msgspec.Raw(table_raw)),
        )
        # what every other vehicle decodes of this table is what this one computes with
        mine = self.table_codec.decode(table_raw, me, None)

        def tables() -> dict[str, T]:
            got = self._tables(epoch)
            got[me] = mine
            live = bus.members()
            return {u: got[u] for u in sorted(got) if u in live}

        def expected_tables() -> set[str]:
            return {u for u in roster & bus.members() if bus.epoch_seen(u) <= epoch} | {me}

        self._wait_fetching(
            lambda: expected_tables() <= set(self._tables(epoch)) | {me},
            t0 + deadline_s,
            bus.keys.costs(epoch),
        )
        left_out = tuple(sorted(expected_tables() - set(tables())))
        if left_out:
            log.warning("%s: epoch %d goes on without tables of %s", me, epoch, left_out)
        t_tables = clock.now()

        def assign(inputs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
            result = {u: t for u, t in sorted(compute_assignment(inputs).items())}
            members = sorted(inputs)
            d = digest_of("assignment", epoch, members, result)
            ph_a.results[d] = result
            return d, {"members": members, "digest": d}

        sent = _SentCf()

        def announce(rnd: int, fields: dict[str, Any], inputs: dict[str, Any]) -> bool:
            """A vehicle this round's assignment puts on a target sends its function now,
            with the round's digest (one message instead of a digest, then a function)."""
            result = ph_a.results[fields["digest"]]
            target = result.get(me)
            if target is None or _alone(result, me):  # nobody would read it
                return False
            cf = make_my_cf(dict(result), dict(inputs))
            self._publish_cf(epoch, target, rnd, False, fields, cf, sent)
            return True

        ph_a = _Phase(
            AssignmentDigest, epoch, None, tables, bus.keys.costs(epoch), assign,
            expected_tables, announce,
        )  # fmt: skip
        a_phase, used = self._agree(ph_a, deadline_s)
        assignment: Assignment = ph_a.results.get(a_phase.digest, {})
        used_tables = {u: used[u] for u in sorted(used)}
        t_assign = clock.now()
        result = EpochResult[T, C](
            epoch=epoch,
            tables=used_tables,
            assignment=dict(assignment),
            assignment_phase=a_phase,
            left_out=left_out,
        )
        target = assignment.get(me)
        if not a_phase.agreed or target is None:
            return _done(bus, _finish(result, clock.now() - t0, t_tables - t0,
                                      t_assign - t_tables))
        if sent.digest != a_phase.digest or sent.target != target:
            # agreed in a later round, adopted, or a team of one: the function goes out now,
            # marked final (a team of one only retains it: nobody needs it)
            cf = make_my_cf(dict(assignment), used_tables)
            fields = {"members": list(a_phase.members), "digest": a_phase.digest}
            self._publish_cf(epoch, target, a_phase.rounds - 1, True, fields, cf, sent,
                             push=not _alone(assignment, me))  # fmt: skip
        return _done(
            bus,
            self._team_phase(result, target, sent, compute_tot, deadline_s, t0, t_tables,
                             t_assign, extend_my_cf),
        )  # fmt: skip

    def next_epoch(self, at_least: int = 0) -> int:
        """An epoch number to start next: above every epoch the team has been seen in.

        A vehicle joining a running team asks :meth:`CoopBus.join_epoch` instead (it joins
        an epoch still being negotiated).
        """
        return max(at_least, self.bus.highest_epoch() + 1)

    def _publish_cf(
        self,
        epoch: int,
        target: str,
        rnd: int,
        final: bool,
        fields: dict[str, Any],
        cf: C | None,
        sent: _SentCf,
        *,
        push: bool = True,
        extended: bool = False,
    ) -> None:
        bus = self.bus
        raw = None if cf is None else self.cf_codec.encode(cf)
        bus.publish(
            bus.keys.cf(epoch, target, bus.uav),
            CoordinationMsg(
                **bus.header(), epoch=epoch, target=target, round=rnd, final=final,
                members=list(fields["members"]), digest=fields["digest"],
                cf=None if raw is None else msgspec.Raw(raw), extended=extended,
            ),
            push=push,
        )  # fmt: skip
        sent.digest, sent.target, sent.raw = fields["digest"], target, raw
        sent.round, sent.final, sent.members = rnd, final, list(fields["members"])

    # -- the team's TOT* -------------------------------------------------------------------------
    def _team_phase(
        self,
        result: EpochResult[T, C],
        target: str,
        sent: _SentCf,
        compute_tot: Callable[[str, Mapping[str, C]], Any],
        deadline_s: float,
        t0: float,
        t_tables: float,
        t_assign: float,
        extend_my_cf: Callable[[], C | None] | None = None,
    ) -> EpochResult[T, C]:
        bus, me, epoch = self.bus, self.bus.uav, result.epoch
        clock = bus.clock
        agreed = result.assignment_phase.digest
        if sent.raw is None:
            return _finish(result, clock.now() - t0, t_tables - t0, t_assign - t_tables)
        mine = [self.cf_codec.decode(sent.raw, me, target)]
        team = {u for u, t in result.assignment.items() if t == target}

        def cfs() -> dict[str, C]:
            got = self._cfs(epoch, target, agreed)
            got[me] = mine[0]
            live = bus.members()
            return {u: c for u, c in sorted(got.items()) if u in live and c is not None}

        def expected() -> set[str]:
            return {u for u in team & bus.members() if bus.epoch_seen(u) <= epoch}

        def takes_part() -> set[str]:  # the team less those that abstained
            abstained = {u for u, c in self._cfs(epoch, target, agreed).items() if c is None}
            return expected() - abstained

        self._wait_fetching(
            lambda: expected() <= set(self._cfs(epoch, target, agreed)) | {me},
            clock.now() + deadline_s,
            bus.keys.cf(epoch, target),
        )
        failures: dict[str, str | None] = {}
        solved: list[tuple[dict[str, Any], tuple[Any, str | None, tuple[str, ...]]]] = []

        def solve(inputs: dict[str, Any]) -> tuple[Any, str | None, tuple[str, ...]]:
            """compute_tot once per set of inputs -> (value, failure, members to extend)."""
            for seen, out in solved:
                if seen.keys() == inputs.keys() and all(seen[u] is c for u, c in inputs.items()):
                    return out
            try:
                out = (compute_tot(target, inputs), None, ())
            except MoreInputs as more:  # not given in time: a failure like any other
                out = (None, f"{type(more).__name__}: {more}", more.members)
            except Exception as exc:  # deterministic failure (e.g. no common TOT): agree on it
                out = (None, f"{type(exc).__name__}: {exc}", ())
            solved.append((dict(inputs), out))
            return out

        # more inputs: until TOT* needs none, every member named sends its whole function
        # (once); TOT* is computed again on every change (a team mate's whole function may
        # make another's part enough), up to the deadline
        until, extended_mine = clock.now() + deadline_s, False
        while extend_my_cf is not None:
            inputs = cfs()
            needs = solve(inputs)[2]
            if me in needs and not extended_mine:
                extended_mine = True
                whole = extend_my_cf()
                if whole is not None:  # (None: nothing more to send; the part stands)
                    self._publish_cf(epoch, target, sent.round, sent.final,
                                     {"members": sent.members, "digest": agreed}, whole, sent,
                                     extended=True)  # fmt: skip
                    assert sent.raw is not None
                    mine[0] = self.cf_codec.decode(sent.raw, me, target)
                continue
            if not needs:
                break

            def changed(seen: dict[str, Any] = inputs) -> bool:
                now = cfs()
                return now.keys() != seen.keys() or any(now[u] is not seen[u] for u in now)

            if not self._wait_fetching(changed, until, bus.keys.cf(epoch, target)):
                break
        t_cfs = clock.now()

        def tot(inputs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
            members = sorted(inputs)
            value, failure, _ = solve(inputs)
            d = digest_of("tot", epoch, target, members, value, failure)
            ph_t.results[d] = value
            failures[d] = failure
            return d, {"target": target, "members": members, "digest": d}

        ph_t = _Phase(TotDigest, epoch, target, cfs, bus.keys.cf(epoch, target), tot, takes_part)
        t_phase, used = self._agree(ph_t, deadline_s)
        out = EpochResult[T, C](
            epoch=epoch,
            tables=result.tables,
            assignment=result.assignment,
            assignment_phase=result.assignment_phase,
            left_out=result.left_out,
            target=target,
            cfs={u: used[u] for u in sorted(used)},
            tot=ph_t.results.get(t_phase.digest),
            tot_failure=failures.get(t_phase.digest),
            tot_phase=t_phase,
        )
        return _finish(
            out,
            clock.now() - t0,
            t_tables - t0,
            t_assign - t_tables,
            t_cfs - t_assign,
            clock.now() - t_cfs,
        )

    # -- agreement ---------------------------------------------------------------------------
    def _agree(self, ph: _Phase, deadline_s: float) -> tuple[PhaseResult, dict[str, Any]]:
        bus, me = self.bus, self.bus.uav
        inputs = ph.inputs()
        rnd = 0
        while True:
            digest, fields = ph.compute(inputs)
            if ph.announce is None or not ph.announce(rnd, fields, inputs):
                push = bool(self._audience(ph, rnd, inputs))  # a team of one: nobody waits
                self._publish_digest(ph, rnd, False, fields, push)
            deadline = bus.clock.now() + deadline_s
            self._wait_fetching(
                functools.partial(self._round_done, ph, rnd, inputs),
                deadline,
                *self._digest_selectors(ph),
            )
            final = self._final(ph)
            if final is not None:
                return self._adopt(ph, final, rnd, inputs, deadline)
            live = bus.members()
            got = {u: m for u, m in self._digests(ph, rnd).items() if u in live}
            silent = tuple(sorted(self._participants(ph, rnd, inputs) - set(got)))
            differing = tuple(sorted(u for u, m in got.items() if m.digest != digest))
            if not differing:
                self._publish_final(ph, rnd, fields, inputs)
                if silent:
                    log.warning("%s: %s agreed without digests of %s", me, _name(ph), silent)
                return PhaseResult(
                    True, digest, tuple(sorted(inputs)), rnd + 1, silent=silent
                ), inputs
            if rnd + 1 >= self.max_rounds:
                log.error(
                    "%s: %s NOT agreed after %d rounds: %s differ",
                    me,
                    _name(ph),
                    rnd + 1,
                    differing,
                )
                return PhaseResult(
                    False,
                    digest,
                    tuple(sorted(inputs)),
                    rnd + 1,
                    disagreeing=differing,
                    silent=silent,
                ), inputs
            log.warning(
                "%s: %s round %d: %s differ; re-deriving from the union",
                me,
                _name(ph),
                rnd,
                differing,
            )
            union = set(inputs).union(*(m.members for m in got.values())) & bus.members()
            inputs = self._gather(ph, union, bus.clock.now() + deadline_s)
            rnd += 1

    def _round_done(self, ph: _Phase, rnd: int, inputs: dict[str, Any]) -> bool:
        if self._final(ph) is not None:
            return True
        return self._participants(ph, rnd, inputs) <= set(self._digests(ph, rnd))

    def _adopt(
        self,
        ph: _Phase,
        final: Any,
        rnd: int,
        inputs: dict[str, Any],
        deadline: float,
    ) -> tuple[PhaseResult, dict[str, Any]]:
        me = self.bus.uav
        wanted = set(final.members)
        if set(inputs) != wanted:
            inputs = self._gather(ph, wanted, deadline)
        digest, fields = ph.compute(inputs)
        if digest != final.digest:
            log.error(
                "%s: %s: final digest of %s does not match its inputs here",
                me,
                _name(ph),
                final.uav,
            )
            return PhaseResult(
                False, digest, tuple(sorted(inputs)), rnd + 1, disagreeing=(final.uav,)
            ), inputs
        self._publish_final(ph, final.round, fields, inputs)
        return PhaseResult(
            True, digest, tuple(sorted(inputs)), rnd + 1, adopted_from=final.uav
        ), inputs

    def _publish_final(
        self, ph: _Phase, rnd: int, fields: dict[str, Any], inputs: dict[str, Any]
    ) -> None:
        """The final digest: pushed if a vehicle expected to take part has not shown this
        digest (it may be late, and adopts it), else only retained (whoever asks gets it)."""
        shown = {
            u
            for u, rounds in self.bus.received(ph.kind, ph.epoch, ph.target).items()
            if any(m.digest == fields["digest"] for m in rounds.values())
        }
        push = bool(self._audience(ph, rnd, inputs) - shown)
        self._publish_digest(ph, rnd, True, fields, push)

    def _gather(self, ph: _Phase, members: set[str], deadline: float) -> dict[str, Any]:
        """Inputs of ``members`` (fetching missing ones) by the deadline; those found."""
        if not members <= set(ph.inputs()):
            self.bus.fetch(ph.selector)
            self.bus.wait(lambda: members <= set(ph.inputs()), deadline)
        have = ph.inputs()
        return {u: have[u] for u in sorted(members) if u in have}

    def _participants(self, ph: _Phase, rnd: int, inputs: dict[str, Any]) -> set[str]:
        """Live vehicles expected to publish a round-``rnd`` digest (this one excluded)."""
        digests = self._digests(ph, rnd)
        named = set(inputs) | set(ph.inputs()) | set(digests)
        for m in digests.values():
            named.update(m.members)
        live = self.bus.members()
        return {u for u in named & live if self.bus.epoch_seen(u) <= ph.epoch} - {self.bus.uav}

    def _audience(self, ph: _Phase, rnd: int, inputs: dict[str, Any]) -> set[str]:
        """Live vehicles that take part in this phase, seen or only expected (not this one)."""
        live = self.bus.members()
        return (self._participants(ph, rnd, inputs) | (ph.expected() & live)) - {self.bus.uav}

    def _digests(self, ph: _Phase, rnd: int) -> dict[str, Any]:
        got = self.bus.received(ph.kind, ph.epoch, ph.target)
        return {u: rounds[rnd] for u, rounds in got.items() if rnd in rounds}

    def _final(self, ph: _Phase) -> Any:
        """A final digest from another vehicle (the largest member set, then smallest digest)."""
        finals = [
            m
            for rounds in self.bus.received(ph.kind, ph.epoch, ph.target).values()
            for m in rounds.values()
            if m.final
        ]
        if not finals:
            return None
        return min(finals, key=lambda m: (-len(m.members), m.digest))

    def _publish_digest(
        self, ph: _Phase, rnd: int, final: bool, fields: dict[str, Any], push: bool = True
    ) -> None:
        bus = self.bus
        if ph.kind is AssignmentDigest:
            key = bus.keys.assignment(ph.epoch, bus.uav)
        else:
            assert ph.target is not None
            key = bus.keys.tot(ph.epoch, ph.target, bus.uav)
        msg = ph.kind(**bus.header(), epoch=ph.epoch, round=rnd, final=final, **fields)
        bus.publish(key, msg, push=push)

    def _digest_selectors(self, ph: _Phase) -> tuple[str, ...]:
        if ph.kind is AssignmentDigest:  # the functions carry assignment digests too
            return self.bus.keys.assignment(ph.epoch), self.bus.keys.cf(ph.epoch, "*")
        assert ph.target is not None
        return (self.bus.keys.tot(ph.epoch, ph.target),)

    def _wait_fetching(
        self, predicate: Callable[[], bool], deadline: float, *selectors: str
    ) -> bool:
        """Wait; if it lasts, ask the team once for retained copies (a missed message)."""
        bus = self.bus
        if bus.wait(predicate, min(deadline, bus.clock.now() + _REFETCH_S)):
            return True
        for selector in selectors:
            bus.fetch(selector)
        return bus.wait(predicate, deadline)

    # -- decoded inputs ----------------------------------------------------------------------
    def _tables(self, epoch: int) -> dict[str, T]:
        out: dict[str, T] = {}
        for u, msg in self.bus.received(CostsMsg, epoch).items():
            value = self._decode(("costs", epoch, u), msg.table, self.table_codec, u, None)
            if value is not None:
                out[u] = value
        return out

    def _cfs(self, epoch: int, target: str, digest: str) -> dict[str, C | None]:
        """Functions (None: abstained) sent for ``target`` under the assignment ``digest``."""
        out: dict[str, C | None] = {}
        for u, msg in self.bus.received(CoordinationMsg, epoch, target).items():
            if msg.digest != digest:
                continue  # computed for an assignment that was not agreed
            if msg.cf is None:
                out[u] = None
                continue
            value = self._decode(("cf", epoch, target, u), msg.cf, self.cf_codec, u, target)
            if value is not None:
                out[u] = value
        return out

    def _decode(
        self,
        key: tuple[Any, ...],
        raw: msgspec.Raw,
        codec: PayloadCodec[Any],
        sender: str,
        target: str | None,
    ) -> Any:
        """Decode an embedded payload once per received message (a bad one counts a drop)."""
        cached = self._decoded.get(key)
        if cached is not None and cached[0] is raw:
            return cached[1]
        value: Any
        try:
            value = codec.decode(bytes(raw), sender, target)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
            self.bus.count_drop(DropReason.BAD_PAYLOAD, "/".join(map(str, key)), str(exc))
            value = None
        self._decoded[key] = (raw, value)
        return value


@dataclass
class _SentCf:
    """The coordination function this vehicle last computed and sent, and under which
    assignment digest (its planner keeps the candidates of that last computation)."""

    digest: str | None = None
    target: str | None = None
    raw: bytes | None = None
    round: int = 0
    final: bool = False
    members: list[str] = field(default_factory=list)


def _alone(assignment: Mapping[str, str | None], me: str) -> bool:
    """Whether ``me`` is the only vehicle ``assignment`` puts on its target."""
    mine = assignment.get(me)
    return sum(t == mine for t in assignment.values()) == 1


def _name(ph: _Phase) -> str:
    what = "assignment" if ph.kind is AssignmentDigest else f"TOT of {ph.target}"
    return f"epoch {ph.epoch} {what}"


def _finish(result: EpochResult[T, C], elapsed_s: float, *phases: float) -> EpochResult[T, C]:
    names = ("tables", "assignment", "cfs", "tot")
    return replace(result, elapsed_s=elapsed_s, phase_s=dict(zip(names, phases, strict=False)))


def _done(bus: CoopBus, result: EpochResult[T, C]) -> EpochResult[T, C]:
    bus.note_phase("agreed" if result.agreed else "failed")
    return result
