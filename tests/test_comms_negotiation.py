"""Epoch negotiation over real Zenoh peers on loopback (peer mode, multicast off, 127.0.0.1)."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import msgspec
import pytest
import zenoh

from companion.comms import (
    WIRE_VERSION,
    AssignmentDigest,
    CoopBus,
    CostsMsg,
    MembershipChange,
    MonotonicClock,
    Negotiator,
    StateMsg,
    TeamKeys,
    ThreatReport,
    WireCodec,
    peer_config,
)
from companion.comms.local import free_ports, loopback_endpoints, open_loopback_bus
from companion.comms.negotiate import MoreInputs

MISSION = "m1"
CLOCK = MonotonicClock()


class Table(msgspec.Struct, frozen=True):
    uav: str
    costs: dict[str, float]


class CF(msgspec.Struct, frozen=True):
    lo_s: float
    hi_s: float


def assign_cheapest(tables: dict[str, Table]) -> dict[str, str | None]:
    return {u: min(t.costs, key=lambda k: (t.costs[k], k)) for u, t in tables.items()}


def common_tot(target: str, cfs: dict[str, CF]) -> dict[str, Any]:
    lo = max(c.lo_s for c in cfs.values())
    if lo > min(c.hi_s for c in cfs.values()):
        raise ValueError("no common TOT")
    return {"tot_s": lo, "members": sorted(cfs)}


def table_of(i: int, uav: str, epoch: int = 0) -> Table:
    return Table(uav, {f"T{j}": float((3 * i + 2 * j + epoch) % 4) for j in range(3)})


def cf_of(i: int) -> Callable[[Any, Any], CF]:
    return lambda assignment, tables: CF(10.0 + i, 50.0 + i)


class Team:
    """Buses of a loopback team; ``endpoints[-1]`` is kept free for an extra peer."""

    def __init__(self, uavs: Sequence[str], spare: int = 1) -> None:
        self.uavs = list(uavs)
        self.endpoints = loopback_endpoints(free_ports(len(uavs) + spare))
        self.buses: dict[str, CoopBus] = {}

    def open(self, uav: str, **kw: Any) -> CoopBus:
        i = self.uavs.index(uav)
        bus = open_loopback_bus(MISSION, uav, self.uavs, i, self.endpoints, CLOCK, **kw)
        self.buses[uav] = bus
        return bus

    def close(self) -> None:
        for bus in self.buses.values():
            bus.close()


@pytest.fixture
def team_factory() -> Iterator[Callable[..., Team]]:
    teams: list[Team] = []

    def make(n: int, spare: int = 1) -> Team:
        team = Team([f"u{i}" for i in range(n)], spare)
        teams.append(team)
        return team

    yield make
    for t in teams:
        t.close()


def open_all(team: Team, uavs: Sequence[str] | None = None) -> list[CoopBus]:
    uavs = team.uavs if uavs is None else uavs
    buses = [team.open(u) for u in uavs]
    for b in buses:
        assert b.wait_for_members(uavs, 10.0), f"{b.uav} sees only {sorted(b.members())}"
    return buses


def run_all(
    buses: Sequence[CoopBus],
    epoch: int,
    *,
    assign: Callable[..., Any] = assign_cheapest,
    assign_of: dict[str, Callable[..., Any]] | None = None,
    deadline_s: float = 3.0,
) -> dict[str, Any]:
    results: dict[str, Any] = {}
    errors: list[BaseException] = []

    def run(i: int, bus: CoopBus) -> None:
        try:
            neg = Negotiator(bus, Table, CF)
            fn = (assign_of or {}).get(bus.uav, assign)
            results[bus.uav] = neg.run_epoch(
                epoch, table_of(i, bus.uav, epoch), fn, cf_of(i), common_tot, deadline_s
            )
        except BaseException as exc:  # surfaced in the test thread
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(int(b.uav[1:]), b)) for b in buses]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30.0)
    assert not errors, errors
    return results


def test_five_vehicles_agree_on_one_assignment_and_one_tot_per_team(team_factory):
    buses = open_all(team_factory(5))
    results = run_all(buses, 0)
    tables = {b.uav: table_of(int(b.uav[1:]), b.uav) for b in buses}
    expected = assign_cheapest(tables)
    assert all(r.agreed for r in results.values())
    assert {r.assignment_phase.digest for r in results.values()} == {
        results["u0"].assignment_phase.digest
    }
    for u, r in results.items():
        assert r.assignment == expected and r.target == expected[u]
        team = sorted(v for v, t in expected.items() if t == r.target)
        assert r.tot == common_tot(r.target, {v: CF(10.0 + int(v[1:]), 50.0 + int(v[1:]))
                                              for v in team})
        assert r.tot_phase.members == tuple(team)


def test_a_regular_epoch_costs_a_vehicle_three_messages_and_a_team_of_one_two(team_factory):
    buses = open_all(team_factory(3))

    def two_and_one(tables: dict[str, Table]) -> dict[str, str | None]:
        return {"u0": "T0", "u1": "T0", "u2": "T1"}

    results = run_all(buses, 0, assign=two_and_one)
    assert all(r.agreed and r.assignment_phase.rounds == 1 for r in results.values())
    assert results["u2"].tot is not None and results["u0"].tot_phase.members == ("u0", "u1")
    sent = {b.uav: {k: c["msgs"] for k, c in b.traffic_by_kind.items()} for b in buses}
    # its table, its function carrying its assignment digest, its TOT digest; no finals
    assert sent["u0"] == sent["u1"] == {"costs": 1, "cf": 1, "tot": 1}
    # alone on T1: nobody waits for its function or its TOT digest (only retained)
    assert sent["u2"] == {"costs": 1, "assignment": 1}


def run_each(buses: Sequence[CoopBus], run: Callable[[int, CoopBus], None]) -> None:
    """``run(i, bus)`` for every bus at once, in threads (joined)."""
    threads = [threading.Thread(target=run, args=(i, b)) for i, b in enumerate(buses)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30.0)


class PartCF(msgspec.Struct, frozen=True):
    lo_s: float
    hi_s: float
    whole: bool  # False: a part (the first candidates); the whole one may widen the range


def test_a_team_that_needs_more_of_its_functions_gets_them_whole_and_agrees_on_them(
    team_factory,
):
    buses = open_all(team_factory(3))
    called: dict[str, int] = {}

    def part(i: int) -> Callable[[Any, Any], PartCF]:  # u2's part misses the others' ranges
        return lambda a, t: PartCF(60.0 if i == 2 else 10.0 + i, 90.0 if i == 2 else 50.0, False)

    def whole(i: int) -> Callable[[], PartCF]:
        def make() -> PartCF:
            called[f"u{i}"] = called.get(f"u{i}", 0) + 1
            return PartCF(30.0 if i == 2 else 10.0 + i, 90.0 if i == 2 else 50.0, True)

        return make

    def tot(target: str, cfs: dict[str, PartCF]) -> dict[str, Any]:
        if max(c.lo_s for c in cfs.values()) > min(c.hi_s for c in cfs.values()):
            parts = [u for u, c in cfs.items() if not c.whole]
            if parts:  # only whole functions may show there is none
                raise MoreInputs(parts)
            raise ValueError("no common TOT")
        return {"tot_s": max(c.lo_s for c in cfs.values())}

    results: dict[str, Any] = {}

    def run(i: int, bus: CoopBus) -> None:
        neg = Negotiator(bus, Table, PartCF)
        results[bus.uav] = neg.run_epoch(
            0, table_of(i, bus.uav), lambda t: dict.fromkeys(t, "T0"), part(i), tot, 3.0,
            extend_my_cf=whole(i),
        )  # fmt: skip

    run_each(buses, run)
    assert len(results) == 3 and all(r.agreed for r in results.values())
    # u2's part misses the others' in every view: it sends its whole function (once); the
    # others' parts are enough beside it (they send theirs only if they computed before it
    # came), and TOT* is the one the whole functions give, agreed without waiting out a
    # deadline for a function nobody needs
    assert called.get("u2") == 1 and all(n == 1 for n in called.values())
    assert all(r.tot == {"tot_s": 30.0} for r in results.values())
    assert all(r.cfs["u2"].whole for r in results.values())
    assert all(r.elapsed_s < 2.5 for r in results.values())
    sent = {b.uav: {k: c["msgs"] for k, c in b.traffic_by_kind.items()} for b in buses}
    assert sent["u2"]["cf"] == 2  # the part, then the whole


def test_a_team_whose_part_suffices_never_asks_for_the_whole(team_factory):
    buses = open_all(team_factory(2))
    asked: list[str] = []
    results: dict[str, Any] = {}

    def run(i: int, bus: CoopBus) -> None:
        neg = Negotiator(bus, Table, CF)
        results[bus.uav] = neg.run_epoch(
            0, table_of(i, bus.uav), lambda t: dict.fromkeys(t, "T0"), cf_of(i), common_tot,
            3.0, extend_my_cf=lambda: asked.append(bus.uav),  # type: ignore[func-returns-value]
        )  # fmt: skip

    run_each(buses, run)
    assert all(r.agreed and r.tot["tot_s"] == 11.0 for r in results.values()) and not asked


def test_a_vehicle_closed_during_negotiation_is_left_out_by_the_rest(team_factory):
    team = team_factory(5)
    buses = open_all(team)
    rest, leaving = buses[:4], buses[4]
    out: dict[str, Any] = {}
    runner = threading.Thread(target=lambda: out.update(run_all(rest, 0, deadline_s=10.0)))
    runner.start()
    # the others are waiting for u4's table: close it then
    assert rest[0].wait(lambda: {"u1", "u2", "u3"} <= set(_tables_seen(rest[0], 0)),
                        CLOCK.now() + 10.0)
    leaving.close()
    runner.join(30.0)
    assert set(out) == {"u0", "u1", "u2", "u3"}
    for r in out.values():
        assert r.agreed and "u4" not in r.assignment and "u4" not in r.assignment_phase.members
        assert r.left_out == ()  # it was dropped because it left, not by the deadline


def _tables_seen(bus: CoopBus, epoch: int) -> dict[str, Any]:
    return bus.received(CostsMsg, epoch)


def test_a_disagreement_is_detected_and_never_reported_as_agreed(team_factory):
    buses = open_all(team_factory(3))

    def skewed(tables: dict[str, Table]) -> dict[str, str | None]:
        return {u: "T2" for u in tables}  # another software version, say

    results = run_all(buses, 0, assign_of={"u2": skewed}, deadline_s=2.0)
    assert not any(r.agreed for r in results.values())
    assert results["u0"].assignment_phase.disagreeing == ("u2",)
    assert results["u2"].assignment_phase.disagreeing == ("u0", "u1")


def test_messages_of_another_mission_and_random_bytes_are_dropped_logged_and_counted(
    team_factory, caplog
):
    team = team_factory(2)
    buses = open_all(team)
    keys, other = TeamKeys(MISSION), TeamKeys("other")
    head = {"version": WIRE_VERSION, "mission": MISSION, "uav": "u1"}
    wire = WireCodec(MISSION, [*team.uavs, "u9"])
    state = StateMsg(**head, t_s=0.0, epoch=0)
    junk = [
        # a body of another mission under this mission's key
        (keys.state("u1"), WireCodec("other", team.uavs).encode(other.state("u1"), state)),
        (keys.costs(0, "u1"), b"\x93\x01random bytes"),
        (keys.state("u9"), wire.encode(keys.state("u9"), state)),
        # the first wire format (a map with field names)
        (keys.state("u1"), msgspec.msgpack.encode({**head, "version": 1, "type": "state"})),
        (keys.state("u0"), wire.encode(keys.state("u0"), state)),
        (keys.costs(0, "u1"), wire.encode(keys.state("u1"), state)),
        # a key a vehicle subscribes to (epoch/**) that is none of the team's
        (f"coop/{MISSION}/epoch/x/costs/u1", b"x"),
    ]
    expected = {"malformed": 1, "unknown_sender": 1, "bad_version": 1,
                "impersonation": 1, "key_mismatch": 2, "unknown_key": 1}
    conf = peer_config([team.endpoints[-1]], team.endpoints[:2])
    caplog.set_level(logging.WARNING, logger="companion.comms.bus")
    with zenoh.open(conf) as intruder:
        target = buses[0]
        assert target.wait(lambda: len(intruder.info.peers_zid()) >= 2, CLOCK.now() + 10.0)
        for key, data in junk:
            intruder.put(key, data)
        assert target.wait(lambda: sum(target.drops.values()) >= len(junk), CLOCK.now() + 10.0)
    assert target.drops == expected
    assert target.states() == {}
    assert sum("dropped" in r.getMessage() for r in caplog.records) >= len(junk)
    results = run_all(buses, 0)  # the team still works
    assert all(r.agreed for r in results.values())


def test_stale_epoch_messages_are_dropped(team_factory):
    buses = open_all(team_factory(2))
    run_all(buses, 0)
    run_all(buses, 1)
    stale = CostsMsg(version=WIRE_VERSION, mission=MISSION, uav="u1", epoch=0,
                     table=msgspec.Raw(msgspec.msgpack.encode(table_of(1, "u1"))))
    key = TeamKeys(MISSION).costs(0, "u1")
    assert buses[0].ingest(key, buses[1].wire.encode(key, stale)) is None
    assert buses[0].drops.get("stale_epoch", 0) >= 1


def test_a_late_joiner_learns_the_epoch_and_joins_the_next_one_cleanly(team_factory):
    team = team_factory(5)
    early = open_all(team, team.uavs[:4])
    first = run_all(early, 0)
    assert all(r.agreed and "u4" not in r.assignment for r in first.values())
    for b in early:
        b.drain_events()
    newcomer = team.open("u4")
    assert newcomer.wait_for_members(team.uavs, 10.0)
    assert newcomer.discover_epoch(2.0) == 0  # the team's epoch, learnt from its states
    epoch = newcomer.join_epoch(2.0)
    assert epoch == 1 == Negotiator(newcomer, Table, CF).next_epoch()  # 0 is over: the next
    for b in early:  # each of the others sees it join: that is what starts epoch 1 there
        assert b.wait(lambda b=b: any(isinstance(e, MembershipChange) and e.uav == "u4"
                                      for e in list(b._events)), CLOCK.now() + 10.0)
    second = run_all([*early, newcomer], epoch)
    assert set(second) == set(team.uavs)
    assert all(r.agreed and set(r.assignment) == set(team.uavs) for r in second.values())
    assert len({r.assignment_phase.digest for r in second.values()}) == 1


def test_threat_reports_reach_everyone_and_late_vehicles_fetch_them(team_factory):
    team = team_factory(3)
    a, b = open_all(team, team.uavs[:2])
    a.report_threat("p1", (100.0, -50.0), lethal_radius_m=500.0, detect_radius_m=2000.0, t_s=1.0)
    assert b.wait(lambda: "p1" in b.threats(), CLOCK.now() + 10.0)
    assert any(isinstance(e, ThreatReport) and e.report_id == "p1" for e in b.drain_events())
    c = team.open("u2")
    assert c.wait_for_members(team.uavs, 10.0)
    c.discover_epoch(2.0)
    assert c.threats()["p1"].east_m == 100.0


def _run_one(bus: CoopBus, epoch: int, deadline_s: float, out: dict[str, Any],
             gate: Callable[[], bool] | None = None) -> threading.Thread:
    """Run one vehicle's epoch in a thread, once ``gate()`` holds (a condition, not a sleep)."""

    def run() -> None:
        if gate is not None:
            assert bus.wait(gate, CLOCK.now() + 10.0)
        i = int(bus.uav[1:])
        out[bus.uav] = Negotiator(bus, Table, CF).run_epoch(
            epoch, table_of(i, bus.uav, epoch), assign_cheapest, cf_of(i), common_tot, deadline_s
        )

    t = threading.Thread(target=run)
    t.start()
    return t


