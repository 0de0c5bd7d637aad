"""Separate hosts on one machine: network namespaces joined through a simulated radio.

Contract
--------
:class:`Topology` builds (:meth:`Topology.create`) and removes (:meth:`Topology.destroy`)
one network namespace per vehicle, a ground-station namespace (the Zenoh router, the pop-up
sensor) and an *air* namespace that stands for the radio between them::

    <prefix>-<uav>            <prefix>-air                       <prefix>-gs
    eth0 10.77.0.(10+k) --- a<k> [bridge l<k>] b<k> --- g<k> [bridge br0 10.77.0.1]

Vehicle ``k`` (1-based, the mission's order) has its own address ``10.77.0.(10+k)/24``; the
ground station is ``10.77.0.1`` (:attr:`Topology.router_ip`), one address on one broadcast
domain, as on a radio network. Every namespace has its own loopback (up), where a vehicle's
companion reaches its autopilot (the bundled SITL opens vehicle ``k``'s MAVLink socket in that
namespace: ``companion sitl --netns``), so a radio fault never touches MAVLink. No interface
is created outside the topology's namespaces (``ip link add ... netns``), nothing is routed
anywhere else, and namespaces of one topology share nothing with another's.

Faults (all reversible, all with ``ip``):

- :meth:`Topology.cut` / :meth:`Topology.restore`: ``ip link set a<k> down`` / ``up`` in the
  air (the vehicle's radio goes silent: its ``eth0`` loses carrier, the router hears nothing);
- :meth:`Topology.impair` / :meth:`Topology.clear`: the link bridge ``l<k>`` is taken apart
  and a relay (:mod:`companion.run.radio`) forwards the frames between ``a<k>`` and ``b<k>``
  with a one-way delay and a loss rate in each direction (this kernel has no ``sch_netem``);
  TCP then sees real lost segments and retransmits them.

:func:`exec_argv` prefixes a command to run it in a namespace (``ip netns exec``, which
``exec`` s the command: the process id is the command's). :func:`namespaces_available` says
why namespaces cannot be made here (not root, no ``ip``), or None.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "NETNS_DIR",
    "SUBNET_PREFIX",
    "Topology",
    "TopologyError",
    "exec_argv",
    "namespaces_available",
]

NETNS_DIR = Path("/var/run/netns")
SUBNET_PREFIX = "10.77.0"
_IP_TIMEOUT_S = 10.0


class TopologyError(RuntimeError):
    """An ``ip`` command failed (its command line and stderr are in the message)."""


def namespaces_available() -> str | None:
    """Why network namespaces cannot be created here (None: they can)."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if hasattr(os, "geteuid") and os.geteuid() != 0:
        return "not root (creating network namespaces needs CAP_SYS_ADMIN)"
    return None


def exec_argv(namespace: str, argv: Sequence[str]) -> list[str]:
    """``argv`` run inside ``namespace``."""
    return ["ip", "netns", "exec", namespace, *argv]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        ["ip", *args], capture_output=True, text=True, timeout=_IP_TIMEOUT_S, check=False
    )
    if check and proc.returncode != 0:
        raise TopologyError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc


