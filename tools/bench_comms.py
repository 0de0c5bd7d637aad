"""Benchmark: what one real planning epoch costs the team's radio, and how long it takes.

A telemetry radio (SiK class) shares some 64 kbit/s among the whole team. For each mission
(the case study's 5 vehicles, and random missions of ``--vehicles`` vehicles and
``--targets`` targets from ``tools/random_mission.py``), every vehicle's real inputs are
planned with the real pipeline (``EpochPlanner``: its cost table from k-best paths, its team
message from its boundary candidates), then one epoch is negotiated over real Zenoh peers on
loopback (one process, full mesh, multicast off), each vehicle in its own thread with its own
:class:`~companion.comms.Negotiator`, twice:

- *baseline*: the ``companion`` package of ``--baseline`` (default ``2d7f43b``, before the
  radio budget) imported from git, with its wire format and protocol;
- *now*: this tree, with the compact codecs of ``companion.epoch.wire``.

Counted at each bus: messages, key bytes and payload bytes published, per kind of key (each
publication crosses a shared radio channel once). *Wire* adds Zenoh's own framing per
message, measured here through a TCP relay between two peers on loopback (TCP/IP headers
not included: a radio link carries its own, or none). The planning functions are memoised
(pure: the same inputs give the same result), so that 20 threads do not queue for the GIL to
compute one G*; the wall times are then the negotiation's own.

Also: the results agreed (G*, TOT*) against those computed centrally from the full-precision
inputs, and with ``--check N`` that comparison on N more random missions without Zenoh.
Then how long a lost vehicle stays in the team (``--skip-membership`` to skip).

    .venv/bin/python tools/bench_comms.py                      # case study and 20 x 30
    .venv/bin/python tools/bench_comms.py --vehicles 20 --targets 30 --check 20
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import zenoh
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from companion.comms import MonotonicClock, Negotiator, peer_config
from companion.comms.local import free_ports, loopback_endpoints, open_loopback_bus
from companion.comms.negotiate import MoreInputs
from companion.epoch.pipeline import (
    CostTable,
    EpochPlanner,
    TeamMessage,
    Threats,
    compute_assignment,
    compute_team,
)
from companion.epoch.plan import TeamResult, initial_starts
from companion.epoch.wire import TableCodec, TeamMessageCodec
from companion.mission import Mission, mission_from_dict

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

from bench_planning import load_baseline  # noqa: E402
from random_mission import random_mission_toml  # noqa: E402

__all__ = ["RealEpoch", "compare", "count_epoch", "main", "real_epoch", "wire_bytes"]

CASE_STUDY = ROOT / "missions" / "case_study.toml"
BASELINE = "companion_base"  # the name the baseline package is imported under
RADIO_BPS = 64_000
KINDS = ("costs", "assignment", "cf", "tot")


# -- the real inputs of one epoch ------------------------------------------------------------


@dataclass
class RealEpoch:
    """One epoch's real inputs: every vehicle's table and, for its target under the
    full-precision G*, its team message (planned from the mission's starts)."""

    text: str  # the mission's TOML
    mission: Mission
    tables: dict[str, CostTable]
    messages: dict[str, TeamMessage | None]
    assigned: dict[str, str | None]  # G* from the full-precision tables
    planner: EpochPlanner
    threats: Threats

    def message(self, uav: str, target: str) -> TeamMessage | None:
        """The team message of ``uav`` for ``target`` (planned now if not planned yet)."""
        if self.assigned.get(uav) != target:
            out = self.planner.team_message(
                uav, initial_starts(self.mission)[uav], target, self.threats
            )
            return None if out is None else out[0]
        return self.messages[uav]

    def whole_message(self, uav: str, target: str) -> TeamMessage | None:
        """The team message of ``uav`` for ``target`` with every candidate (sent when its
        team's TOT* needs more than the first ones, ``TeamResult.needs``)."""
        out = self.planner.team_message(
            uav, initial_starts(self.mission)[uav], target, self.threats, True
        )
        return None if out is None else out[0]

    def team(
        self, target: str, radio: Callable[[TeamMessage], TeamMessage] | None = None
    ) -> TeamResult:
        """The TOT* of ``target``'s team under G*, from its messages as ``radio`` gives them
        (each member's, whole where the team needs it: what the members do)."""
        radio = radio or (lambda msg: msg)
        team = {u for u, t in self.assigned.items() if t == target}
        msgs = {u: radio(msg) for u in team if (msg := self.message(u, target)) is not None}
        result = compute_team(self.mission, target, msgs)
        if result.needs:
            for u in result.needs:
                if (whole := self.whole_message(u, target)) is not None:
                    msgs[u] = radio(whole)
            result = compute_team(self.mission, target, msgs)
        return result


def real_epoch(text: str) -> RealEpoch:
    """Plan every vehicle's part of the first epoch of the mission ``text`` (TOML)."""
    m = mission_from_dict(tomllib.loads(text))
    threats = Threats.of(Threats.known_of(m))
    starts = initial_starts(m)
    planner = EpochPlanner(m)
    targets = [t.id for t in m.targets]
    tables = {
        u.id: planner.table(u.id, starts[u.id], targets, threats, t_propose_s=0.0, visited=[])
        for u in m.uavs
    }
    assigned = compute_assignment(m, tables).assigned
    messages: dict[str, TeamMessage | None] = {}
    for u, t in assigned.items():
        if t is not None:
            out = planner.team_message(u, starts[u], t, threats)
            messages[u] = None if out is None else out[0]
    return RealEpoch(text, m, tables, messages, assigned, planner, threats)


# -- one negotiated epoch, counted at the buses ----------------------------------------------


def _memo(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` memoised on the msgpack of its arguments (the planning functions are pure)."""
    cache: dict[bytes, Any] = {}
    lock = threading.Lock()

    def call(*args: Any) -> Any:
        key = msgspec.msgpack.encode(
            [sorted(a.items()) if isinstance(a, Mapping) else a for a in args]
        )
        with lock:
            if key not in cache:
                try:
                    cache[key] = (fn(*args), None)
                except Exception as exc:  # a deterministic failure is a result too
                    cache[key] = (None, exc)
        value, exc = cache[key]
        if exc is not None:
            raise exc
        return value

    return call


@dataclass
class Impl:
    """What one implementation negotiates with: its bus opener, negotiator and types."""

    name: str
    open_bus: Callable[..., Any]
    negotiator: Callable[[Any], Any]
    functions: Callable[[str], tuple[Callable[..., Any], ...]]  # uav -> (assign, cf, tot)
    table: Callable[[str], Any]  # uav -> its table, in this implementation's type


def current_impl(epoch: RealEpoch) -> Impl:
    m = epoch.mission

    def tot(target: str, msgs: Mapping[str, TeamMessage]) -> Any:
        team = compute_team(m, target, dict(msgs))
        if team.needs:
            raise MoreInputs(team.needs)
        if team.tot is None:
            raise RuntimeError(team.failure or f"no common TOT for {target}")
        return team.tot

    assign = _memo(lambda tables: compute_assignment(m, dict(tables)).assigned)
    tot_memo = _memo(tot)

    def functions(uav: str) -> tuple[Callable[..., Any], ...]:
        def cf(a: Mapping[str, str | None], tables: Any) -> TeamMessage | None:
            target = a.get(uav)
            return None if target is None else epoch.message(uav, target)

        def whole() -> TeamMessage | None:
            target = epoch.assigned.get(uav)
            return None if target is None else epoch.whole_message(uav, target)

        return assign, cf, tot_memo, whole

    return Impl(
        "now",
        open_loopback_bus,
        lambda bus: Negotiator(bus, TableCodec(m), TeamMessageCodec(m)),
        functions,
        epoch.tables.__getitem__,
    )


def baseline_impl(epoch: RealEpoch, root: str = BASELINE) -> Impl:
    """The same epoch with the baseline package (its types, wire format and protocol)."""
    for sub in ("comms.local", "comms.negotiate"):
        importlib.import_module(f"{root}.{sub}")
    P = sys.modules[f"{root}.epoch.pipeline"]
    local = sys.modules[f"{root}.comms.local"]
    neg = sys.modules[f"{root}.comms.negotiate"]
    m = sys.modules[f"{root}.mission"].mission_from_dict(tomllib.loads(epoch.text))

    def convert(x: Any, typ: type) -> Any:
        return None if x is None else msgspec.convert(msgspec.to_builtins(x), typ)

    def tot(target: str, msgs: Mapping[str, Any]) -> Any:
        team = P.compute_team(m, target, dict(msgs))
        if team.tot is None:
            raise RuntimeError(team.failure or f"no common TOT for {target}")
        return team.tot

    assign = _memo(lambda tables: P.compute_assignment(m, dict(tables)).assigned)
    tot_memo = _memo(tot)

    def functions(uav: str) -> tuple[Callable[..., Any], ...]:
        def cf(a: Mapping[str, str | None], tables: Any) -> Any:
            target = a.get(uav)
            msg = None if target is None else epoch.message(uav, target)
            return convert(msg, P.TeamMessage)

        return assign, cf, tot_memo

    return Impl(
        "baseline",
        local.open_loopback_bus,
        lambda bus: neg.Negotiator(bus, P.CostTable, P.TeamMessage),
        functions,
        lambda uav: convert(epoch.tables[uav], P.CostTable),
    )


class _Recorder:
    """A session stand-in that records every put (key, bytes) and passes everything on."""

    def __init__(self, session: Any, log: list[tuple[str, bytes]], lock: threading.Lock):
        self._session, self._log, self._lock = session, log, lock

    def put(self, key: Any, payload: Any, **kwargs: Any) -> Any:
        with self._lock:
            self._log.append((str(key), bytes(payload)))
        return self._session.put(key, payload, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._session, name)


def kind_of(key: str) -> str:
    """``costs``, ``assignment``, ``cf``, ``tot`` (epoch keys) or the key's kind."""
    parts = key.split("/")
    return parts[4] if len(parts) > 4 and parts[2] == "epoch" else parts[2]


@dataclass
class EpochCount:
    """What one implementation's team published in the last epoch (``puts``: key, bytes,
    in order), the wall seconds of each epoch and every vehicle's last result."""

    puts: list[tuple[str, bytes]]
    walls_s: list[float]
    results: dict[str, Any]
    at_bus: list[dict[str, dict[str, int]]]  # per bus that counts: its traffic_by_kind
    wire: dict[str, int] | None = None  # per kind, measured by :func:`wire_bytes`

    def kinds(self) -> dict[str, list[int]]:
        """Per kind: ``[messages, key bytes, payload bytes]``."""
        out: dict[str, list[int]] = {}
        for key, data in self.puts:
            c = out.setdefault(kind_of(key), [0, 0, 0])
            c[0] += 1
            c[1] += len(key.encode())
            c[2] += len(data)
        return out


def count_epoch(
    epoch: RealEpoch, impl: Impl, *, epochs: int = 1, deadline_s: float = 30.0
) -> EpochCount:
    """Negotiate ``epochs`` epochs (same inputs) over a loopback team with ``impl``; what
    was put in the last one."""
    m = epoch.mission
    uavs = [u.id for u in m.uavs]
    clock = MonotonicClock()
    buses = _open_team(impl, m.name, uavs, clock)
    try:
        negs = {b.uav: impl.negotiator(b) for b in buses}
        walls: list[float] = []
        log: list[tuple[str, bytes]] = []
        lock = threading.Lock()
        for b in buses:
            b.session = _Recorder(b.session, log, lock)
        results: dict[str, Any] = {}
        counted = [b for b in buses if hasattr(b, "traffic_by_kind")]
        for n in range(epochs):
            with lock:
                log.clear()
            before = [b.traffic_by_kind for b in counted]
            results = {}

            def run(b: Any, n: int = n, results: dict[str, Any] = results) -> None:
                assign, cf, tot, *whole = impl.functions(b.uav)  # the baseline's: 3
                results[b.uav] = negs[b.uav].run_epoch(
                    n, impl.table(b.uav), assign, cf, tot, deadline_s, *whole
                )

            threads = [threading.Thread(target=run, args=(b,)) for b in buses]
            t = time.perf_counter()
            for th in threads:
                th.start()
            for th in threads:
                th.join()
            walls.append(time.perf_counter() - t)
        with lock:  # state samples are no part of an epoch
            puts = [(k, d) for k, d in log if kind_of(k) in KINDS]
        at_bus = [_minus(b.traffic_by_kind, old) for b, old in zip(counted, before, strict=True)]
        return EpochCount(puts, walls, results, at_bus)
    finally:
        for b in buses:
            b.close()


def _open_team(impl: Impl, mission: str, uavs: list[str], clock: MonotonicClock) -> list[Any]:
    """A full loopback mesh of ``impl``'s buses, every member seeing every other. On a host
    shared with other loopback tests a mesh has (rarely) not formed in a minute: a second
    one is tried on fresh ports before giving up, and each failure is described."""
    failures = []
    for _ in range(2):
        endpoints = loopback_endpoints(free_ports(len(uavs)))
        buses: list[Any] = []
        try:
            for i, u in enumerate(uavs):
                buses.append(impl.open_bus(mission, u, uavs, i, endpoints, clock))
            lagging = [b for b in buses if not b.wait_for_members(uavs, 60.0)]
        except BaseException:
            for b in buses:
                b.close()
            raise
        if not lagging:
            return buses
        b = lagging[0]
        failures.append(f"{b.uav} did not see {sorted(set(uavs) - b.members())} "
                        f"({len(b.session.info.peers_zid())} Zenoh peers)")  # fmt: skip
        print(f"loopback team did not form: {failures[-1]}", file=sys.stderr)
        for b in buses:
            b.close()
    raise TimeoutError("; ".join(failures))


def _minus(
    now: dict[str, dict[str, int]], then: dict[str, dict[str, int]]
) -> dict[str, dict[str, int]]:
    return {
        kind: {k: v - then.get(kind, {}).get(k, 0) for k, v in c.items()}
        for kind, c in now.items()
    }


# -- the wire: the same publications through a relay that counts -----------------------------


class _Relay:
    """A TCP relay on loopback that counts the bytes it forwards from its client."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream = upstream_port
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.forwarded = 0
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = [self.server]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        try:
            client, _ = self.server.accept()
        except OSError:
            return
        upstream = socket.create_connection(("127.0.0.1", self.upstream))
        self._socks += [client, upstream]
        threading.Thread(target=self._pump, args=(client, upstream, True), daemon=True).start()
        threading.Thread(target=self._pump, args=(upstream, client, False), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, count: bool) -> None:
        try:
            while data := src.recv(65536):
                if count:
                    with self._lock:
                        self.forwarded += len(data)
                dst.sendall(data)
        except OSError:
            pass

    def close(self) -> None:
        for s in self._socks:
            s.close()


def wire_bytes(mission_id: str, puts: list[tuple[str, bytes]]) -> dict[str, int]:
    """Bytes on a Zenoh TCP link per kind when ``puts`` go from one peer to another, each an
    express put as :meth:`CoopBus.publish` sends it, to a peer subscribed to the mission's
    space as the bus is (``coop/<mission>/**``). Zenoh's framing included, TCP/IP headers not
    (a radio link has its own, or none). Each publication crosses a shared radio once, so
    this is the epoch's cost on the air."""
    (port,) = free_ports(1)
    confs = [peer_config([f"tcp/127.0.0.1:{port}"]), peer_config(["tcp/127.0.0.1:0"])]
    for conf in confs:  # else the sender learns the receiver's endpoint and goes round
        conf.insert_json5("scouting/gossip/enabled", "false")
    a = zenoh.open(confs[0])
    relay = _Relay(port)
    confs[1].insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{relay.port}"]')
    b = zenoh.open(confs[1])
    received: list[str] = []
    arrived = threading.Condition()

    def on_sample(sample: zenoh.Sample) -> None:
        with arrived:
            received.append(str(sample.key_expr))
            arrived.notify_all()

    def wait_for(n: int, timeout_s: float) -> bool:
        with arrived:
            return arrived.wait_for(lambda: len(received) >= n, timeout_s)

    sub = a.declare_subscriber(f"coop/{mission_id}/**", on_sample)
    block = zenoh.CongestionControl.BLOCK
    out: dict[str, int] = {}
    try:
        # until the subscription has reached the sender, its puts go nowhere: one warm-up
        # put at a time until one arrives, then one more, after which nothing is in flight
        for i in range(100):
            b.put(f"coop/{mission_id}/warm-up/{i}", b"x", express=True, congestion_control=block)
            if wait_for(1, 0.1):
                break
        else:
            raise TimeoutError("no link through the relay")
        sync = f"coop/{mission_id}/warm-up/sync"
        b.put(sync, b"x", express=True, congestion_control=block)
        with arrived:
            if not arrived.wait_for(lambda: sync in received, 10.0):
                raise TimeoutError("no link through the relay")
        for kind in KINDS:
            before = relay.forwarded
            mine = [(k, d) for k, d in puts if kind_of(k) == kind]
            start = len(received)
            for key, data in mine:
                b.put(key, data, express=True, congestion_control=block)
            if not wait_for(start + len(mine), 10.0):
                raise TimeoutError("a put was lost on loopback")
            out[kind] = relay.forwarded - before
        return out
    finally:
        sub.undeclare()
        b.close()
        a.close()
        relay.close()


# -- agreed results against the full-precision ones ------------------------------------------


def compare(epoch: RealEpoch) -> dict[str, Any]:
    """G* and TOT* from the compact (decoded) inputs against the full-precision ones,
    computed centrally (what every vehicle computes, as each decodes the same bytes)."""
    m = epoch.mission
    tc, cc = TableCodec(m), TeamMessageCodec(m)
    decoded = {u: tc.decode(tc.encode(t), u) for u, t in epoch.tables.items()}
    g_full, g_compact = epoch.assigned, compute_assignment(m, decoded).assigned
    out: dict[str, Any] = {"same_assignment": g_full == g_compact, "tot_diff_s": {},
                           "choices_differ": []}  # fmt: skip
    if g_full != g_compact:
        return out
    teams = sorted({t for u, t in g_full.items() if t is not None and epoch.messages.get(u)})
    for t in teams:
        full = epoch.team(t).tot
        compact = epoch.team(t, lambda x, t=t: cc.decode(cc.encode(x), x.uav, t)).tot
        if full is None or compact is None:
            out["tot_diff_s"][t] = 0.0 if full is compact else float("inf")
            continue
        out["tot_diff_s"][t] = compact.tot_s - full.tot_s
        for u in full.choices:
            a, b = full.choices[u], compact.choices[u]
            if (a.candidate, a.orbits) != (b.candidate, b.orbits):
                out["choices_differ"].append((t, u, abs(a.cost - b.cost) / a.cost))
    return out


# -- the report ------------------------------------------------------------------------------


def _bytes_table(label: str, counts: dict[str, EpochCount], n: int) -> Table:
    out = Table(title=f"{label}: one epoch's publications ({n} vehicles)")
    for col in ("kind", "impl", "msgs", "key B", "payload B", "wire B", "wire B / msg"):
        out.add_column(col, justify="right")
    for kind in [*KINDS, "total"]:
        for name, c in counts.items():
            kinds, wire = c.kinds(), c.wire or {}
            if kind == "total":
                msgs, keys, payload = (sum(x[i] for x in kinds.values()) for i in range(3))
                on_air = sum(wire.values())
            else:
                msgs, keys, payload = kinds.get(kind, [0, 0, 0])
                on_air = wire.get(kind, 0)
            out.add_row(kind, name, str(msgs), str(keys), str(payload), str(on_air),
                        f"{on_air / msgs:.0f}" if msgs else "-",
                        style="bold" if kind == "total" else "")  # fmt: skip
    return out


def _mission_texts(args: argparse.Namespace) -> list[tuple[str, str]]:
    texts = []
    if args.case_study:
        texts.append(("case study", CASE_STUDY.read_text()))
    for n in args.vehicles:
        targets = args.targets or max(2, round(1.5 * n))
        texts.append((f"random {n} x {targets} (seed {args.seed})",
                      random_mission_toml(seed=args.seed, uavs=n, targets=targets)))  # fmt: skip
    return texts


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="*", default=[20])
    ap.add_argument("--targets", type=int, default=30, help="targets (0: 1.5 x vehicles)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the random missions")
    ap.add_argument("--no-case-study", dest="case_study", action="store_false")
    ap.add_argument("--epochs", type=int, default=3, help="epochs negotiated (wall times)")
    ap.add_argument("--baseline", default="2d7f43b", help="git commit of the baseline")
    ap.add_argument("--check", type=int, default=0, metavar="N",
                    help="compare G* and TOT* with full precision on N more random missions")
    ap.add_argument("--skip-membership", action="store_true",
                    help="skip the lost-vehicle timings (close / kill / freeze a peer)")
    ap.add_argument("--quick", action="store_true", help="smoke run: the case study, 1 epoch")
    args = ap.parse_args(argv)
    if args.quick:
        args.vehicles, args.epochs, args.skip_membership, args.check = [], 1, True, 0
    console = Console(width=140)
    load_baseline(args.baseline, BASELINE)
    with Progress(console=console, transient=True) as progress:
        for label, text in _mission_texts(args):
            task = progress.add_task(f"{label}: planning", total=None)
            epoch = real_epoch(text)
            progress.update(task, description=f"{label}: negotiating")
            counts = {
                impl.name: count_epoch(epoch, impl, epochs=args.epochs)
                for impl in (baseline_impl(epoch), current_impl(epoch))
            }
            progress.update(task, description=f"{label}: the wire")
            for c in counts.values():
                c.wire = wire_bytes(epoch.mission.name, c.puts)
            progress.remove_task(task)
            n = len(epoch.tables)
            console.print(_bytes_table(label, counts, n))
            for name, c in counts.items():
                wire = sum((c.wire or {}).values())
                at_bus = sum(len(k.encode()) + len(d) for k, d in c.puts)
                digests = {r.assignment_phase.digest for r in c.results.values()}
                tots = {
                    r.target: round(r.tot.tot_s, 6)
                    for r in c.results.values()
                    if r.tot is not None
                }
                console.print(
                    f"  {name}: {wire} B on the wire per epoch ({at_bus} B of keys and "
                    f"payloads at the buses), {wire / n:.0f} B per vehicle, "
                    f"{8 * wire / RADIO_BPS:.2f} s of a {RADIO_BPS // 1000} kbit/s radio; "
                    f"all agreed: {all(r.agreed for r in c.results.values())}, one G*: "
                    f"{len(digests) == 1}; wall median {1e3 * statistics.median(c.walls_s):.0f}"
                    f" ms; TOT* {dict(sorted(tots.items()))}",
                    soft_wrap=True,
                )
            now = counts["now"].results
            same_g = all(r.assignment == epoch.assigned for r in now.values())
            cmp = compare(epoch)
            worst = max((abs(x) for x in cmp["tot_diff_s"].values()), default=0.0)
            console.print(
                f"  now vs full precision: G* {'identical' if same_g else 'DIFFERS'}; TOT* "
                f"differs by at most {1e3 * worst:.3f} ms; member choices differing "
                f"(target, uav, relative cost difference): {cmp['choices_differ']}",
                soft_wrap=True,
            )
        if args.check:
            _check(console, progress, args)
    if not args.skip_membership:
        lost = Table(title="a lost vehicle leaves the team (liveliness token gone), lease 2 s")
        lost.add_column("how")
        lost.add_column("seconds", justify="right")
        for how in ("close", "kill", "freeze"):
            lost.add_row(how, f"{membership_loss_s(how):.3f}")
        console.print(lost)


def _check(console: Console, progress: Progress, args: argparse.Namespace) -> None:
    n_uav = args.vehicles[0] if args.vehicles else 20
    n_tgt = args.targets or max(2, round(1.5 * n_uav))
    task = progress.add_task(f"check {n_uav} x {n_tgt}", total=args.check)
    same, teams, worst, choices = 0, 0, 0.0, []
    for seed in range(100, 100 + args.check):
        cmp = compare(real_epoch(random_mission_toml(seed=seed, uavs=n_uav, targets=n_tgt)))
        same += cmp["same_assignment"]
        teams += len(cmp["tot_diff_s"])
        worst = max([worst, *(abs(x) for x in cmp["tot_diff_s"].values())])
        choices += [(seed, *c) for c in cmp["choices_differ"]]
        progress.advance(task)
    progress.remove_task(task)
    console.print(
        f"check, {args.check} random {n_uav} x {n_tgt} missions (seeds 100..): G* identical "
        f"in {same}; over {teams} teams TOT* differs by at most {1e3 * worst:.3f} ms; member "
        f"choices differing (seed, target, uav, relative cost difference): {choices}",
        soft_wrap=True,
    )


# -- lost vehicles ---------------------------------------------------------------------------

_PEER = """
import sys
from companion.comms import MonotonicClock
from companion.comms.local import open_loopback_bus
bus = open_loopback_bus("bench", "uav01", ["uav00", "uav01"], 1, sys.argv[1].split(","),
                        MonotonicClock())
print("ready", flush=True)
sys.stdin.read()
bus.close()
"""


def membership_loss_s(how: str) -> float:
    """Seconds from losing a peer (``close``, ``kill``, ``freeze``) to its token vanishing."""
    endpoints = loopback_endpoints(free_ports(2))
    clock = MonotonicClock()
    uavs = ["uav00", "uav01"]
    bus = open_loopback_bus("bench", "uav00", uavs, 0, endpoints, clock)
    proc = None
    try:
        if how == "close":
            other = open_loopback_bus("bench", "uav01", uavs, 1, endpoints, clock)
        else:
            proc = subprocess.Popen([sys.executable, "-c", _PEER, ",".join(endpoints)],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        if not bus.wait_for_members(uavs, 10.0):
            raise RuntimeError("peer never joined")
        t = clock.now()
        if how == "close":
            other.close()
        elif how == "kill":
            assert proc is not None
            proc.kill()
        else:
            assert proc is not None
            os.kill(proc.pid, signal.SIGSTOP)
        if not bus.wait(lambda: "uav01" not in bus.members(), t + 30.0):
            raise RuntimeError("peer never left")
        return clock.now() - t
    finally:
        bus.close()
        if proc is not None:
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
            proc.wait(10)
            for stream in (proc.stdin, proc.stdout):
                if stream is not None:
                    stream.close()


if __name__ == "__main__":
    main()
