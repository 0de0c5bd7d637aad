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
   and publish :class:`AssignmentDigest` (round ``r``, the table senders used, SHA-256 of
   ``(epoch, members, assignment)``). Wait for the round-``r`` digest of every live
   participant (anyone whose table or digest was seen, or who is named in a digest).

   - All equal to the own digest: agreed. Publish it again with ``final = True``.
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

3. *Coordination functions.* A vehicle assigned to target ``T`` publishes ``make_my_cf`` on
   ``epoch/n/cf/T/<uav>`` (``None`` = it abstains, e.g. committed), waits for its live team
   mates' functions (or the deadline), computes ``compute_tot(T, cfs)`` and agrees on its
   digest (``epoch/n/tot/T/<uav>``) exactly as in step 2.

   A live participant that stays silent until the deadline does not block the others: they
   agree among themselves and name it in :attr:`PhaseResult.silent` (it adopts their final
   digest when it catches up).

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Generic, TypeVar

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

__all__ = ["EpochResult", "Negotiator", "PhaseResult"]

log = logging.getLogger(__name__)

T = TypeVar("T")
C = TypeVar("C")

Assignment = dict[str, str | None]
_NIL = msgspec.msgpack.encode(None)
_REFETCH_S = 0.3  # ask the team for retained copies when a wait lasts this long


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
    results: dict[str, Any] = field(default_factory=dict)  # digest -> computed result


