"""A lossy, slow radio between two interfaces: ``python -m companion.run.radio A B``.

Contract
--------
Forwards every Ethernet frame received on interface ``A`` out of ``B`` and back (raw
``AF_PACKET`` sockets, so ARP, TCP and its retransmissions cross as on a wire), each one
``--delay-s`` seconds later (one way, order kept) unless it is dropped, with probability
``--loss`` per frame and direction (a seeded ``random.Random``). It stands in for
``tc qdisc ... netem delay 200ms loss 5%`` on kernels without ``sch_netem``; the
interfaces must carry no address (the relay's namespace, :mod:`companion.run.netns`, has
none) and frames must fit the MTU (the topology sets ``gso_max_segs 1``).

Prints ``relaying A <-> B`` once both sockets are bound, and on SIGTERM / SIGINT a last line
``radio stats {json}``: frames and bytes forwarded and dropped per direction.
"""

from __future__ import annotations

import argparse
import array
import heapq
import json
import random
import select
import signal
import socket
import struct
import sys
import time
from collections import Counter
from types import FrameType

__all__ = ["main", "relay"]

_ETH_P_ALL = 0x0003
_PACKET_OUTGOING = 4  # sll_pkttype of a frame this host sent (ours, echoed back)


def _checksum(data: bytes) -> int:
    """RFC 1071 sum, computed and returned in host byte order (so it packs back with ``=H``)."""
    if len(data) % 2:
        data += b"\0"
    total = sum(array.array("H", data))
    while total >> 16:
        total = (total & 0xFFFF) + (total >> 16)
    return ~total & 0xFFFF


def fix_checksum(frame: bytes) -> bytes:
    """``frame`` with its IPv4 TCP / UDP checksum computed.

    A veth hands frames on with the checksum left to the hardware (``CHECKSUM_PARTIAL``,
    the field holding only the pseudo-header sum); resent from a raw socket, such a frame
    would be dropped by the receiver. Anything else is returned unchanged.
    """
    if len(frame) < 34 or frame[12:14] != b"\x08\x00":
        return frame
    ihl = (frame[14] & 0x0F) * 4
    proto = frame[23]
    offset = {6: 16, 17: 6}.get(proto)
    total_len = int.from_bytes(frame[16:18], "big")
    start, end = 14 + ihl, 14 + total_len
    if offset is None or end > len(frame) or end - start < offset + 2:
        return frame
    seg = bytearray(frame[start:end])
    seg[offset : offset + 2] = b"\0\0"
    pseudo = frame[26:34] + bytes((0, proto)) + (end - start).to_bytes(2, "big")
    value = _checksum(pseudo + bytes(seg))
    if proto == 17 and value == 0:
        value = 0xFFFF
    seg[offset : offset + 2] = struct.pack("=H", value)
    return frame[:start] + bytes(seg) + frame[end:]


_RCVBUF = 4 << 20  # frames queued while the relay waits for the CPU, not dropped
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux; Python 3.12 names it


def _open(ifname: str) -> socket.socket:
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(_ETH_P_ALL))
    try:  # above net.core.rmem_max (the relay runs as root); else as large as it allows
        s.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, _RCVBUF)
    except OSError:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF)
    s.bind((ifname, 0))
    s.setblocking(False)
    return s


def relay(a: str, b: str, *, delay_s: float, loss: float, seed: int = 0) -> Counter[str]:
    """Relay between interfaces ``a`` and ``b`` until SIGTERM / SIGINT; the counts."""
    if not 0.0 <= loss < 1.0 or not delay_s >= 0.0:
        raise ValueError(f"loss {loss} must be in [0, 1) and delay {delay_s} >= 0")
    rng = random.Random(seed)
    socks = {a: _open(a), b: _open(b)}
    other = {a: b, b: a}
    counts: Counter[str] = Counter()
    pending: list[tuple[float, int, str, bytes]] = []  # (due, seq, out interface, frame)
    seq = 0
    stop = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    print(f"relaying {a} <-> {b}", flush=True)
    by_fd = {s.fileno(): name for name, s in socks.items()}
    while not stop:
        now = time.monotonic()
        while pending and pending[0][0] <= now:
            _, _, out, frame = heapq.heappop(pending)
            try:
                socks[out].send(frame)
            except OSError:
                counts[f"send_errors_{out}"] += 1
        wait = max(0.0, pending[0][0] - now) if pending else 0.2
        try:
            ready, _, _ = select.select(list(socks.values()), [], [], min(wait, 0.2))
        except InterruptedError:
            continue
        for s in ready:
            src = by_fd[s.fileno()]
            while True:
                try:
                    frame, addr = s.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                if addr[2] == _PACKET_OUTGOING:
                    continue
                direction = f"{src}_to_{other[src]}"
                if rng.random() < loss:
                    counts[f"dropped_{direction}"] += 1
                    continue
                counts[f"frames_{direction}"] += 1
                counts[f"bytes_{direction}"] += len(frame)
                seq += 1
                due = time.monotonic() + delay_s
                heapq.heappush(pending, (due, seq, other[src], fix_checksum(frame)))
    for s in socks.values():
        s.close()
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.run.radio", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", help="one interface (no address)")
    p.add_argument("b", help="the other interface")
    p.add_argument("--delay-s", type=float, default=0.0, help="one-way delay, each direction")
    p.add_argument("--loss", type=float, default=0.0, help="share of frames dropped [0, 1)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        counts = relay(args.a, args.b, delay_s=args.delay_s, loss=args.loss, seed=args.seed)
    except (OSError, ValueError) as exc:
        print(f"radio: {exc}", file=sys.stderr)
        return 2
    print("radio stats " + json.dumps(dict(counts), sort_keys=True), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
