"""A whole team on one machine: loopback buses in a full mesh (tests, benchmarks, demos).

Contract
--------
:func:`free_ports` asks the kernel for unused TCP ports on 127.0.0.1; :func:`open_loopback_team`
opens one :class:`~companion.comms.bus.CoopBus` per vehicle id in one process, each peer
listening on its own ``tcp/127.0.0.1:<port>`` and connecting to every other one (multicast
scouting off), and waits until every bus sees every token. Nothing leaves 127.0.0.0/8.
"""

from __future__ import annotations

import socket
from collections.abc import Sequence

from companion.comms.bus import Clock, CoopBus
from companion.comms.config import DEFAULT_LEASE_MS, peer_config

__all__ = ["free_ports", "loopback_endpoints", "open_loopback_bus", "open_loopback_team"]


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports free on 127.0.0.1 right now."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def loopback_endpoints(ports: Sequence[int]) -> list[str]:
    """``tcp/127.0.0.1:<port>`` for each port."""
    return [f"tcp/127.0.0.1:{p}" for p in ports]


def open_loopback_bus(
    mission: str,
    uav: str,
    uavs: Sequence[str],
    index: int,
    endpoints: Sequence[str],
    clock: Clock,
    *,
    lease_ms: int = DEFAULT_LEASE_MS,
) -> CoopBus:
    """The bus of ``uav``: listens on ``endpoints[index]``, connects to the others."""
    others = [e for i, e in enumerate(endpoints) if i != index]
    conf = peer_config([endpoints[index]], others, lease_ms=lease_ms)
    return CoopBus.open(conf, mission, uav, uavs, clock)


def open_loopback_team(
    mission: str,
    uavs: Sequence[str],
    clock: Clock,
    *,
    lease_ms: int = DEFAULT_LEASE_MS,
    join_timeout_s: float = 10.0,
) -> list[CoopBus]:
    """One bus per vehicle of ``uavs``, fully meshed; raises ``TimeoutError`` if none forms."""
    endpoints = loopback_endpoints(free_ports(len(uavs)))
    buses: list[CoopBus] = []
    try:
        for i, u in enumerate(uavs):
            buses.append(
                open_loopback_bus(mission, u, uavs, i, endpoints, clock, lease_ms=lease_ms)
            )
        for bus in buses:
            if not bus.wait_for_members(uavs, join_timeout_s):
                missing = sorted(set(uavs) - bus.members())
                raise TimeoutError(f"{bus.uav} does not see {missing}")
        return buses
    except BaseException:
        for bus in buses:
            bus.close()
        raise