@dataclass
class Topology:
    """Namespaces of one team (module docstring); ``uavs`` in the mission's order."""

    prefix: str
    uavs: tuple[str, ...]
    created: list[str] = field(default_factory=list)  # namespaces made, for destroy
    relays: dict[str, subprocess.Popen[str]] = field(default_factory=dict)

    router_ip = f"{SUBNET_PREFIX}.1"

    # -- names ---------------------------------------------------------------------------
    @property
    def ground(self) -> str:
        """The ground station's namespace (router, sensor)."""
        return f"{self.prefix}-gs"

    @property
    def air(self) -> str:
        """The radio's namespace (link bridges, relays; no address)."""
        return f"{self.prefix}-air"

    def namespace(self, uav: str) -> str:
        """Vehicle ``uav``'s namespace."""
        self._index(uav)
        return f"{self.prefix}-{uav}"

    def address(self, uav: str) -> str:
        """Vehicle ``uav``'s address on the radio network."""
        return f"{SUBNET_PREFIX}.{10 + self._index(uav)}"

    def _index(self, uav: str) -> int:
        try:
            return self.uavs.index(uav) + 1
        except ValueError:
            raise KeyError(f"{uav!r} is not a host of the topology ({list(self.uavs)})") from None

    # -- life cycle ----------------------------------------------------------------------
    @classmethod
    def create(cls, prefix: str, uavs: Sequence[str]) -> Topology:
        """Build the namespaces and links (removing what was made if a step fails)."""
        if not prefix or len(prefix) > 24 or not prefix.replace("-", "").isalnum():
            raise ValueError(f"namespace prefix {prefix!r}: 1-24 letters, digits or -")
        if len(uavs) > 200:
            raise ValueError(f"{len(uavs)} hosts: at most 200 on one /24")
        topo = cls(prefix, tuple(uavs))
        try:
            topo._build()
        except BaseException:
            topo.destroy()
            raise
        return topo

    def _add_namespace(self, name: str) -> None:
        if (NETNS_DIR / name).exists():
            raise TopologyError(f"network namespace {name} already exists (another run?)")
        _ip("netns", "add", name)
        self.created.append(name)
        _ip("-n", name, "link", "set", "lo", "up")

    def _build(self) -> None:
        gs, air = self.ground, self.air
        self._add_namespace(gs)
        self._add_namespace(air)
        _ip("-n", gs, "link", "add", "br0", "type", "bridge")
        _ip("-n", gs, "addr", "add", f"{self.router_ip}/24", "dev", "br0")
        # one segment per TCP frame: the relay forwards frames of at most the link's MTU
        _ip("-n", gs, "link", "set", "br0", "gso_max_segs", "1", "up")
        for k, uav in enumerate(self.uavs, start=1):
            ns = self.namespace(uav)
            self._add_namespace(ns)
            _ip("-n", air, "link", "add", f"a{k}", "type", "veth", "peer", "name", "eth0",
                "netns", ns)
            _ip("-n", air, "link", "add", f"b{k}", "type", "veth", "peer", "name", f"g{k}",
                "netns", gs)
            _ip("-n", air, "link", "add", f"l{k}", "type", "bridge")
            for dev in (f"a{k}", f"b{k}"):
                _ip("-n", air, "link", "set", dev, "master", f"l{k}")
                _ip("-n", air, "link", "set", dev, "up")
            _ip("-n", air, "link", "set", f"l{k}", "up")
            _ip("-n", gs, "link", "set", f"g{k}", "master", "br0", "gso_max_segs", "1", "up")
            _ip("-n", ns, "addr", "add", f"{self.address(uav)}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "gso_max_segs", "1", "up")

    def destroy(self) -> None:
        """Stop the relays, delete every namespace made (their interfaces go with them)."""
        for uav in list(self.relays):
            self.clear(uav)
        for name in reversed(self.created):
            _ip("netns", "del", name, check=False)
        self.created.clear()

    def __enter__(self) -> Topology:
        return self

    def __exit__(self, *exc: object) -> None:
        self.destroy()

    # -- faults --------------------------------------------------------------------------
    def cut(self, uav: str) -> None:
        """Silence ``uav``'s radio (both directions) until :meth:`restore`."""
        _ip("-n", self.air, "link", "set", f"a{self._index(uav)}", "down")

    def restore(self, uav: str) -> None:
        """Undo :meth:`cut`."""
        _ip("-n", self.air, "link", "set", f"a{self._index(uav)}", "up")

    def impair(
        self, uav: str, *, delay_s: float, loss: float, seed: int = 0, timeout_s: float = 10.0
    ) -> None:
        """Relay ``uav``'s frames with ``delay_s`` one way and ``loss`` (0-1) dropped, each
        direction (:mod:`companion.run.radio`), until :meth:`clear`."""
        if uav in self.relays:
            raise TopologyError(f"{uav}'s link is already impaired")
        k = self._index(uav)
        for dev in (f"a{k}", f"b{k}"):
            _ip("-n", self.air, "link", "set", dev, "nomaster")
        argv = exec_argv(self.air, [
            sys.executable, "-m", "companion.run.radio", f"a{k}", f"b{k}",
            "--delay-s", repr(delay_s), "--loss", repr(loss), "--seed", str(seed),
        ])
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.relays[uav] = proc
        assert proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        line = proc.stdout.readline()  # "relaying ..." once both sockets are bound
        if not line.startswith("relaying") or time.monotonic() > deadline:
            self.clear(uav)
            raise TopologyError(f"radio relay for {uav} did not start: {line!r}")

    def clear(self, uav: str) -> dict[str, int]:
        """Stop ``uav``'s relay, put its link bridge back; the relay's frame counts."""
        proc = self.relays.pop(uav)
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        k = self._index(uav)
        if (NETNS_DIR / self.air).exists():  # the run may have ended and removed it
            for dev in (f"a{k}", f"b{k}"):
                _ip("-n", self.air, "link", "set", dev, "master", f"l{k}", check=False)
        return _counts(out)


def _counts(out: str) -> dict[str, int]:
    import json

    for line in reversed(out.splitlines()):
        if line.startswith("radio stats "):
            doc = json.loads(line[len("radio stats ") :])
            return {str(k): int(v) for k, v in doc.items()}
    return {}