def _digest_seen(bus: CoopBus, sender: str, final: bool = False) -> Callable[[], bool]:
    def seen() -> bool:
        rounds = bus.received(AssignmentDigest, 0).get(sender, {})
        return any(m.final or not final for m in rounds.values())

    return seen


def test_differing_views_of_the_tables_are_resolved_from_their_union(team_factory):
    u0, u1, u2 = open_all(team_factory(3))
    out: dict[str, Any] = {}
    # u0 gives up waiting for u2's table early; u1 waits long enough to get it
    threads = [
        _run_one(u0, 0, 0.5, out),
        _run_one(u1, 0, 5.0, out),
        _run_one(u2, 0, 5.0, out, gate=_digest_seen(u2, "u0")),
    ]
    for t in threads:
        t.join(30.0)
    assert set(out) == {"u0", "u1", "u2"}
    assert out["u0"].left_out == ("u2",)  # its first view lacked u2 ...
    for r in out.values():  # ... and the resolution round put u2 back in, for everyone
        assert r.agreed and r.assignment_phase.members == ("u0", "u1", "u2")
        assert r.assignment_phase.rounds == 2
    assert len({r.assignment_phase.digest for r in out.values()}) == 1


def test_a_vehicle_that_comes_after_the_team_agreed_adopts_the_final_digest(team_factory):
    u0, u1, u2 = open_all(team_factory(3))
    out: dict[str, Any] = {}
    first = [_run_one(u0, 0, 0.3, out), _run_one(u1, 0, 0.3, out)]
    for t in first:
        t.join(30.0)
    late = _run_one(u2, 0, 5.0, out)
    late.join(30.0)
    assert out["u0"].agreed and out["u0"].assignment_phase.members == ("u0", "u1")
    r2 = out["u2"]
    assert r2.agreed and r2.assignment_phase.adopted_from in ("u0", "u1")
    assert r2.assignment == out["u0"].assignment and r2.target is None


def test_a_vehicle_joining_mid_negotiation_joins_the_epoch_in_progress(team_factory):
    team = team_factory(3)
    u0, u1 = open_all(team, team.uavs[:2])
    out: dict[str, Any] = {}
    waiting = _run_one(u0, 0, 10.0, out)  # waits for u1's table meanwhile
    assert u1.wait(lambda: bool(u1.received(CostsMsg, 0)), CLOCK.now() + 10.0)
    newcomer = team.open("u2")
    assert newcomer.wait_for_members(team.uavs, 10.0)
    assert newcomer.join_epoch(2.0) == 0
    rest = [_run_one(u1, 0, 10.0, out), _run_one(newcomer, 0, 10.0, out)]
    for t in [waiting, *rest]:
        t.join(30.0)
    assert all(r.agreed and r.assignment_phase.members == ("u0", "u1", "u2") for r in out.values())
    assert len({r.assignment_phase.digest for r in out.values()}) == 1
