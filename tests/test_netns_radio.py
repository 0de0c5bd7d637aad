"""The simulated radio between separate hosts: addresses, a cut, delay and loss (real TCP)."""

from __future__ import annotations

import subprocess
from typing import Any

import pytest

from tests.netns import (
    drops_fit_loss,
    make_topology,  # noqa: F401 -- a fixture
    needs_netns,
    python_in,
)

pytestmark = [needs_netns]

_SERVER = """
import socket, sys
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(("0.0.0.0", 9000)); s.listen(); print("up", flush=True)
c, _ = s.accept(); n = 0
while (d := c.recv(65536)):
    n += len(d)
c.sendall(b"%d" % n); c.close()
"""
# a client that, like Zenoh's, connects again when the neighbour's address could not be
# resolved: across a lossy radio its three ARP requests all go unanswered now and then
# (EHOSTUNREACH: the failure of one CI run in five of stop 28, and likely of another)
_CLIENT = """
import errno, socket, sys, time
t = time.monotonic(); deadline = t + float(sys.argv[3])
while True:
    try:
        s = socket.create_connection((sys.argv[1], 9000), timeout=deadline - time.monotonic())
        break
    except OSError as exc:
        if exc.errno != errno.EHOSTUNREACH or time.monotonic() > deadline:
            raise
        print("no route to host: connecting again", file=sys.stderr, flush=True)
rtt = time.monotonic() - t
s.sendall(b"x" * int(sys.argv[2])); s.shutdown(socket.SHUT_WR)
print(rtt, s.recv(64).decode(), time.monotonic() - t)
"""


def _transfer(topo: Any, server_ns: str, client_ns: str, ip: str, nbytes: int,
              timeout_s: float = 5.0) -> tuple[float, int, float] | None:
    """(connect time, bytes the server got, total time) from a client to a server, or None."""
    server = subprocess.Popen(python_in(server_ns, "-c", _SERVER), stdout=subprocess.PIPE,
                              text=True)
    try:
        assert server.stdout is not None and server.stdout.readline().strip() == "up"
        client = subprocess.run(python_in(client_ns, "-c", _CLIENT, ip, str(nbytes),
                                          str(timeout_s)),
                                capture_output=True, text=True, timeout=60)
    finally:
        server.kill()
        server.wait()
        assert server.stdout is not None
        server.stdout.close()
    if client.returncode != 0:
        print(f"client in {client_ns} to {ip}: exit {client.returncode}: {client.stderr[-600:]}")
        return None
    rtt, got, total = client.stdout.split()
    return float(rtt), int(got), float(total)


def test_each_host_reaches_the_ground_station_and_the_others_at_its_own_address(
    make_topology: Any,  # noqa: F811
) -> None:
    topo = make_topology(["uav1", "uav2"])
    assert topo.address("uav1") != topo.address("uav2")
    assert _transfer(topo, topo.ground, topo.namespace("uav1"), topo.router_ip, 200_000) is not None
    done = _transfer(topo, topo.namespace("uav2"), topo.namespace("uav1"), topo.address("uav2"),
                     1000)
    assert done is not None and done[1] == 1000


def test_a_cut_link_carries_nothing_until_it_is_restored(make_topology: Any) -> None:  # noqa: F811
    topo = make_topology(["uav1"])
    topo.cut("uav1")
    assert _transfer(topo, topo.ground, topo.namespace("uav1"), topo.router_ip, 10,
                     timeout_s=2.0) is None
    topo.restore("uav1")
    assert _transfer(topo, topo.ground, topo.namespace("uav1"), topo.router_ip, 10) is not None


_UDP_SINK = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("0.0.0.0", 9001))
FORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux; Python 3.12 names it
s.setsockopt(socket.SOL_SOCKET, FORCE, 4 << 20)  # a busy host drops none here
print("up", flush=True); s.settimeout(30.0); delays = []
try:
    while True:  # until the link has been quiet for argv[1] s after the first datagram
        d = s.recv(64)
        delays.append(time.monotonic() - float(d.split()[1])); s.settimeout(float(sys.argv[1]))
except TimeoutError:
    pass
print(len(delays), min(delays, default=-1.0), flush=True)
"""
_UDP_SOURCE = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for i in range(int(sys.argv[2])):
    s.sendto(b"%d %r" % (i, time.monotonic()), (sys.argv[1], 9001)); time.sleep(0.002)
"""


def _datagrams(server_ns: str, client_ns: str, ip: str, n: int) -> tuple[int, float]:
    """(datagrams received, least one-way time) of ``n`` sent 2 ms apart (one clock: the
    namespaces share this host's monotonic clock)."""
    sink = subprocess.Popen(python_in(server_ns, "-c", _UDP_SINK, "3.0"), stdout=subprocess.PIPE,
                            text=True)
    try:
        assert sink.stdout is not None and sink.stdout.readline().strip() == "up"
        subprocess.run(python_in(client_ns, "-c", _UDP_SOURCE, ip, str(n)), check=True,
                       timeout=60)
        out, _ = sink.communicate(timeout=60)
    finally:
        sink.kill()
        sink.wait()
    got, least = out.split()
    return int(got), float(least)


def test_an_impaired_link_delays_each_way_and_drops_its_share_of_frames(
    make_topology: Any,  # noqa: F811
) -> None:
    topo = make_topology(["uav1"])
    topo.impair("uav1", delay_s=0.2, loss=0.05, seed=1)
    n = 1000
    try:
        # TCP crosses (and resolves the neighbours first): every lost segment retransmitted.
        # 30 kB, not more: at 400 ms RTT and 5 % loss a transfer's time has a long tail of
        # backed-off retransmission timeouts, which a busy host lengthens
        done = _transfer(topo, topo.ground, topo.namespace("uav1"), topo.router_ip, 30_000,
                         timeout_s=45.0)
        got, least_s = _datagrams(topo.ground, topo.namespace("uav1"), topo.router_ip, n)
    finally:
        counts = topo.clear("uav1")
    assert done is not None, counts  # (no counts: the relay itself failed)
    connect_s, tcp_got, _ = done
    assert tcp_got == 30_000
    assert connect_s >= 0.4  # SYN and SYN-ACK: 200 ms each way
    assert least_s >= 0.2  # no datagram came sooner than the link's delay
    assert drops_fit_loss(n - got, n, 0.05), (got, counts)  # its share lost, one way
    sent = counts["frames_a1_to_b1"] + counts["frames_b1_to_a1"]
    dropped = counts.get("dropped_a1_to_b1", 0) + counts.get("dropped_b1_to_a1", 0)
    assert sent > n and drops_fit_loss(dropped, sent + dropped, 0.05), counts
    # the link is whole again
    assert _transfer(topo, topo.ground, topo.namespace("uav1"), topo.router_ip, 10) is not None


@pytest.mark.parametrize("prefix", ["", "a" * 25, "bad/name"])
def test_a_topology_refuses_a_prefix_ip_could_not_use(prefix: str) -> None:
    from companion.run.netns import Topology

    with pytest.raises(ValueError, match="prefix"):
        Topology.create(prefix, ["uav1"])
