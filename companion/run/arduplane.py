"""A team of real ArduPlane SITLs for ``companion run --arduplane PATH``.

Contract
--------
The project never builds ArduPilot: it takes the path of an ``arduplane`` SITL binary (and
its defaults file) and starts one instance per vehicle as a multi-vehicle ArduPilot user
does. This module holds the pieces the runner (:mod:`companion.run.runner`) wires:

- :func:`check_arduplane` -- the binary and defaults options checked (a ``ValueError``
  naming the option and its value: exit 2);
- :func:`default_defaults` -- ``PATH/../../../Tools/autotest/models/plane.parm`` when it
  exists (the stock defaults of a binary built in an ArduPilot tree), else None;
- :func:`arduplane_argv` -- instance ``I`` (MAVLink SERIAL0 on TCP ``5760 + 10 I``, SERIAL1
  on ``5762 + 10 I``), ``--sysid``, ``--home lat,lon,alt,heading`` (the mission's home and
  the vehicle's take-off heading, :func:`takeoff_heading_deg`: real planes start on the
  ground at home), ``--model plane``,
  ``--speedup``, ``--defaults``, one ``--start-time`` (Unix seconds) for the whole team, and
  SERIAL0 without the wait for a client so every instance's clock runs from its start;
- :func:`enter_private_network` -- the binary binds 0.0.0.0, so the runner moves itself
  into a private network namespace (``unshare(CLONE_NEWNET)``, loopback up) before it starts
  any child: every child (SITLs, flies, sensor, Zenoh peers) then shares that namespace's
  loopback and nothing is reachable from outside. :func:`loopback_only` is the check made
  before each binary is started (the namespace has no interface but ``lo``);
- :func:`measure_offsets_s` -- each instance's clock read over SERIAL1 at one host instant:
  the seconds to add to each autopilot's Unix time to put it on the first one's (the team's
  one clock, given to each ``companion fly --clock-offset-s``).

ArduPlane SITL's GPS time is its ``--start-time`` plus its own simulated time, which starts
when the instance does: separate instances started a moment apart disagree by that moment
times the speed-up (measured: 0.85 s with two instances at speed-up 4).
"""

from __future__ import annotations

import ctypes
import fcntl
import functools
import os
import socket
import statistics
import struct
import time
from collections.abc import Sequence
from pathlib import Path

from companion.geometry import clear_heading_deg
from companion.link import Link, LinkConfig, LinkError
from companion.link.sequences import TAKEOFF_RUN_M
from companion.mission import Mission

__all__ = [
    "NamespaceError",
    "arduplane_argv",
    "check_arduplane",
    "default_defaults",
    "enter_private_network",
    "loopback_only",
    "measure_offsets_s",
    "mavlink_port",
    "probe_port",
    "takeoff_heading_deg",
]

_CLONE_NEWNET = 0x40000000
_SIOCGIFFLAGS = 0x8913
_SIOCSIFFLAGS = 0x8914
_IFF_UP = 0x1


class NamespaceError(RuntimeError):
    """No private network namespace could be made (the binary is then never started)."""


def default_defaults(binary: Path) -> Path | None:
    """The stock ``plane.parm`` of the ArduPilot tree ``binary`` was built in, if it exists.

    ``build/sitl/bin/arduplane`` -> ``Tools/autotest/models/plane.parm`` three levels up.
    """
    candidate = Path(binary).resolve().parents[3] / "Tools/autotest/models/plane.parm"
    try:
        return candidate if candidate.is_file() else None
    except OSError:
        return None


def check_arduplane(binary: Path, defaults: Path | None) -> tuple[Path, Path]:
    """``(binary, defaults)`` checked and resolved; ``defaults`` None takes the stock one.

    Raises
    ------
    ValueError
        Naming the option and its value: a binary that is missing, not a file or not
        executable; a defaults file that is missing (given, or absent where the default
        would be).
    """
    binary = Path(binary)
    if not binary.is_file():
        raise ValueError(f"--arduplane {binary}: no such file")
    if not os.access(binary, os.X_OK):
        raise ValueError(f"--arduplane {binary}: not executable")
    if defaults is None:
        found = default_defaults(binary)
        if found is None:
            raise ValueError(
                f"--arduplane-defaults is required: no plane.parm beside --arduplane {binary} "
                "(../../../Tools/autotest/models/plane.parm)"
            )
        defaults = found
    defaults = Path(defaults)
    if not defaults.is_file():
        raise ValueError(f"--arduplane-defaults {defaults}: no such file")
    return binary.resolve(), defaults.resolve()


