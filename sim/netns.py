"""Sockets opened in another network namespace (the SITL's vehicles on separate hosts).

:func:`in_netns` switches the calling thread into the named namespace
(``/var/run/netns/NAME``, as ``ip netns add`` makes it) and back: a socket created inside
stays in that namespace for good, so one SITL process can serve vehicle ``i`` on the
loopback of vehicle ``i``'s namespace, where that vehicle's companion runs, while the
simulation itself stays one process on one clock. Needs CAP_SYS_ADMIN (root).
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["NetnsError", "in_netns"]

_CLONE_NEWNET = 0x40000000


class NetnsError(OSError):
    """The namespace does not exist or could not be entered."""


def _setns(fd: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)  # os.setns is Python 3.12+
    if libc.setns(fd, _CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise NetnsError(err, f"setns: {os.strerror(err)}")


@contextmanager
def in_netns(name: str | None) -> Iterator[None]:
    """Run the block with this thread in network namespace ``name`` (None: stay)."""
    if name is None:
        yield
        return
    try:
        target = os.open(f"/var/run/netns/{name}", os.O_RDONLY)
    except OSError as exc:
        raise NetnsError(exc.errno, f"network namespace {name}: {exc.strerror}") from None
    home = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        _setns(target)
        try:
            yield
        finally:
            _setns(home)
    finally:
        os.close(target)
        os.close(home)
