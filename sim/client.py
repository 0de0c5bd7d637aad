"""A minimal MAVLink 2 client for tests and benchmarks of the SITL (not the companion's link).

Talks to one SITL endpoint over UDP (the "udpout" way) or TCP with pymavlink's generated
dialect, without ``mavutil``'s global state.  Waiting is always "until a condition or a
deadline", never a bare sleep.
"""

from __future__ import annotations

__all__ = ["MavClient"]

import math
import socket
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class MavClient:
    """Blocking MAVLink client.

    Parameters
    ----------
    host, port : str, int
        The SITL endpoint.
    tcp : bool
        Connect with TCP instead of UDP.
    sysid, compid : int
        Our identity (default 255/190, a GCS).
    """

    def __init__(
        self, host: str, port: int, *, tcp: bool = False, sysid: int = 255, compid: int = 190
    ):
        kind = socket.SOCK_STREAM if tcp else socket.SOCK_DGRAM
        self.sock = socket.socket(socket.AF_INET, kind)
        self.sock.connect((host, port))
        self.sock.settimeout(0.05)
        self.tcp = tcp
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self._pending: list[Any] = []
        self.received = 0

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send(self, msg: Any) -> None:
        """Pack and send one message."""
        self.send_raw(msg.pack(self.mav))

    def send_raw(self, data: bytes) -> None:
        """Send raw bytes (garbage tests)."""
        self.sock.send(data)

    def heartbeat(self) -> None:
        """Send a GCS heartbeat (makes the UDP server reply to us)."""
        self.send(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
            )
        )

    def _read(self) -> None:
        try:
            data = self.sock.recv(65535)
        except (TimeoutError, BlockingIOError):
            return
        except ConnectionRefusedError:
            return
        msgs = self.mav.parse_buffer(data) or []
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                self._pending.append(m)
                self.received += 1

    def recv(self, timeout_s: float = 1.0) -> Any | None:
        """Next message, or None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not self._pending:
            if time.monotonic() > deadline:
                return None
            self._read()
        return self._pending.pop(0)

    def wait(
        self,
        msg_type: str | None = None,
        cond: Callable[[Any], bool] | None = None,
        timeout_s: float = 5.0,
        *,
        heartbeat_every_s: float = 1.0,
    ) -> Any:
        """Wait for a message of ``msg_type`` satisfying ``cond``; raise TimeoutError.

        Sends our heartbeat every ``heartbeat_every_s`` while waiting so the server keeps
        us as a peer.
        """
        deadline = time.monotonic() + timeout_s
        next_hb = 0.0
        while True:
            now = time.monotonic()
            if now > deadline:
                raise TimeoutError(f"no {msg_type or 'message'} matching within {timeout_s} s")
            if now >= next_hb:
                self.heartbeat()
                next_hb = now + heartbeat_every_s
            m = self.recv(min(0.1, max(0.0, deadline - now)))
            if m is None:
                continue
            if msg_type is not None and m.get_type() != msg_type:
                continue
            if cond is None or cond(m):
                return m

    def command_long(self, target: int, command: int, *params: float) -> None:
        """Send COMMAND_LONG with up to 7 params (rest zero)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target, 1, command, 0, *p))

    def command_int(
        self,
        target: int,
        command: int,
        frame: int,
        params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
    ) -> None:
        """Send COMMAND_INT."""
        self.send(self.mav.command_int_encode(target, 1, frame, command, 0, 0, *params, x, y, z))

    def ack(self, command: int, timeout_s: float = 5.0) -> int:
        """Wait for the COMMAND_ACK of ``command``; returns its result."""
        m = self.wait("COMMAND_ACK", lambda a: a.command == command, timeout_s)
        return int(m.result)

    def local_ned_setpoint(
        self,
        target: int,
        north_m: float,
        east_m: float,
        down_m: float,
        vn_mps: float = math.nan,
        ve_mps: float = math.nan,
        yaw_rate_rad_s: float = math.nan,
        *,
        time_boot_ms: int = 0,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED with position (+ velocity, yaw rate if given)."""
        M = mavlink
        mask = M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
        mask |= M.POSITION_TARGET_TYPEMASK_AZ_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        mask |= M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
        if math.isnan(vn_mps):
            mask |= M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
            vn_mps = ve_mps = 0.0
        if math.isnan(yaw_rate_rad_s):
            mask |= M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
            yaw_rate_rad_s = 0.0
        self.send(
            self.mav.set_position_target_local_ned_encode(
                time_boot_ms, target, 1, M.MAV_FRAME_LOCAL_NED, mask,
                north_m, east_m, down_m, vn_mps, ve_mps, 0.0, 0.0, 0.0, 0.0, 0.0,
                yaw_rate_rad_s,
            )
        )  # fmt: skip
