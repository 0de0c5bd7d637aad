"""Byte transports for the link: any endpoint pymavlink's ``mavlink_connection`` accepts.

Contract
--------
:func:`open_transport` takes a pymavlink connection string -- ``udpin:HOST:PORT`` (listen,
answer whoever sent), ``udpout:HOST:PORT`` (send there, read the replies), ``udp:``,
``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, or a serial device (``/dev/ttyUSB0`` with ``baud``, or
``/dev/ttyUSB0,57600``) -- and returns a :class:`Transport`: raw bytes in and out and a file
descriptor to wait on.

Only the *sockets* of pymavlink's ``mavutil`` are used. Framing, parsing, dialect and
signing are done by the link with an explicit MAVLink 2 ``ardupilotmega`` codec, never with
``mavutil``'s process-wide dialect chosen through ``os.environ``. ``mavutil`` is imported
only when a transport is opened (its import sets ``MAVLINK_DIALECT`` in the environment).
"""

from __future__ import annotations

import contextlib
from typing import Any, Protocol

__all__ = ["MavutilTransport", "Transport", "open_transport"]


class Transport(Protocol):
    """Raw MAVLink bytes in and out."""

    #: True when each :meth:`recv` returns whole datagrams (UDP): a partial packet left at
    #: the end of one is garbage, not the start of the next read.
    datagram: bool

    def fileno(self) -> int | None:
        """A descriptor that becomes readable when bytes arrive (None: poll)."""
        ...

    def recv(self) -> bytes:
        """Bytes available now (one datagram for UDP), ``b""`` when none."""
        ...

    def write(self, data: bytes) -> None:
        """Send bytes (errors are swallowed: the link's watchdog notices silence)."""
        ...

    def close(self) -> None:
        """Release the endpoint."""
        ...


class MavutilTransport:
    """A :class:`Transport` over one of ``mavutil``'s connection objects."""

    def __init__(self, conn: Any, *, datagram: bool) -> None:
        self._conn = conn
        self.datagram = datagram

    def fileno(self) -> int | None:
        port = getattr(self._conn, "port", None)
        if port is not None and hasattr(port, "fileno"):
            try:
                return int(port.fileno())
            except (OSError, ValueError, TypeError):
                return None
        fd = getattr(self._conn, "fd", None)
        return int(fd) if fd is not None else None

    def recv(self) -> bytes:
        data = self._conn.recv(4096)
        if not data:
            return b""
        return bytes(data) if not isinstance(data, str) else data.encode("latin-1")

    def write(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            self._conn.write(data)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._conn.close()


def open_transport(url: str, *, baud: int = 115200, sysid: int = 255,
                   component: int = 191) -> Transport:
    """Open the endpoint ``url`` (see the module docstring) as a byte transport.

    Raises
    ------
    OSError
        When the endpoint cannot be opened (port in use, connection refused, no device).
    """
    from pymavlink import mavutil  # deferred: its import mutates os.environ

    conn = mavutil.mavlink_connection(
        url,
        baud=baud,
        source_system=sysid,
        source_component=component,
        autoreconnect=True,
        retries=1,
        reconnect_delay=0.5,
    )
    return MavutilTransport(conn, datagram=isinstance(conn, mavutil.mavudp))