class Negotiator(Generic[T, C]):
    """One vehicle's negotiation of epochs (see the module docstring).

    Parameters
    ----------
    bus : CoopBus
        The vehicle's bus (membership, inbox, clock).
    table_type, cf_type : type
        msgspec-decodable types of the cost table and of the coordination function
        (for example ``companion.epoch.pipeline.CostTable`` and ``...TeamMessage``).
    max_rounds : int
        Agreement rounds before giving up on a disagreement.
    """

    def __init__(
        self, bus: CoopBus, table_type: type[T], cf_type: type[C], *, max_rounds: int = 4
    ) -> None:
        self.bus = bus
        self.table_type = table_type
        self.cf_type = cf_type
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
            every member computes alike (``tot_failure``).
        deadline_s : float
            Longest wait of each phase (and of each resolution round) on the bus's clock.
        """
        bus = self.bus
        clock = bus.clock
        t0 = clock.now()
        bus.begin_epoch(epoch)
        self._decoded = {k: v for k, v in self._decoded.items() if k[1] >= epoch}
        roster = bus.members()
        me = bus.uav
        table_raw = msgspec.msgpack.encode(my_table)
        bus.publish(
            bus.keys.costs(epoch, me),
            CostsMsg(**bus.header(), epoch=epoch, sent_t_s=t0, table=msgspec.Raw(table_raw)),
        )
        mine = msgspec.msgpack.decode(table_raw, type=self.table_type)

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
            return d, {"members": members, "digest": d, "assignment": result}

        ph_a = _Phase(AssignmentDigest, epoch, None, tables, bus.keys.costs(epoch), assign)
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
        return _done(
            bus,
            self._team_phase(
                result, target, make_my_cf(dict(assignment), used_tables), compute_tot,
                deadline_s, t0, t_tables, t_assign,
            ),
        )

    def next_epoch(self, at_least: int = 0) -> int:
        """An epoch number to start next: above every epoch the team has been seen in.

        A vehicle joining a running team asks :meth:`CoopBus.join_epoch` instead (it joins
        an epoch still being negotiated).
        """
        return max(at_least, self.bus.highest_epoch() + 1)

    # -- the team's TOT* -------------------------------------------------------------------------
    def _team_phase(
        self,
        result: EpochResult[T, C],
        target: str,
        my_cf: C | None,
        compute_tot: Callable[[str, Mapping[str, C]], Any],
        deadline_s: float,
        t0: float,
        t_tables: float,
        t_assign: float,
    ) -> EpochResult[T, C]:
        bus, me, epoch = self.bus, self.bus.uav, result.epoch
        clock = bus.clock
        raw = None if my_cf is None else msgspec.msgpack.encode(my_cf)
        bus.publish(
            bus.keys.cf(epoch, target, me),
            CoordinationMsg(
                **bus.header(),
                epoch=epoch,
                target=target,
                cf=msgspec.Raw(_NIL if raw is None else raw),
                abstain=raw is None,
            ),
        )
        if raw is None:
            return _finish(result, clock.now() - t0, t_tables - t0, t_assign - t_tables)
        mine = msgspec.msgpack.decode(raw, type=self.cf_type)
        team = {u for u, t in result.assignment.items() if t == target}

        def cfs() -> dict[str, C]:
            got = self._cfs(epoch, target)
            got[me] = mine
            live = bus.members()
            return {u: c for u, c in sorted(got.items()) if u in live and c is not None}

        def expected() -> set[str]:
            return {u for u in team & bus.members() if bus.epoch_seen(u) <= epoch}

        self._wait_fetching(
            lambda: expected() <= set(self._cfs(epoch, target)) | {me},
            clock.now() + deadline_s,
            bus.keys.cf(epoch, target),
        )
        failures: dict[str, str | None] = {}
        t_cfs = clock.now()

        def tot(inputs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
            members = sorted(inputs)
            value: Any = None
            failure: str | None = None
            try:
                value = compute_tot(target, inputs)
            except Exception as exc:  # deterministic failure (e.g. no common TOT): agree on it
                failure = f"{type(exc).__name__}: {exc}"
            d = digest_of("tot", epoch, target, members, value, failure)
            ph_t.results[d] = value
            failures[d] = failure
            tot_s = getattr(value, "tot_s", None)
            if tot_s is None and isinstance(value, Mapping):
                tot_s = value.get("tot_s")
            return d, {
                "target": target,
                "members": members,
                "digest": d,
                "tot_s": None if tot_s is None else float(tot_s),
                "failure": failure,
            }

        ph_t = _Phase(TotDigest, epoch, target, cfs, bus.keys.cf(epoch, target), tot)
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
            self._publish_digest(ph, rnd, False, fields)
            deadline = bus.clock.now() + deadline_s
            self._wait_fetching(
                functools.partial(self._round_done, ph, rnd, inputs),
                deadline,
                self._digest_selector(ph),
            )
            final = self._final(ph)
            if final is not None:
                return self._adopt(ph, final, rnd, inputs, deadline)
            live = bus.members()
            got = {u: m for u, m in self._digests(ph, rnd).items() if u in live}
            silent = tuple(sorted(self._participants(ph, rnd, inputs) - set(got)))
            differing = tuple(sorted(u for u, m in got.items() if m.digest != digest))
            if not differing:
                self._publish_digest(ph, rnd, True, fields)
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
        self._publish_digest(ph, final.round, True, fields)
        return PhaseResult(
            True, digest, tuple(sorted(inputs)), rnd + 1, adopted_from=final.uav
        ), inputs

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

    def _publish_digest(self, ph: _Phase, rnd: int, final: bool, fields: dict[str, Any]) -> None:
        bus = self.bus
        if ph.kind is AssignmentDigest:
            key = bus.keys.assignment(ph.epoch, bus.uav)
        else:
            assert ph.target is not None
            key = bus.keys.tot(ph.epoch, ph.target, bus.uav)
        bus.publish(key, ph.kind(**bus.header(), epoch=ph.epoch, round=rnd, final=final, **fields))

    def _digest_selector(self, ph: _Phase) -> str:
        if ph.kind is AssignmentDigest:
            return self.bus.keys.assignment(ph.epoch)
        assert ph.target is not None
        return self.bus.keys.tot(ph.epoch, ph.target)

    def _wait_fetching(self, predicate: Callable[[], bool], deadline: float, selector: str) -> bool:
        """Wait; if it lasts, ask the team once for retained copies (a missed message)."""
        bus = self.bus
        if bus.wait(predicate, min(deadline, bus.clock.now() + _REFETCH_S)):
            return True
        bus.fetch(selector)
        return bus.wait(predicate, deadline)

    # -- decoded inputs ----------------------------------------------------------------------
    def _tables(self, epoch: int) -> dict[str, T]:
        out: dict[str, T] = {}
        for u, msg in self.bus.received(CostsMsg, epoch).items():
            value = self._decode(("costs", epoch, u), msg.table, self.table_type)
            if value is not None:
                out[u] = value
        return out

    def _cfs(self, epoch: int, target: str) -> dict[str, C | None]:
        out: dict[str, C | None] = {}
        for u, msg in self.bus.received(CoordinationMsg, epoch, target).items():
            if msg.abstain:
                out[u] = None
                continue
            value = self._decode(("cf", epoch, target, u), msg.cf, self.cf_type)
            if value is not None:
                out[u] = value
        return out

    def _decode(self, key: tuple[Any, ...], raw: msgspec.Raw, typ: type) -> Any:
        """Decode an embedded payload once per received message (a bad one counts a drop)."""
        cached = self._decoded.get(key)
        if cached is not None and cached[0] is raw:
            return cached[1]
        value: Any
        try:
            value = msgspec.msgpack.decode(raw, type=typ)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
            self.bus.count_drop(DropReason.BAD_PAYLOAD, "/".join(map(str, key)), str(exc))
            value = None
        self._decoded[key] = (raw, value)
        return value


def _name(ph: _Phase) -> str:
    what = "assignment" if ph.kind is AssignmentDigest else f"TOT of {ph.target}"
    return f"epoch {ph.epoch} {what}"


def _finish(result: EpochResult[T, C], elapsed_s: float, *phases: float) -> EpochResult[T, C]:
    names = ("tables", "assignment", "cfs", "tot")
    return replace(result, elapsed_s=elapsed_s, phase_s=dict(zip(names, phases, strict=False)))


def _done(bus: CoopBus, result: EpochResult[T, C]) -> EpochResult[T, C]:
    bus.note_phase("agreed" if result.agreed else "failed")
    return result
