"""Membership by liveliness tokens: how fast a lost vehicle leaves the team (real peers).

Three ways to lose a vehicle: its bus closes (token withdrawn), its process is killed (the
kernel closes its sockets), its process freezes (nothing closes: only the link lease, 2 s by
default, notices). The issue's target is "out of the plan within 3 s".
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from companion.comms import CoopBus, MembershipChange, MonotonicClock
from companion.comms.config import CLIENT_CONNECT_TIMEOUT_S, zenoh_config
from companion.comms.local import free_ports, loopback_endpoints, open_loopback_bus

MISSION = "m1"
UAVS = ["u0", "u1"]
CLOCK = MonotonicClock()
LOST_WITHIN_S = 3.0

PEER = textwrap.dedent(
    """
    import sys
    from companion.comms import MonotonicClock
    from companion.comms.local import open_loopback_bus
    endpoints = sys.argv[1].split(",")
    bus = open_loopback_bus("m1", "u1", ["u0", "u1"], 1, endpoints, MonotonicClock())
    print("ready", flush=True)
    sys.stdin.read()  # until the test closes our stdin (or kills us)
    bus.close()
    """
)


@pytest.fixture
def endpoints() -> list[str]:
    return loopback_endpoints(free_ports(2))


@pytest.fixture
def watcher(endpoints: list[str]) -> Iterator[CoopBus]:
    bus = open_loopback_bus(MISSION, "u0", UAVS, 0, endpoints, CLOCK)
    yield bus
    bus.close()


@pytest.fixture
def peer_process(endpoints: list[str]) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen(
        [sys.executable, "-c", PEER, ",".join(endpoints)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    yield proc
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
    proc.wait(10)
    for stream in (proc.stdin, proc.stdout):
        if stream is not None:
            stream.close()


def _lost_after(bus: CoopBus, t_lost: float) -> float:
    assert bus.wait(lambda: "u1" not in bus.members(), t_lost + 10.0), "u1 never left"
    return CLOCK.now() - t_lost


def test_a_closed_bus_leaves_the_team_at_once_and_callbacks_see_it(watcher, endpoints):
    changes: list[MembershipChange] = []
    watcher.on_membership(changes.append)
    other = open_loopback_bus(MISSION, "u1", UAVS, 1, endpoints, CLOCK)
    assert watcher.wait_for_members(UAVS, 10.0)
    t = CLOCK.now()
    other.close()
    assert _lost_after(watcher, t) < 1.0
    assert [(c.uav, c.joined) for c in changes] == [("u1", True), ("u1", False)]
    assert changes[-1].members == frozenset({"u0"})


def test_a_killed_vehicle_process_is_out_within_3_s(watcher, peer_process):
    assert peer_process.stdout is not None and peer_process.stdout.readline().strip() == "ready"
    assert watcher.wait_for_members(UAVS, 10.0)
    t = CLOCK.now()
    peer_process.kill()
    assert _lost_after(watcher, t) < LOST_WITHIN_S


def test_a_frozen_vehicle_process_is_out_within_3_s_by_the_link_lease(watcher, peer_process):
    assert peer_process.stdout is not None and peer_process.stdout.readline().strip() == "ready"
    assert watcher.wait_for_members(UAVS, 10.0)
    t = CLOCK.now()
    os.kill(peer_process.pid, signal.SIGSTOP)  # no FIN, no keep-alive: a dead radio link
    lost_s = _lost_after(watcher, t)
    assert 1.0 < lost_s < LOST_WITHIN_S  # it was the lease (2 s), not a closed socket


def test_a_vehicle_frozen_during_negotiation_is_left_out_once_its_lease_expires(
    watcher, peer_process
):
    import msgspec

    from companion.comms import Negotiator

    class Row(msgspec.Struct, frozen=True):
        cost: float

    assert peer_process.stdout is not None and peer_process.stdout.readline().strip() == "ready"
    assert watcher.wait_for_members(UAVS, 10.0)
    os.kill(peer_process.pid, signal.SIGSTOP)  # u1 is in the roster but will never answer
    t = CLOCK.now()
    result = Negotiator(watcher, Row, Row).run_epoch(
        0, Row(1.0), lambda tables: dict.fromkeys(tables, "T1"), lambda a, tb: Row(2.0),
        lambda target, cfs: {"tot_s": 1.0}, deadline_s=20.0,
    )
    took = CLOCK.now() - t
    assert result.agreed and result.assignment == {"u0": "T1"} and result.left_out == ()
    assert took < LOST_WITHIN_S  # out of the plan by the lease, far before the 20 s deadline


def test_a_wait_on_the_hosts_clock_runs_its_predicate_when_a_message_comes_not_on_a_poll(
    watcher, endpoints
):
    """Between arrivals a waiting negotiator sleeps to its deadline (one predicate run at
    the start and one at the deadline, where polling every 20 ms ran it about 30 times in
    0.6 s), and a message wakes it at once."""
    runs = []

    def nothing_yet() -> bool:
        runs.append(CLOCK.now())
        return False

    t0 = CLOCK.now()
    assert not watcher.wait(nothing_yet, t0 + 0.6)
    assert CLOCK.now() - t0 >= 0.6
    assert len(runs) <= 3, len(runs)
    other = open_loopback_bus(MISSION, "u1", UAVS, 1, endpoints, CLOCK)
    try:
        assert watcher.wait_for_members(UAVS, 10.0)
        t_sent = CLOCK.now()
        other.publish_state(phase="flying", visited={})
        assert watcher.wait(lambda: "u1" in watcher.states(), t_sent + 10.0)
        assert CLOCK.now() - t_sent < 1.0
    finally:
        other.close()


# -- a client that starts before its router ------------------------------------------------------
def _router(port: int) -> zenoh.Session:
    conf = zenoh.Config()
    for key, value in (("mode", '"router"'), ("scouting/multicast/enabled", "false"),
                       ("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')):
        conf.insert_json5(key, value)
    return zenoh.open(conf)


def test_a_client_waits_for_a_router_that_comes_up_after_it() -> None:
    # a companion booted before the ground station (or whose first ARP request a lossy radio
    # lost): Zenoh's own client default gives up at the first failed connect
    port = free_ports(1)[0]
    args = argparse.Namespace(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{port}"])
    later: list[zenoh.Session] = []
    starter = threading.Timer(1.5, lambda: later.append(_router(port)))
    starter.start()
    t0 = time.monotonic()
    client = zenoh.open(zenoh_config(args))
    try:
        waited = time.monotonic() - t0
        starter.join()
        got: list[bytes] = []
        sub = later[0].declare_subscriber("coop/m1/alive/**", lambda s: got.append(
            s.payload.to_bytes()))
        deadline = time.monotonic() + 5.0
        while not got and time.monotonic() < deadline:  # it reaches the router, too
            client.put("coop/m1/alive/u0", b"here")
            time.sleep(0.05)
        sub.undeclare()
        assert 1.4 < waited < CLIENT_CONNECT_TIMEOUT_S and got == [b"here"] * len(got) != []
    finally:
        client.close()
        for s in later:
            s.close()


def test_a_client_whose_router_never_comes_gives_up_at_its_timeout() -> None:
    port = free_ports(1)[0]
    args = argparse.Namespace(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{port}"],
                              zenoh_set=["connect/timeout_ms=1500"])  # the user's own wait
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(args))
    assert 1.4 < time.monotonic() - t0 < 10.0