def takeoff_heading_deg(mission: Mission, uav_id: str, run_m: float = TAKEOFF_RUN_M) -> float:
    """The heading an instance starts on at home (its "runway"): the vehicle's own heading,
    unless the take-off run along it (``run_m``, straight, before the companion steers)
    enters a threat's keep-out (lethal radius + ``planner.lethal_margin_m``); then the
    nearest heading in 5 deg steps whose run is clear. A home inside a keep-out keeps the
    vehicle's heading (the first plan then leads out of it).
    """
    heading = mission.uav(uav_id).heading_deg
    keep_out = mission.keep_out_radii_m()
    clear = clear_heading_deg((0.0, 0.0), heading, run_m, mission.threats_m(), keep_out)
    return heading if clear is None else clear


def mavlink_port(instance: int) -> int:
    """TCP port of instance ``instance``'s SERIAL0 (where its companion connects)."""
    return 5760 + 10 * instance


def probe_port(instance: int) -> int:
    """TCP port of instance ``instance``'s SERIAL1 (MAVLink too: the clock probe's)."""
    return 5762 + 10 * instance


def arduplane_argv(
    binary: Path,
    defaults: Sequence[Path],
    *,
    instance: int,
    sysid: int,
    home: tuple[float, float, float],
    heading_deg: float,
    speedup: float,
    start_time_s: int,
) -> list[str]:
    """Command line of one ArduPlane SITL instance (module docstring).

    ``home`` is (lat deg, lon deg, alt m AMSL); ``defaults`` are joined with commas (later
    files override earlier ones, ArduPilot's rule), e.g. ``plane.parm`` and a wind overlay.
    """
    lat, lon, alt = home
    return [
        str(binary),
        "--model",
        "plane",
        "--speedup",
        format(speedup, "g"),
        "--defaults",
        ",".join(str(d) for d in defaults),
        "-I",
        str(instance),
        "--sysid",
        str(sysid),
        "--home",
        f"{lat:.7f},{lon:.7f},{alt:g},{heading_deg:g}",
        "--start-time",
        str(int(start_time_s)),
        "--serial0",
        "tcp:0",  # no ":wait": the clock starts with the instance, not with its first client
        "-w",
    ]


def loopback_only() -> bool:
    """True when this process's network namespace has no interface but ``lo``."""
    try:
        names = [name for _, name in socket.if_nameindex()]
    except OSError:
        return False
    return names == ["lo"]


def enter_private_network() -> None:
    """Move this process into a new network namespace with only loopback, up.

    Children started afterwards inherit it. Needs CAP_SYS_ADMIN (root, or a user namespace).

    Raises
    ------
    NamespaceError
        When the namespace cannot be made or loopback cannot be brought up.
    """
    libc = ctypes.CDLL(None, use_errno=True)  # os.unshare is Python 3.12+
    if libc.unshare(_CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise NamespaceError(f"unshare(CLONE_NEWNET) failed: {os.strerror(err)}")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            ifr = struct.pack("16sH22x", b"lo", 0)
            flags = struct.unpack("16sH22x", fcntl.ioctl(s, _SIOCGIFFLAGS, ifr))[1]
            fcntl.ioctl(s, _SIOCSIFFLAGS, struct.pack("16sH22x", b"lo", flags | _IFF_UP))
    except OSError as exc:
        raise NamespaceError(f"cannot bring loopback up in the new namespace: {exc}") from None
    if not loopback_only():
        raise NamespaceError("the new network namespace has interfaces other than lo")


def _rate_known(link: Link) -> bool:
    return link.clock.rate_known


def measure_offsets_s(
    urls: Sequence[str],
    sysids: Sequence[int],
    *,
    timeout_s: float = 60.0,
    settle_s: float = 2.0,
    readings: int = 9,
) -> list[float]:
    """Seconds to add to each autopilot's Unix time so it reads the first one's.

    Opens a :class:`~companion.link.Link` to every URL (system ``sysids[i]``), waits until
    each clock has its Unix time and rate, lets the fits settle ``settle_s`` host seconds,
    then reads every clock at (nearly) one host instant ``readings`` times, 0.1 s apart;
    the median difference is the offset. The links are closed without commanding anything.

    Raises
    ------
    companion.link.LinkError
        When an autopilot does not answer within ``timeout_s`` host seconds.
    """
    links = []
    try:
        for url, sysid in zip(urls, sysids, strict=True):
            links.append(Link.open(url, sysid, config=LinkConfig()))
        for link in links:
            link.wait_ready(timeout_s)
            if not link.wait_for(functools.partial(_rate_known, link), timeout_s):
                raise LinkError(f"{link.url}: the clock's rate was not fitted")
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:
            links[0].wait_for(lambda: False, deadline - time.monotonic())
        diffs: list[list[float]] = [[] for _ in links]
        for _ in range(readings):
            now = [link.clock.now() for link in links]
            for i, t in enumerate(now):
                diffs[i].append(now[0] - t)
            links[0].wait_for(lambda: False, 0.1)
        return [statistics.median(d) for d in diffs]
    finally:
        for link in links:
            link.close(hand_back=False)
