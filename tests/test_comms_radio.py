"""The radio budget (issue 16): compact tables and team messages, and what a real epoch costs.

Real inputs throughout: random missions from ``tools/random_mission.py`` planned with the
real pipeline (``tools/bench_comms.py``'s ``real_epoch``), negotiated over real Zenoh peers
on loopback, bytes counted at the buses and, through a relay, on the wire.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from companion.assign import assignment_value, priority_weights, team_utility
from companion.epoch.pipeline import compute_assignment, compute_team
from companion.epoch.plan import BLOCKED, TOO_CLOSE, UNREACHABLE_REASONS, Unreachable, too_close
from companion.epoch.wire import CF_THREAT_BITS, TABLE_BITS, TableCodec, TeamMessageCodec
from tests.conftest import load_tool

BUDGET_B = 8000  # one epoch of 20 vehicles and 30 targets: about 1 s of a 64 kbit/s radio


@pytest.fixture(scope="module")
def bench():
    load_tool("tools/random_mission.py")
    load_tool("tools/bench_planning.py")
    return load_tool("tools/bench_comms.py")


@pytest.fixture(scope="module")
def epoch_20x30(bench):
    return bench.real_epoch(bench.random_mission_toml(seed=1, uavs=20, targets=30))


@pytest.fixture(scope="module")
def small_epochs(bench):
    """Six random missions of 4-8 vehicles and 6-12 targets (their own seeds)."""
    sizes = [(4, 6), (5, 8), (6, 10), (6, 9), (8, 12), (7, 11)]
    return [
        bench.real_epoch(bench.random_mission_toml(seed=10 + i, uavs=u, targets=t))
        for i, (u, t) in enumerate(sizes)
    ]


# -- the codecs --------------------------------------------------------------------------------


def test_a_table_decodes_to_its_targets_with_each_median_within_half_a_step(epoch_20x30):
    codec = TableCodec(epoch_20x30.mission)
    for uav, table in epoch_20x30.tables.items():
        got = codec.decode(codec.encode(table), uav)
        assert got.uav == uav and got.targets == table.targets
        assert got.visited == table.visited and got.unreachable == table.unreachable
        for a, b in [(table.median_length_m, got.median_length_m),
                     (table.median_threat, got.median_threat)]:  # fmt: skip
            finite = [x for x in a if math.isfinite(x)]
            lo, hi = min(finite), max(finite)
            step = (hi - lo + 2**-7 * (abs(lo) + abs(hi))) / (2**TABLE_BITS - 2)  # bfloat16
            for x, y in zip(a, b, strict=True):
                assert (x == y == math.inf) or abs(x - y) <= 0.5 * step + 1e-9 * abs(x)


def test_the_normalised_rows_the_assignment_sees_move_by_two_steps_at_most(epoch_20x30):
    codec = TableCodec(epoch_20x30.mission)
    for uav, table in epoch_20x30.tables.items():
        got = codec.decode(codec.encode(table), uav)
        for a, b in [(table.median_length_m, got.median_length_m),
                     (table.median_threat, got.median_threat)]:  # fmt: skip
            a_, b_ = np.array(a), np.array(b)
            ok = np.isfinite(a_)
            assert (np.isfinite(b_) == ok).all()
            mu_a = (a_[ok] - a_[ok].min()) / np.ptp(a_[ok])
            mu_b = (b_[ok] - b_[ok].min()) / np.ptp(b_[ok])
            assert np.abs(mu_a - mu_b).max() <= 2.0 / (2**TABLE_BITS - 2)


def test_a_committed_vehicle_s_empty_table_and_reasons_of_every_kind_round_trip(epoch_20x30):
    m = epoch_20x30.mission
    codec = TableCodec(m)
    table = epoch_20x30.tables["uav1"]
    odd = Unreachable(reason="a reason no template makes", threat_index=3, threat="p7")
    keep_out = Unreachable(
        reason="every path searched (40) crosses the keep-out of threat p2 (lethal radius "
        "3000 m + margin 500 m) before T2's radar boundary", threat_index=31, threat="p2",
        code=BLOCKED,
    )  # fmt: skip
    near = Unreachable(
        reason=UNREACHABLE_REASONS[TOO_CLOSE].format(
            gap_m="2712", target="T3", radius_m="2000", clearance_m="3183"),
        code=TOO_CLOSE,
    )  # fmt: skip
    varied = msgspec.structs.replace(
        table, t_propose_s=1234.567891, visited=["T5", "T9"], committed_to=None,
        unreachable={"T1": odd, "T2": keep_out, "T3": near},
    )  # fmt: skip
    got = codec.decode(codec.encode(varied), "uav1").unreachable
    assert got == varied.unreachable
    assert [too_close(w) for w in got.values()] == [False, False, True]
    # a sentence of a template goes as its fields: the sentence itself would be longer
    free = msgspec.structs.replace(near, code=None)
    as_text = msgspec.structs.replace(varied, unreachable={"T3": free})
    as_code = msgspec.structs.replace(varied, unreachable={"T3": near})
    assert codec.decode(codec.encode(as_text), "uav1").unreachable == {"T3": free}
    assert len(codec.encode(as_code)) < len(codec.encode(as_text)) - 40
    empty = msgspec.structs.replace(table, targets=[], median_length_m=[], median_threat=[],
                                    committed_to="T3", unreachable={})  # fmt: skip
    got = codec.decode(codec.encode(empty), "uav1")
    assert got.committed_to == "T3" and got.targets == [] and got.t_propose_s == 0.0
    assert len(codec.encode(empty)) <= 8


@pytest.mark.parametrize("cut", [1, 5])
def test_a_truncated_or_padded_table_is_refused(epoch_20x30, cut):
    codec = TableCodec(epoch_20x30.mission)
    data = codec.encode(epoch_20x30.tables["uav1"])
    with pytest.raises((ValueError, msgspec.DecodeError, msgspec.ValidationError)):
        codec.decode(data[:-cut], "uav1")
    w = msgspec.msgpack.decode(data)
    w[4] = w[4] + b"\x00"  # one byte of values too many
    with pytest.raises(ValueError):
        codec.decode(msgspec.msgpack.encode(w), "uav1")
    w = msgspec.msgpack.decode(data)
    w[2] = 1 << 40  # a visited target beyond the mission's
    with pytest.raises(ValueError):
        codec.decode(msgspec.msgpack.encode(w), "uav1")


def test_a_team_message_keeps_lengths_to_a_decimetre_and_rebuilds_its_function(epoch_20x30):
    m = epoch_20x30.mission
    codec = TeamMessageCodec(m)
    for uav, msg in epoch_20x30.messages.items():
        assert msg is not None
        got = codec.decode(codec.encode(msg), uav, msg.target)
        assert got.uav == uav and got.target == msg.target
        assert np.allclose(got.boundary_lengths_m, msg.boundary_lengths_m, rtol=0, atol=0.05)
        lo, hi = min(msg.boundary_threats), max(msg.boundary_threats)
        half_step = 0.5 * (hi - lo) * (1 + 1e-6) / (2**CF_THREAT_BITS - 2) + 1e-6 * hi
        assert np.allclose(got.boundary_threats, msg.boundary_threats, rtol=0, atol=half_step)
        assert got.cf.orbit_time_s == msg.cf.orbit_time_s  # the mission's, exactly
        assert got.cf.speed_nom_mps == msg.cf.speed_nom_mps
        assert got.cf.speed_min_mps == pytest.approx(msg.cf.speed_min_mps, rel=1e-7)
        assert len(got.cf.feasible_s) == len(msg.cf.feasible_s) > 0
        assert np.allclose(got.cf.feasible_s, msg.cf.feasible_s, rtol=0, atol=1e-3)
        with pytest.raises((ValueError, msgspec.DecodeError)):
            codec.decode(codec.encode(msg)[:-1], uav, msg.target)


def test_a_team_message_off_the_mission_s_limits_sends_them_exactly(epoch_20x30):
    codec = TeamMessageCodec(epoch_20x30.mission)
    msg = next(x for x in epoch_20x30.messages.values() if x is not None)
    cf = msgspec.structs.replace(msg.cf, orbit_time_s=31.0, speed_nom_mps=101.5)
    got = codec.decode(codec.encode(msgspec.structs.replace(msg, cf=cf)), msg.uav, msg.target)
    assert (got.cf.orbit_time_s, got.cf.speed_nom_mps) == (31.0, 101.5)
    cf = msgspec.structs.replace(msg.cf, orbit_time_s=None)
    got = codec.decode(codec.encode(msgspec.structs.replace(msg, cf=cf)), msg.uav, msg.target)
    assert got.cf.orbit_time_s is None


def test_a_first_team_message_is_the_prefix_of_the_whole_one_on_the_radio_too(epoch_20x30):
    m = epoch_20x30.mission
    codec, k = TeamMessageCodec(m), m.planner.k
    for uav, msg in epoch_20x30.messages.items():
        assert msg is not None
        whole = epoch_20x30.whole_message(uav, msg.target)
        assert msg.more and len(msg.boundary_lengths_m) == k and not whole.more
        assert whole.prefix == (k if len(whole.boundary_lengths_m) > k else 0)
        assert whole.boundary_lengths_m[:k] == msg.boundary_lengths_m  # the same builds
        assert whole.boundary_threats[:k] == msg.boundary_threats
        first, again = (codec.decode(codec.encode(x), uav, msg.target) for x in (msg, whole))
        assert first.more and again.prefix == whole.prefix
        # the whole message's first k are coded apart: they decode as the first message's
        assert again.boundary_lengths_m[:k] == first.boundary_lengths_m
        assert again.boundary_threats[:k] == first.boundary_threats
        assert again.cf == first.cf
    msg = next(x for x in epoch_20x30.messages.values() if x is not None)
    for bad in ({"prefix": 3, "more": True}, {"prefix": len(msg.boundary_lengths_m)},
                {"prefix": -1, "more": False}):  # fmt: skip
        with pytest.raises(ValueError, match="prefix"):
            codec.encode(msgspec.structs.replace(msg, **bad))


def test_a_team_that_needs_more_candidates_gets_what_every_candidate_at_once_gives(
    epoch_20x30, small_epochs
):
    needed = 0
    for epoch in [epoch_20x30, *small_epochs]:
        m = epoch.mission
        for target in sorted({t for t in epoch.assigned.values() if t is not None}):
            team = {u for u, t in epoch.assigned.items() if t == target}
            first = {u: msg for u in team if (msg := epoch.message(u, target)) is not None}
            lazy = compute_team(m, target, first)
            needed += bool(lazy.needs)
            if lazy.needs:
                assert lazy.tot is None and set(lazy.needs) <= team
            every = {u: msg for u in first if (msg := epoch.whole_message(u, target))}
            assert epoch.team(target) == compute_team(m, target, every), (m.name, target)
    assert needed  # some team of these epochs needs more than its members' first k


# -- what is agreed --------------------------------------------------------------------------


def test_on_random_missions_the_compact_inputs_give_the_full_precision_g_and_tot(
    bench, small_epochs, epoch_20x30
):
    for epoch in [*small_epochs, epoch_20x30]:
        cmp = bench.compare(epoch)  # what every vehicle computes from the decoded bytes
        assert cmp["same_assignment"], epoch.mission.name
        assert cmp["tot_diff_s"], epoch.mission.name
        for target, diff in cmp["tot_diff_s"].items():
            assert abs(diff) < 1e-3, (epoch.mission.name, target, diff)


def test_a_real_20_vehicle_30_target_epoch_fits_the_radio_budget(bench, epoch_20x30):
    count = bench.count_epoch(epoch_20x30, bench.current_impl(epoch_20x30))
    results = count.results
    assert len(results) == 20 and all(r.agreed for r in results.values())
    # every vehicle agreed on the full-precision G*, and on TOT*s within a millisecond of the
    # full-precision ones, computed centrally from the same compact bytes
    m = epoch_20x30.mission
    assert all(r.assignment == epoch_20x30.assigned for r in results.values())
    codec = TeamMessageCodec(m)
    for r in results.values():
        full = epoch_20x30.team(r.target).tot
        central = epoch_20x30.team(
            r.target, lambda x, r=r: codec.decode(codec.encode(x), x.uav, r.target)
        ).tot
        assert r.tot == central and abs(r.tot.tot_s - full.tot_s) < 1e-3
    # counted at the buses: keys and payloads of every publication of the epoch
    at_bus = sum(
        c["key_bytes"] + c["payload_bytes"]
        for kinds in count.at_bus
        for kind, c in kinds.items()
        if kind in bench.KINDS
    )
    assert at_bus == sum(len(k.encode()) + len(d) for k, d in count.puts)
    assert at_bus < BUDGET_B
    # and on the wire: the same publications through a relay between two Zenoh peers
    assert sum(bench.wire_bytes(m.name, count.puts).values()) < BUDGET_B


def test_the_compact_tables_are_what_the_assignment_is_computed_from(epoch_20x30):
    m = epoch_20x30.mission
    codec = TableCodec(m)
    decoded = {u: codec.decode(codec.encode(t), u) for u, t in epoch_20x30.tables.items()}
    assert compute_assignment(m, decoded).assigned == epoch_20x30.assigned


def _full_precision_value(mission, full, assigned):
    """V(G) of ``assigned`` on the full-precision satisficing sets and margins of ``full``."""
    sat, targets = full.satisficing, full.open_targets
    order = list(full.assigned)
    for i, u in enumerate(order):  # every choice must be satisficing at full precision too
        assert assigned[u] is None or targets.index(assigned[u]) in sat.sets[i], u
    picks = [None if assigned[u] is None else targets.index(assigned[u]) for u in order]
    n = len(order)
    utilities = [0.0] + [team_utility(k) for k in range(1, n + 1)]
    weights = priority_weights(np.ones(len(targets)), len(targets))
    return assignment_value(picks, sat.margin, weights, mission.assignment.epsilon, utilities)


def test_where_the_rounding_breaks_a_tie_every_vehicle_agrees_on_an_equally_good_g(bench):
    # Seed 27 (when written): two assignments tie exactly at full precision (uav5 and uav8
    # swap T2 and T26: the same teams, the same least margin); the search picks one at full
    # precision and the other on the compact tables. Whatever the case, every vehicle agrees
    # on the G* of the compact tables, and that G* is as good as the full-precision one.
    epoch = bench.real_epoch(bench.random_mission_toml(seed=27, uavs=20, targets=30))
    m = epoch.mission
    codec = TableCodec(m)
    decoded = {u: codec.decode(codec.encode(t), u) for u, t in epoch.tables.items()}
    central = compute_assignment(m, decoded).assigned
    full = compute_assignment(m, epoch.tables)
    assert _full_precision_value(m, full, central) == pytest.approx(full.value, rel=1e-12)
    count = bench.count_epoch(epoch, bench.current_impl(epoch))
    assert all(r.agreed and r.assignment == central for r in count.results.values())
