"""``companion run MISSION``: the whole mission on one machine, one command.

::

    companion run MISSION [--speedup S] [--flavor ardupilot|px4] [--out DIR] [--serve-web]
                          [--connect UAV=URL ...] [--timeout-s T] [--takeoff]
                          [--arduplane PATH [--arduplane-defaults FILE ...]]
                          [--netns [--zenoh-keys DIR]]

What it does, in order:

1. starts the bundled SITL (``companion sitl --mission MISSION --vehicles N --speedup S
   --flavor F --base-port P --no-tcp --airborne``) unless every vehicle is given by
   ``--connect``, and waits for its ready output (one ``vehicle i: sysid s  udp:HOST:PORT``
   line per vehicle). Its vehicles start airborne at their mission start (position, heading,
   altitude), as the paper's scenarios begin; ``--takeoff`` starts them on the ground instead
   (arm and take off first: a 1500 m climb then takes minutes and tens of km, so the first
   plan no longer starts at the mission's start positions).
   The SITL simulates every vehicle of the mission (vehicle i = the i-th ``[[uav]]``); those
   given by ``--connect UAV=URL`` fly against ``URL`` instead (another SITL such as
   ArduPlane's or PX4's, or a real autopilot) and their SITL twin stays idle on the ground;
   With ``--arduplane PATH`` (an ArduPlane SITL binary built elsewhere; the project never
   builds ArduPilot) it starts one real ArduPlane SITL per vehicle instead
   (:mod:`companion.run.arduplane`): first the runner moves itself into a private network
   namespace (the binary binds 0.0.0.0; every child then shares that namespace's loopback;
   no namespace = exit 2, the binary is never started outside one), then instance ``i``
   (``-I i``, ``--sysid`` the mission's, ``--home`` the mission's home and the vehicle's
   heading, ``--model plane``, ``--speedup S``, ``--defaults FILE,...`` (default: the
   binary's ``../../../Tools/autotest/models/plane.parm``), one ``--start-time`` for all) in
   ``DIR/arduplane/I<i>``, its output in ``DIR/logs/arduplane-<uav>.log``. The vehicles start
   on the ground at home (a mission's ``start_m`` is only the bundled SITL's) and take off.
   Each instance's clock is read over its SERIAL1 (TCP ``5762 + 10 i``) and each fly gets
   ``--clock-offset-s``, the correction onto the first instance's clock: one time base for
   the team's TOT (separate SITLs start their clocks a moment apart). The fly connects to
   ``tcp:127.0.0.1:5760+10i``;
   With ``--netns`` (root) every vehicle is a host of its own (:mod:`companion.run.netns`):
   a network namespace per vehicle with its own address on a simulated radio network, a
   ground-station namespace where ``companion router`` runs (``DIR/logs/router.log``,
   ``DIR/router.json``), the SITL serving vehicle ``i``'s MAVLink socket on the loopback of
   vehicle ``i``'s namespace (``companion sitl --netns``); every fly runs in its vehicle's
   namespace as a Zenoh client of the router (``tcp/10.77.0.1:7447``), the sensor in the
   ground station's. ``--zenoh-keys DIR`` (made by ``tools/make_keys.py``) secures it:
   mutual TLS (``tls/10.77.0.1:7447``), a password per client and the team's access control
   at the router. The namespaces are removed when the run ends; the report's ``network``
   section says who connected, what the router refused and what each bus dropped;
2. logs the world (region, threats, targets, Voronoi graph) to ``DIR/rrd/world.rrd``;
   when the mission has ``[[popup_threat]]`` s, starts the pop-up sensor service
   (``companion sensor MISSION --out DIR --zenoh-listen tcp/127.0.0.1:P_s``,
   :mod:`companion.run.sensor`): it knows the hidden pop-ups, watches the vehicles' states
   and publishes a threat report when one comes within a detection radius; the companions
   learn pop-ups only from those reports, whatever autopilot they fly;
3. starts one ``companion fly MISSION --uav ID --mavlink URL --zenoh-listen
   tcp/127.0.0.1:P_i --zenoh-connect tcp/127.0.0.1:P_j ... --out DIR --recording-id RID
   --speedup S`` per vehicle: free loopback ports, a full mesh of Zenoh peers (one
   ``--zenoh-connect`` per other vehicle, and one to the sensor's ``P_s``), one rerun
   recording id shared by all; a mission of one vehicle runs it with ``--solo`` (with the
   Zenoh options only to reach the sensor, when there is one). The flies share this host's
   CPU: a team of more than 8 also gets ``--telemetry-max-host-hz`` (its share of
   ``TEAM_TELEMETRY_HOST_HZ`` pose messages per host second, :func:`telemetry_cap_hz`);
4. shows progress (sim time, vehicles alive, targets done) from the files
   ``DIR/vehicles/<uav>.status.json`` the fly processes rewrite about once a second;
5. waits until every fly process has exited, or one of its processes crashed (a non-zero
   exit of any fly or of the sensor, or the SITL exiting), or ``--timeout-s`` (wall seconds)
   passed, or
   Ctrl-C / SIGTERM; then stops every process it started: SIGTERM to each child's process
   group, SIGKILL after a grace period, so no orphan is left (children also get SIGTERM from
   the kernel if the runner itself dies: ``PR_SET_PDEATHSIG`` on Linux);
6. merges ``DIR/rrd/*.rrd`` into ``DIR/mission.rrd`` (``rerun rrd merge``) and verifies it,
   builds the mission report from ``DIR/vehicles/<uav>.json`` and the sensor's
   ``DIR/sensor.json`` (:mod:`companion.run.report`),
   writes ``DIR/report.json`` atomically and prints the per-target and per-vehicle tables;
   the report's ``clock`` section says how far apart the members' mission clocks were
   (``clock.max_disagreement_s``: the largest spread at one host instant, from the clock
   readings in the fly processes' status files, :mod:`companion.run.team_clock`), the
   ``time_base`` and the ``offsets_s`` given to the flies; each vehicle's
   ``clock_lead_p50_s`` / ``_p90_s`` / ``_max_s`` say how far its own clock ran ahead of its
   autopilot's messages (:meth:`companion.link.clock.MissionClock.lead`);
7. with ``--serve-web``, hosts the rerun web viewer of ``DIR/mission.rrd`` on loopback
   (``rerun --serve-web --bind 127.0.0.1``) until Ctrl-C.

Children's output goes to ``DIR/logs/<name>.log``. Exit code: 0 when every target was
visited, 1 otherwise (the reason is printed and in the report), 2 on bad input.

Test hooks (hidden options): ``--fly-cmd CMD``, ``--sitl-cmd CMD`` and ``--sensor-cmd CMD``
replace the command prefix the runner starts (``python -m companion.cli [--log-level L] fly``,
``... sitl``, ``... sensor``); the runner appends the same arguments. Tests use them to start
tiny stand-in children.
``--grace-s S`` (default 8) is how long a child has between SIGTERM and SIGKILL.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from companion.files import write_json_atomic
from companion.link import LinkConfig, LinkError
from companion.log import MissionLog, RecordingError, merge_recordings, rerun_cli, verify_recording
from companion.mission import Mission, load_mission
from companion.run import arduplane, netns
from companion.run.report import build_report, print_tables, report_markdown
from companion.run.team_clock import ClockWatch

__all__ = [
    "RunConfig",
    "Supervisor",
    "fly_argv",
    "free_tcp_ports",
    "sensor_argv",
    "free_udp_base_port",
    "parse_connect",
    "register",
    "run",
    "run_mission",
]

_SITL_LINE = re.compile(
    r"^vehicle (?P<i>\d+): sysid (?P<sysid>\d+)\s+udp:(?P<host>[\d.]+):(?P<port>\d+)"
)


@dataclass(frozen=True)
class RunConfig:
    """Everything one ``companion run`` needs (parsed and checked)."""

    mission_path: Path
    out_dir: Path
    speedup: float = 1.0
    flavor: str = "px4"
    connect: Mapping[str, str] = field(default_factory=dict)
    timeout_s: float | None = None
    serve_web: bool = False
    airborne: bool = True
    log_level: str = "INFO"
    fly_cmd: tuple[str, ...] | None = None
    sitl_cmd: tuple[str, ...] | None = None
    sensor_cmd: tuple[str, ...] | None = None
    sitl_ready_timeout_s: float = 60.0
    grace_s: float = 8.0
    arduplane: Path | None = None  # an ArduPlane SITL binary: one instance per vehicle
    arduplane_defaults: tuple[Path, ...] = ()  # its --defaults files (checked)
    sitl_clock_offsets_s: tuple[float, ...] = ()  # bundled SITL: per-vehicle clock offsets
    sitl_pace_wall_s: float | None = None  # bundled SITL: --pace-wall-s (None: its default)
    clock_offsets_s: tuple[float, ...] = ()  # given to the flies (--clock-offset-s)
    netns: bool = False  # every vehicle on its own host (namespace), through a router
    netns_prefix: str | None = None  # the namespaces' names (default: from the process id)
    zenoh_keys: Path | None = None  # with netns: TLS + passwords + ACL (tools/make_keys.py)


# -- CLI -------------------------------------------------------------------------------------
def register(sub: Any) -> None:
    """Add the ``run`` subcommand to the ``companion`` CLI."""
    p = sub.add_parser(
        "run",
        help="fly a whole mission locally: SITL + one companion per vehicle, report, .rrd",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("mission", type=Path, help="mission TOML file")
    p.add_argument("--speedup", type=float, default=1.0, help="SITL sim time / wall time")
    p.add_argument("--flavor", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="default out/<mission>")
    p.add_argument("--serve-web", action="store_true", help="host the rerun web viewer after")
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="UAV=URL",
        help="fly UAV against an autopilot already running at URL (repeatable)",
    )
    p.add_argument("--timeout-s", type=float, default=None, help="stop after T wall seconds")
    p.add_argument(
        "--takeoff",
        action="store_true",
        help="start the bundled SITL's vehicles on the ground (arm, take off) instead of "
        "airborne at their mission start",
    )
    p.add_argument(
        "--arduplane",
        type=Path,
        default=None,
        metavar="PATH",
        help="fly one real ArduPlane SITL per vehicle (this binary), in a private network "
        "namespace",
    )
    p.add_argument(
        "--arduplane-defaults",
        type=Path,
        action="append",
        default=None,
        metavar="FILE",
        help="ArduPlane --defaults file (repeatable, later ones override; default: "
        "PATH/../../../Tools/autotest/models/plane.parm)",
    )
    p.add_argument(
        "--netns",
        action="store_true",
        help="every vehicle (companion + its SITL vehicle) on a host of its own: a network "
        "namespace each, joined over a simulated radio to a ground-station namespace running "
        "the Zenoh router (companion.run.netns); needs root",
    )
    p.add_argument(
        "--zenoh-keys",
        type=Path,
        default=None,
        metavar="DIR",
        help="with --netns: secure the team (mutual TLS, passwords, the router's access "
        "control) with the keys in DIR (tools/make_keys.py MISSION --out DIR --router-ip "
        f"{netns.Topology.router_ip})",
    )
    p.add_argument("--netns-prefix", default=None, help=argparse.SUPPRESS)
    p.add_argument(
        "--pace-wall-s",
        type=float,
        default=None,
        metavar="S",
        help="bundled SITL: sim time waits up to S wall seconds for a companion's overdue "
        "setpoint (default 1; 0 = off; see companion sitl --help)",
    )
    p.add_argument("--sitl-clock-offsets-s", default=None, help=argparse.SUPPRESS)
    p.add_argument("--clock-offsets-s", default=None, help=argparse.SUPPRESS)
    p.add_argument("--fly-cmd", default=None, help=argparse.SUPPRESS)
    p.add_argument("--sitl-cmd", default=None, help=argparse.SUPPRESS)
    p.add_argument("--sensor-cmd", default=None, help=argparse.SUPPRESS)
    p.add_argument("--grace-s", type=float, default=8.0, help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def parse_connect(items: Sequence[str], mission: Mission) -> dict[str, str]:
    """``["uav1=udpin:0.0.0.0:14550", ...]`` -> ``{"uav1": "udpin:..."}``; raise ValueError."""
    ids = [u.id for u in mission.uavs]
    out: dict[str, str] = {}
    for item in items:
        uav, sep, url = item.partition("=")
        if not sep or not uav or not url:
            raise ValueError(f"--connect {item!r}: expected UAV=URL")
        if uav not in ids:
            raise ValueError(f"--connect {item!r}: no [[uav]] {uav!r} (have {ids})")
        if uav in out:
            raise ValueError(f"--connect {item!r}: {uav} given twice")
        out[uav] = url
    return out


def run(args: argparse.Namespace) -> int:
    """Entry point of ``companion run`` (exit code)."""
    mission = load_mission(args.mission)  # MissionError -> exit 2 in companion.cli
    try:
        connect = parse_connect(args.connect, mission)
        if not args.speedup > 0:
            raise ValueError(f"--speedup {args.speedup}: must be > 0")
        if args.timeout_s is not None and not args.timeout_s > 0:
            raise ValueError(f"--timeout-s {args.timeout_s}: must be > 0")
        binary, defaults = check_arduplane_options(args.arduplane, args.arduplane_defaults)
        keys = check_netns_options(args.netns, args.zenoh_keys, mission,
                                   other=bool(binary is not None or connect))
        if binary is not None and connect:
            raise ValueError("--arduplane and --connect: give one or the other")
        n = len(mission.uavs)
        sitl_offsets = parse_offsets(args.sitl_clock_offsets_s, n, "--sitl-clock-offsets-s")
        fly_offsets = parse_offsets(args.clock_offsets_s, n, "--clock-offsets-s")
    except ValueError as exc:
        print(f"companion run: error: {exc}", file=sys.stderr)  # one line, never wrapped
        return 2
    config = RunConfig(
        mission_path=args.mission,
        out_dir=args.out if args.out is not None else Path("out") / mission.name,
        speedup=float(args.speedup),
        flavor=args.flavor,
        connect=connect,
        timeout_s=args.timeout_s,
        serve_web=bool(args.serve_web),
        airborne=not args.takeoff,
        # children log to files: INFO there is cheap and what a post-mortem needs
        log_level="DEBUG" if str(getattr(args, "log_level", "")).upper() == "DEBUG" else "INFO",
        fly_cmd=tuple(shlex.split(args.fly_cmd)) if args.fly_cmd else None,
        sitl_cmd=tuple(shlex.split(args.sitl_cmd)) if args.sitl_cmd else None,
        sensor_cmd=tuple(shlex.split(args.sensor_cmd)) if args.sensor_cmd else None,
        grace_s=float(args.grace_s),
        arduplane=binary,
        arduplane_defaults=defaults,
        sitl_clock_offsets_s=sitl_offsets,
        sitl_pace_wall_s=args.pace_wall_s,
        clock_offsets_s=fly_offsets,
        netns=bool(args.netns),
        netns_prefix=args.netns_prefix,
        zenoh_keys=keys,
    )
    return run_mission(config, mission)


def check_arduplane_options(
    binary: Path | None, defaults: Sequence[Path] | None
) -> tuple[Path | None, tuple[Path, ...]]:
    """``--arduplane`` and ``--arduplane-defaults`` checked (:func:`arduplane.check_arduplane`).

    Raises
    ------
    ValueError
        Naming the option and its value (also ``--arduplane-defaults`` without
        ``--arduplane``).
    """
    if binary is None:
        if defaults:
            raise ValueError(f"--arduplane-defaults {defaults[0]}: needs --arduplane PATH")
        return None, ()
    given: Sequence[Path | None] = defaults or [None]
    checked = [arduplane.check_arduplane(binary, d) for d in given]
    return checked[0][0], tuple(d for _, d in checked)


def check_netns_options(
    enabled: bool, keys: Path | None, mission: Mission, *, other: bool
) -> Path | None:
    """``--netns`` / ``--zenoh-keys`` checked: the keys folder holds every file needed.

    Raises
    ------
    ValueError
        Naming the option and what is missing (``--zenoh-keys`` without ``--netns``;
        ``--netns`` with ``--arduplane`` or ``--connect``; no namespaces here).
    """
    if not enabled:
        if keys is not None:
            raise ValueError(f"--zenoh-keys {keys}: needs --netns")
        return None
    if other:
        raise ValueError("--netns: not with --arduplane or --connect (bundled SITL only)")
    why = netns.namespaces_available()
    if why is not None:
        raise ValueError(f"--netns: cannot make network namespaces here: {why}")
    if keys is None:
        return None
    ids = [u.id for u in mission.uavs] + (["sensor"] if mission.popup_threats else [])
    wanted = ["ca.pem", "router.pem", "router.key", "users.txt"]
    wanted += [f"{i}.{ext}" for i in ids for ext in ("pem", "key", "pw")]
    missing = [w for w in wanted if not (keys / w).is_file()]
    if missing:
        raise ValueError(f"--zenoh-keys {keys}: missing {', '.join(missing[:4])}"
                         f"{' ...' if len(missing) > 4 else ''} (tools/make_keys.py)")
    return keys.resolve()


def parse_offsets(text: str | None, n: int, option: str) -> tuple[float, ...]:
    """``"0,1.5"`` -> ``(0.0, 1.5)``: one finite number of seconds per vehicle, or ``()``."""
    if text is None:
        return ()
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{option} {text!r}: expected {n} comma-separated seconds") from None
    if len(values) != n or not all(abs(v) < float("inf") for v in values):
        raise ValueError(f"{option} {text!r}: expected {n} finite comma-separated seconds")
    return values


# -- ports -----------------------------------------------------------------------------------
def free_tcp_ports(n: int) -> list[int]:
    """``n`` distinct free TCP ports on 127.0.0.1 (held together while chosen)."""
    with contextlib.ExitStack() as stack:
        ports = []
        for _ in range(n):
            s = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            s.bind(("127.0.0.1", 0))
            ports.append(int(s.getsockname()[1]))
        return ports


def free_udp_base_port(n: int, *, stride: int = 10, tries: int = 200) -> int:
    """A UDP port ``P`` such that ``P + stride*i`` is free on 127.0.0.1 for ``i < n``."""
    for _ in range(tries):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            base = int(probe.getsockname()[1])
        if base + stride * n >= 65535:
            continue
        with contextlib.ExitStack() as stack:
            try:
                for i in range(n):
                    s = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
                    s.bind(("127.0.0.1", base + stride * i))
            except OSError:
                continue
        return base
    raise OSError(f"no free UDP port block for {n} vehicles")


# -- processes -------------------------------------------------------------------------------
def _die_with_parent_hook() -> Callable[[], None] | None:
    """A pre-exec hook: the child gets SIGTERM when the runner dies (Linux PR_SET_PDEATHSIG).

    libc is loaded here, in the parent: the hook runs between fork and exec, where loading a
    library could deadlock on a lock another thread of the parent held at the fork.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def hook() -> None:
        prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1

    return hook


@dataclass
class Child:
    """One process the runner started (leader of its own process group)."""

    name: str
    kind: str  # "sitl", "fly", "sensor" or "viewer"
    proc: subprocess.Popen[bytes]
    log_path: Path
    returncode: int | None = None

    @property
    def alive(self) -> bool:
        return self.returncode is None


class Supervisor:
    """Starts children in their own process groups; stops them all, no orphans.

    Parameters
    ----------
    log_dir
        Each child's stdout and stderr go to ``log_dir/<name>.log``.
    """

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, Child] = {}
        self._threads: list[threading.Thread] = []
        self._pre_exec = _die_with_parent_hook()

    def start(
        self,
        name: str,
        kind: str,
        argv: Sequence[str],
        *,
        on_line: Callable[[str], None] | None = None,
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
    ) -> Child:
        """Start ``argv`` (in ``cwd``); with ``on_line``, stdout lines are also passed to it
        (a thread)."""
        log_path = self.log_dir / f"{name}.log"
        log_file = open(log_path, "wb")  # noqa: SIM115 -- the child writes it; closed below
        try:
            proc = subprocess.Popen(
                list(argv),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE if on_line is not None else log_file,
                stderr=log_file,
                start_new_session=True,
                preexec_fn=self._pre_exec,
                env=dict(env) if env is not None else None,
                cwd=cwd,
            )
        finally:
            if on_line is None:
                log_file.close()
        child = Child(name, kind, proc, log_path)
        self.children[name] = child
        if on_line is not None:
            assert proc.stdout is not None
            t = threading.Thread(
                target=_pump, args=(proc.stdout, log_file, on_line), daemon=True, name=name
            )
            t.start()
            self._threads.append(t)
        return child

    def poll(self) -> list[Child]:
        """Children that exited since the last call (their ``returncode`` is set)."""
        gone = []
        for child in self.children.values():
            if child.alive and (rc := child.proc.poll()) is not None:
                child.returncode = rc
                gone.append(child)
        return gone

    def alive(self, kind: str | None = None) -> list[Child]:
        return [c for c in self.children.values() if c.alive and kind in (None, c.kind)]

    def stop(self, kinds: Sequence[str] | None = None, *, grace_s: float = 8.0) -> None:
        """SIGTERM the process groups of the children (of ``kinds``), SIGKILL after grace."""
        chosen = [c for c in self.children.values() if kinds is None or c.kind in kinds]
        for child in chosen:
            _signal_group(child, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for child in chosen:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                child.proc.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                _signal_group(child, signal.SIGKILL)
                child.proc.wait()
            if child.returncode is None:
                child.returncode = child.proc.returncode
            # members of the group that outlived their leader (grandchildren)
            _signal_group(child, signal.SIGKILL)
        for t in self._threads:
            t.join(timeout=2.0)


def _signal_group(child: Child, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(child.proc.pid, sig)


def _pump(stream: IO[bytes], log_file: IO[bytes], on_line: Callable[[str], None]) -> None:
    try:
        for raw in iter(stream.readline, b""):
            log_file.write(raw)
            log_file.flush()
            with contextlib.suppress(Exception):
                on_line(raw.decode("utf-8", "replace").rstrip("\n"))
    finally:
        stream.close()
        log_file.close()


class _Terminated(KeyboardInterrupt):
    """SIGTERM to the runner: handled like Ctrl-C."""


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    def handler(signum: int, frame: Any) -> None:
        raise _Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _no_interrupts() -> Iterator[None]:
    """While stopping children: ignore further Ctrl-C / SIGTERM (stopping is bounded)."""
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


# -- argv ------------------------------------------------------------------------------------
def _python_cli(config: RunConfig) -> list[str]:
    return [sys.executable, "-m", "companion.cli", "--log-level", config.log_level]


TEAM_TELEMETRY_HOST_HZ = 200.0
"""Pose messages (GLOBAL_POSITION_INT and ATTITUDE each) per host second that the flies of a
team on one host ask of their autopilots between them. Decoding the telemetry is most of a
fly's CPU after the setpoint stream: at speed-up 4, 25 poses per host second cost a fly 1.8 %
of a core and 10 cost 0.7 %, with the same spreads and cross-track (``tools/bench_companion.py
flight --fly-arg=--telemetry-max-host-hz=10``); for a team of 20 that is 0.2 core more for
planning."""


def telemetry_cap_hz(n_vehicles: int) -> float:
    """Each fly's cap on pose messages per host second when ``n_vehicles`` share this host:
    the link's own cap, or its share of :data:`TEAM_TELEMETRY_HOST_HZ` when that is less.

    Examples
    --------
    >>> telemetry_cap_hz(5), telemetry_cap_hz(20)
    (25.0, 10.0)
    """
    return min(LinkConfig.telemetry_max_host_hz, TEAM_TELEMETRY_HOST_HZ / max(n_vehicles, 1))


def fly_argv(
    prefix: Sequence[str],
    config: RunConfig,
    uav_id: str,
    mavlink_url: str,
    listen_port: int,
    peer_ports: Sequence[int],
    recording_id: str,
    *,
    sensor_port: int | None = None,
    extra: Sequence[str] = (),
    zenoh: Sequence[str] | None = None,
) -> list[str]:
    """The command line of one vehicle's ``companion fly`` (``--solo`` when it has no peer).

    ``extra`` is appended (``--sysid N --clock-offset-s S`` for an ArduPlane instance).
    A team of more than 8 (``peer_ports`` and this one) gets ``--telemetry-max-host-hz``, its
    share of this host's (:func:`telemetry_cap_hz`).
    ``zenoh`` replaces the loopback mesh's Zenoh options (``--netns``: a client of the
    router; ``peer_ports`` then only says whether the vehicle has a team).

    With ``sensor_port`` it also connects to the pop-up sensor service there (a lone vehicle
    then flies ``--solo`` with Zenoh options: it plans alone and hears the reports).
    """
    argv = [*prefix, str(config.mission_path), "--uav", uav_id, "--mavlink", mavlink_url]
    connect = [*peer_ports, *([] if sensor_port is None else [sensor_port])]
    if not peer_ports:
        argv.append("--solo")
    if zenoh is not None:
        argv += list(zenoh)
    elif connect:
        argv += ["--zenoh-listen", f"tcp/127.0.0.1:{listen_port}"]
        for port in connect:
            argv += ["--zenoh-connect", f"tcp/127.0.0.1:{port}"]
    argv += [
        "--out",
        str(config.out_dir),
        "--recording-id",
        recording_id,
        "--speedup",
        format(config.speedup, "g"),
    ]
    cap = telemetry_cap_hz(len(peer_ports) + 1)
    if cap < LinkConfig.telemetry_max_host_hz:
        argv += ["--telemetry-max-host-hz", format(cap, "g")]
    return argv + list(extra)


def sensor_argv(
    config: RunConfig, listen_port: int, zenoh: Sequence[str] | None = None
) -> list[str]:
    """The command line of the pop-up sensor service (``companion sensor``); ``zenoh``
    replaces its loopback listener (``--netns``: a client of the router)."""
    prefix = list(config.sensor_cmd) if config.sensor_cmd else [*_python_cli(config), "sensor"]
    return [
        *prefix,
        str(config.mission_path),
        "--out",
        str(config.out_dir),
        *(zenoh if zenoh is not None else ["--zenoh-listen", f"tcp/127.0.0.1:{listen_port}"]),
    ]


ROUTER_PORT = 7447
# The Zenoh link lease over the radio (``--netns``): it must outlast TCP's retransmission
# back-off on a lossy link. At 200 ms one way, a segment lost twice in a row stalls the link
# for about 0.6 + 1.2 + 0.4 s (RTO, doubled, then the round trip): over the 2 s loopback
# default, and measured doing so (both members lost each other for an epoch); three losses
# in a row (0.05 ** 3 at 5 % loss) are what 4 s no longer rides out.
RADIO_LEASE_MS = 4000


def router_endpoint(config: RunConfig, host: str) -> str:
    """The router's endpoint at ``host`` (``tls/`` with ``--zenoh-keys``)."""
    return f"{'tls' if config.zenoh_keys is not None else 'tcp'}/{host}:{ROUTER_PORT}"


def client_zenoh_args(config: RunConfig, client_id: str, router_ip: str) -> list[str]:
    """Zenoh options of a client of the team's router (a vehicle, the sensor)."""
    argv = ["--zenoh-mode", "client", "--zenoh-connect", router_endpoint(config, router_ip),
            "--zenoh-lease-ms", str(RADIO_LEASE_MS)]
    keys = config.zenoh_keys
    if keys is not None:
        argv += [
            "--zenoh-tls-root-ca", str(keys / "ca.pem"),
            "--zenoh-tls-cert", str(keys / f"{client_id}.pem"),
            "--zenoh-tls-key", str(keys / f"{client_id}.key"),
            "--zenoh-tls-mtls",
            "--zenoh-user", client_id,
            "--zenoh-password-file", str(keys / f"{client_id}.pw"),
        ]
    return argv


def router_argv(config: RunConfig) -> list[str]:
    """The command line of the team's router (``companion router``), in the ground station."""
    argv = [*_python_cli(config), "router", "--out", str(config.out_dir),
            "--zenoh-listen", router_endpoint(config, "0.0.0.0"),
            "--zenoh-lease-ms", str(RADIO_LEASE_MS)]
    keys = config.zenoh_keys
    if keys is not None:
        argv += [
            "--mission", str(config.mission_path),
            "--zenoh-tls-root-ca", str(keys / "ca.pem"),
            "--zenoh-tls-cert", str(keys / "router.pem"),
            "--zenoh-tls-key", str(keys / "router.key"),
            "--zenoh-tls-mtls",
            "--zenoh-auth-dictionary", str(keys / "users.txt"),
        ]
    return argv


def _sitl_argv(
    config: RunConfig, mission: Mission, base_port: int, topology: netns.Topology | None = None
) -> list[str]:
    prefix = list(config.sitl_cmd) if config.sitl_cmd else [*_python_cli(config), "sitl"]
    return [
        *prefix,
        "--mission",
        str(config.mission_path),
        "--vehicles",
        str(len(mission.uavs)),
        "--speedup",
        format(config.speedup, "g"),
        "--flavor",
        config.flavor,
        "--base-port",
        str(base_port),
        "--no-tcp",
        *(["--airborne"] if config.airborne else []),
        *(["--pace-wall-s", format(config.sitl_pace_wall_s, "g")]
          if config.sitl_pace_wall_s is not None else []),
        *(["--netns", ",".join(topology.namespace(u.id) for u in mission.uavs)]
          if topology is not None else []),
        *(
            ["--clock-offsets-s", ",".join(format(x, "g") for x in config.sitl_clock_offsets_s)]
            if config.sitl_clock_offsets_s
            else []
        ),
    ]


# -- the run ---------------------------------------------------------------------------------
@dataclass
class _RunState:
    events: list[dict[str, Any]] = field(default_factory=list)
    reason: str | None = None
    sim_time_s: float | None = None  # latest mission time of any status file
    t0_s: float | None = None  # mission time of the first status seen (progress origin)
    t0_wall_s: float | None = None  # host time it was seen
    clocks: ClockWatch = field(default_factory=ClockWatch)
    offsets_s: dict[str, float] | None = None  # given to the flies (--clock-offset-s)
    topology: netns.Topology | None = None  # --netns: the hosts' namespaces
    time_base: str = "autopilot Unix time (GPS time on a real vehicle)"

    def effective_speedup(self) -> float | None:
        """Mission seconds per host second since the first status (what the team sustains:
        the SITL's ``--speedup`` is a ceiling)."""
        if self.t0_s is None or self.t0_wall_s is None or self.sim_time_s is None:
            return None
        wall = time.monotonic() - self.t0_wall_s
        return (self.sim_time_s - self.t0_s) / wall if wall > 2.0 else None

    def note(self, kind: str, text: str) -> None:
        self.events.append({"t_s": self.sim_time_s, "kind": kind, "uav": None, "text": text})


def _prepare_out(out: Path) -> None:
    for sub in ("vehicles", "rrd", "logs"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for pattern in ("vehicles/*.json", "rrd/*.rrd"):
        for stale in out.glob(pattern):
            stale.unlink()
    for name in ("report.json", "mission.rrd", "sensor.json"):
        (out / name).unlink(missing_ok=True)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def _start_sitl(
    sup: Supervisor, config: RunConfig, mission: Mission, state: _RunState
) -> dict[int, str]:
    """Start the SITL; return ``{vehicle index: pymavlink URL}`` once it is ready."""
    n = len(mission.uavs)
    urls: dict[int, str] = {}
    ready = threading.Event()

    def on_line(line: str) -> None:
        m = _SITL_LINE.match(line.strip())
        if m is not None:
            urls[int(m.group("i"))] = f"udpout:{m.group('host')}:{m.group('port')}"
            if len(urls) >= n:
                ready.set()

    base = free_udp_base_port(n)
    argv = _sitl_argv(config, mission, base, state.topology)
    child = sup.start("sitl", "sitl", argv, on_line=on_line)
    deadline = time.monotonic() + config.sitl_ready_timeout_s
    while not ready.wait(0.05):
        if child.proc.poll() is not None:
            raise RuntimeError(
                f"the SITL exited with code {child.proc.returncode} before it was ready "
                f"(log: {child.log_path})"
            )
        if time.monotonic() > deadline:
            raise RuntimeError(f"the SITL was not ready in {config.sitl_ready_timeout_s:g} s")
    state.note("sitl_ready", f"SITL ready: {n} vehicles from UDP port {base}")
    return dict(urls)


def _start_arduplanes(
    sup: Supervisor, config: RunConfig, mission: Mission, state: _RunState
) -> dict[str, str]:
    """One ArduPlane SITL per vehicle (in the private network namespace already entered);
    their clocks measured (``state.offsets_s``); return ``{uav: pymavlink URL}``."""
    assert config.arduplane is not None
    if not arduplane.loopback_only():  # never the binary where it could listen beyond lo
        raise arduplane.NamespaceError("not in a private network namespace (interfaces: "
                                       f"{[n for _, n in socket.if_nameindex()]})")
    home = mission.mission.home
    start_time_s = int(time.time())  # one start second for the team (a readable date)
    for i, u in enumerate(mission.uavs):
        cwd = config.out_dir / "arduplane" / f"I{i}"
        cwd.mkdir(parents=True, exist_ok=True)
        heading = arduplane.takeoff_heading_deg(mission, u.id)
        if heading != u.heading_deg:
            state.note("takeoff_heading", f"{u.id} takes off on {heading:g} deg, not its "
                       f"{u.heading_deg:g}: that run crosses a threat's keep-out")
        argv = arduplane.arduplane_argv(
            config.arduplane,
            config.arduplane_defaults,
            instance=i,
            sysid=mission.sysid(u.id),
            home=(home.lat_deg, home.lon_deg, home.alt_m),
            heading_deg=heading,
            speedup=config.speedup,
            start_time_s=start_time_s,
        )
        sup.start(f"arduplane-{u.id}", "sitl", argv, cwd=cwd)
    probes = [f"tcp:127.0.0.1:{arduplane.probe_port(i)}" for i in range(len(mission.uavs))]
    _wait_listening(sup, [arduplane.probe_port(i) for i in range(len(mission.uavs))],
                    config.sitl_ready_timeout_s)
    try:
        offsets = arduplane.measure_offsets_s(
            probes, [mission.sysid(u.id) for u in mission.uavs],
            timeout_s=config.sitl_ready_timeout_s,
        )
    except LinkError as exc:
        raise RuntimeError(f"ArduPlane clock probe: {exc}") from None
    if config.clock_offsets_s:  # a test's own corrections instead of the measured ones
        offsets = list(config.clock_offsets_s)
    state.offsets_s = {u.id: off for u, off in zip(mission.uavs, offsets, strict=True)}
    state.time_base = f"ArduPlane SITL {mission.uavs[0].id}'s clock (offsets measured)"
    state.note("sitl_ready", f"{len(mission.uavs)} ArduPlane SITLs; clock offsets "
               + ", ".join(f"{k} {v:+.3f} s" for k, v in state.offsets_s.items()))
    return {u.id: f"tcp:127.0.0.1:{arduplane.mavlink_port(i)}"
            for i, u in enumerate(mission.uavs)}


def _wait_listening(sup: Supervisor, ports: Sequence[int], timeout_s: float) -> None:
    """Until every loopback TCP port accepts a connection (a SITL exiting first fails)."""
    deadline = time.monotonic() + timeout_s
    waiting = list(ports)
    while waiting:
        for child in sup.children.values():
            if child.kind == "sitl" and child.proc.poll() is not None:
                raise RuntimeError(f"{child.name} exited with code {child.proc.returncode} "
                                   f"before it was ready (log: {child.log_path})")
        try:
            with socket.create_connection(("127.0.0.1", waiting[0]), timeout=0.5):
                waiting.pop(0)
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"no ArduPlane SITL listening on TCP port {waiting[0]} "
                                   f"after {timeout_s:g} s") from None
            time.sleep(0.2)


def _log_world(config: RunConfig, mission: Mission, recording_id: str) -> MissionLog:
    from companion.epoch.plan import threat_graph  # the planner, only for the graph's picture

    log = MissionLog(
        config.out_dir / "rrd" / "world.rrd", recording_id=recording_id, process_name="runner"
    )
    graph = threat_graph(mission, mission.threats_m())
    log.world(mission, graph.nodes_m[graph.edges])
    return log


def _statuses(out: Path, mission: Mission) -> dict[str, dict[str, Any]]:
    got = {}
    for u in mission.uavs:
        doc = _read_json(out / "vehicles" / f"{u.id}.status.json")
        if doc is not None:
            got[u.id] = doc
    return got


def _progress(
    mission: Mission,
    sup: Supervisor,
    statuses: Mapping[str, Mapping[str, Any]],
    wall_s: float,
    state: _RunState,
) -> Group:
    """Progress: mission time since the first status, vehicles, targets done, speed-up."""
    t0_s = state.t0_s
    speed = state.effective_speedup()
    times = [float(s["t_s"]) for s in statuses.values() if _finite(s.get("t_s"))]
    done = sorted({t for s in statuses.values() for t in (s.get("targets_done") or [])})
    flies = [c for c in sup.children.values() if c.kind == "fly"]
    base = t0_s or 0.0
    head = Text(
        f"mission time {max(times) - base if times else 0.0:8.1f} s   "
        f"vehicles alive {sum(c.alive for c in flies)}/{len(flies)}   "
        f"targets done {len(done)}/{len(mission.targets)} {' '.join(done)}   "
        f"wall {wall_s:5.0f} s   "
        f"speed-up {'-' if speed is None else format(speed, '.1f')}"
    )
    table = Table(box=None, pad_edge=False)
    for col in ("uav", "process", "phase", "target", "mission t (s)"):
        table.add_column(col)
    for u in mission.uavs:
        child = sup.children.get(u.id)
        proc = "-" if child is None else ("running" if child.alive else f"exit {child.returncode}")
        s: Mapping[str, Any] = statuses.get(u.id) or {}
        t: Any = s.get("t_s")
        table.add_row(
            u.id,
            proc,
            str(s.get("phase", "-")),
            str(s.get("target") or "-"),
            f"{float(t) - base:.1f}" if _finite(t) else "-",
        )
    return Group(head, table)


def _finite(x: Any) -> bool:
    try:
        return bool(abs(float(x)) < float("inf"))
    except (TypeError, ValueError):
        return False


def _watch(
    config: RunConfig, mission: Mission, sup: Supervisor, state: _RunState, console: Console
) -> None:
    """Wait for the fly processes to finish; set ``state.reason`` when something went wrong."""
    started = time.monotonic()
    with Live(console=console, refresh_per_second=2, transient=False) as live:
        while True:
            statuses = _statuses(config.out_dir, mission)
            for uav, status in statuses.items():
                state.clocks.add(uav, status)
            times = [float(s["t_s"]) for s in statuses.values() if _finite(s.get("t_s"))]
            state.sim_time_s = max(times) if times else state.sim_time_s
            for child in sup.poll():
                state.note("exit", f"{child.name} ({child.kind}) exited with {child.returncode}")
                if state.reason is None and (child.kind == "sitl" or child.returncode != 0):
                    what = {"sitl": "the SITL", "sensor": "the pop-up sensor"}.get(
                        child.kind, f"{child.name}'s fly"
                    )
                    state.reason = (
                        f"{what} exited with code {child.returncode} (log: {child.log_path})"
                    )
            if times and state.t0_s is None:
                state.t0_s = min(times)
                state.t0_wall_s = time.monotonic()
            wall_s = time.monotonic() - started
            live.update(_progress(mission, sup, statuses, wall_s, state))
            if state.reason is not None:
                return
            if not sup.alive("fly"):
                return
            if config.timeout_s is not None and time.monotonic() - started > config.timeout_s:
                state.reason = f"timeout: not finished after {config.timeout_s:g} s (wall)"
                return
            time.sleep(0.2)


def _end_live(console: Console) -> None:
    if not console.is_terminal:  # a non-terminal Live leaves its last line open
        console.line()


def _start_flies(
    sup: Supervisor,
    config: RunConfig,
    mission: Mission,
    urls: Mapping[str, str],
    recording_id: str,
    state: _RunState,
) -> None:
    """Start the sensor service (a mission with pop-ups) and one fly per vehicle."""
    topo = state.topology
    ports = free_tcp_ports(len(mission.uavs) + 1)
    sensor_port: int | None = None
    if mission.popup_threats:
        sensor_port = ports[-1]
        if topo is None:
            sup.start("sensor", "sensor", sensor_argv(config, sensor_port))
        else:  # on the ground station, a client of its router
            sensor_zenoh = client_zenoh_args(config, "sensor", topo.router_ip)
            sup.start("sensor", "sensor", netns.exec_argv(
                topo.ground, sensor_argv(config, sensor_port, sensor_zenoh)))
            sensor_port = None  # the router brings the reports
        state.note("sensor", f"pop-up sensor: {len(mission.popup_threats)} pop-ups")
    prefix = list(config.fly_cmd) if config.fly_cmd else [*_python_cli(config), "fly"]
    for i, u in enumerate(mission.uavs):
        peers = [p for j, p in enumerate(ports[:-1]) if j != i]
        extra = []
        if config.arduplane is not None:
            extra += ["--sysid", str(mission.sysid(u.id))]
        if state.offsets_s is not None:
            extra += ["--clock-offset-s", repr(state.offsets_s[u.id])]
        argv = fly_argv(
            prefix, config, u.id, urls[u.id], ports[i], peers, recording_id,
            sensor_port=sensor_port, extra=extra,
            zenoh=None if topo is None else client_zenoh_args(config, u.id, topo.router_ip),
        )
        if topo is not None:
            argv = netns.exec_argv(topo.namespace(u.id), argv)
        sup.start(u.id, "fly", argv)


def _start_network(
    sup: Supervisor, config: RunConfig, mission: Mission, state: _RunState
) -> None:
    """``--netns``: the namespaces (``state.topology``) and the router, once it listens."""
    prefix = config.netns_prefix or f"cr{os.getpid()}"
    topo = netns.Topology.create(prefix, [u.id for u in mission.uavs])
    state.topology = topo
    ready = threading.Event()

    def on_line(line: str) -> None:
        if line.startswith("router listening"):
            ready.set()

    child = sup.start("router", "router", netns.exec_argv(topo.ground, router_argv(config)),
                      on_line=on_line)
    deadline = time.monotonic() + config.sitl_ready_timeout_s
    while not ready.wait(0.05):
        if child.proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the Zenoh router did not start (log: {child.log_path})")
    state.note("network", f"{len(mission.uavs)} hosts in namespaces {prefix}-*, router "
               f"{router_endpoint(config, topo.router_ip)}"
               f"{' (TLS, passwords, access control)' if config.zenoh_keys else ''}")


def network_report(
    config: RunConfig, topo: netns.Topology, vehicles: Mapping[str, Any]
) -> dict[str, Any]:
    """The report's ``network`` section: hosts, router, what the router refused and what
    each vehicle's bus dropped (per reason: ``impersonation``, ``unknown_sender`` ...)."""
    router = _read_json(config.out_dir / "router.json") or {}
    comms = {u: (v or {}).get("comms") or {} for u, v in vehicles.items()}
    return {
        "mode": "netns",
        "router": router_endpoint(config, topo.router_ip),
        "secured": config.zenoh_keys is not None,
        "hosts": {u: {"namespace": topo.namespace(u), "address": topo.address(u)}
                  for u in topo.uavs},
        "accepted": router.get("accepted", []),
        "refused": router.get("refused", []),
        "refused_counts": router.get("refused_counts", {}),
        "dropped": {u: c.get("drops", {}) for u, c in comms.items()},
        "traffic": {u: c.get("traffic", {}) for u, c in comms.items()},
    }


def _log_outcome(world: MissionLog, report: Mapping[str, Any], state: _RunState) -> None:
    """The runner's notes, each team's arrival spread and the report, into the recording."""
    for note in state.events:
        # unknown time (before any status): NaN, so 0.0 never mixes a duration into a
        # timeline of Unix timestamps (see companion.log)
        t = note["t_s"]
        world.event(float("nan") if t is None else t, str(note["text"]))
    for tid, t in report["targets"].items():
        if t["spread_s"] is not None and t["arrivals_s"]:
            world.scalars(tid, max(t["arrivals_s"].values()), arrival_spread_s=t["spread_s"])
    t_end = state.sim_time_s
    world.report(report_markdown(report), float("nan") if t_end is None else t_end)


def _finish(
    config: RunConfig,
    mission: Mission,
    state: _RunState,
    world: MissionLog | None,
    console: Console,
) -> dict[str, Any]:
    """Build the report, close the recording, merge and verify it, write and print."""
    out = config.out_dir
    vehicles = {u.id: _read_json(out / "vehicles" / f"{u.id}.json") for u in mission.uavs}
    sensor = _read_json(out / "sensor.json")
    report = build_report(mission, vehicles, reason=state.reason, extra_events=state.events,
                          mission_file=config.mission_path, sensor=sensor)
    if world is not None:
        _log_outcome(world, report, state)
        world.close()
    try:
        merge_recordings(sorted((out / "rrd").glob("*.rrd")), out / "mission.rrd")
        verify_recording(out / "mission.rrd")
    except RecordingError as exc:
        state.note("recording_failed", f"recording: {exc}")
        report = build_report(
            mission,
            vehicles,
            reason=state.reason or f"recording: {exc}",
            extra_events=state.events,
            mission_file=config.mission_path,
            sensor=sensor,
        )
    sitl = _sitl_stats(out / "logs" / "sitl.log")
    if sitl is not None:
        report["sitl"] = sitl
    report["clock"] = state.clocks.report(state.offsets_s, state.time_base)
    if state.topology is not None:
        report["network"] = network_report(config, state.topology, vehicles)
    write_json_atomic(out / "report.json", report, indent=1, allow_nan=False)
    os.chmod(out / "report.json", 0o644)  # a report to share (mkstemp makes it 0600)
    print_tables(console, report)
    if sitl is not None and sitl.get("setpoint_gap_max_wall_s") is not None:
        console.print(
            f"SITL: effective speed-up {sitl['effective_speedup']:.2f} of {sitl['speedup']:g}; "
            f"longest setpoint gap {sitl['setpoint_gap_max_wall_s']:.3f} s wall "
            f"({sitl['setpoint_gap_max_sim_s']:.2f} s sim{_gap_where(sitl)}); sim time held "
            f"{sitl.get('pace_held_wall_s', 0.0):.2f} s for overdue setpoints "
            f"({sitl.get('pace_holds', 0)} holds, {sitl.get('pace_timeouts', 0)} ran out)"
        )
    if "network" in report:
        net = report["network"]
        console.print(f"network: {len(net['hosts'])} hosts through {net['router']}"
                      f"{' (secured)' if net['secured'] else ''}; router refused "
                      f"{net['refused_counts'] or 'nothing'}", markup=False)
    worst = report["clock"]["max_disagreement_s"]
    if worst is not None:
        console.print(f"clocks: members disagreed by at most {worst:.3f} s "
                      f"({report['clock']['time_base']})")
    leads = [(v["clock_lead_p90_s"], v["clock_lead_max_s"]) for v in report["vehicles"].values()
             if v.get("clock_lead_p90_s") is not None]
    if leads:
        p90, most = max(p for p, _ in leads), max(m for _, m in leads)
        console.print(f"clocks: a fly's ran ahead of its autopilot by {p90:.3f} s at p90, "
                      f"{most:.3f} s at most (clock_lead_*)")
    console.print(f"report: {out / 'report.json'}   recording: {out / 'mission.rrd'}")
    return report


def _gap_where(sitl: dict[str, Any]) -> str:
    """", system 3 at 41.2 s": where the longest wall gap ended, when the SITL said."""
    at, sysid = sitl.get("setpoint_gap_max_wall_at_s"), sitl.get("setpoint_gap_max_wall_sysid")
    return "" if at is None or sysid is None else f", system {sysid} at {at:.1f} s"


_SITL_STATS_PREFIX = "SITL stats "  # the bundled SITL's last line (sim.cli.STATS_LINE_PREFIX)
_SITL_REPORT_KEYS = (
    "speedup",
    "effective_speedup",
    "min_window_speedup",
    "lag_events",
    "setpoint_gap_max_wall_s",
    "setpoint_gap_max_sim_s",
    "setpoint_gap_max_wall_at_s",
    "setpoint_gap_max_wall_sysid",
    "pace_holds",
    "pace_held_wall_s",
    "pace_timeouts",
)


def _sitl_stats(log_path: Path) -> dict[str, Any] | None:
    """What the bundled SITL measured (its last ``SITL stats {json}`` line), or None (no
    bundled SITL, or it did not get to say): the speed-up it sustained and the longest gap
    between two setpoints any vehicle received."""
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.startswith(_SITL_STATS_PREFIX):
            try:
                doc = json.loads(line[len(_SITL_STATS_PREFIX) :])
            except ValueError:
                return None
            return {k: doc.get(k) for k in _SITL_REPORT_KEYS}
    return None


def _serve_web(config: RunConfig, sup: Supervisor, console: Console) -> None:
    web_port, grpc_port = free_tcp_ports(2)
    argv = [
        rerun_cli(),
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        str(config.out_dir / "mission.rrd"),
    ]
    child = sup.start("viewer", "viewer", argv)
    proxy = f"rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
    console.print(
        f"rerun web viewer: http://127.0.0.1:{web_port}/?url={proxy}  (Ctrl-C to stop)",
        markup=False,
        soft_wrap=True,
    )
    while child.proc.poll() is None:
        time.sleep(0.5)


def run_mission(config: RunConfig, mission: Mission) -> int:
    """Fly ``mission`` as :mod:`companion.run.runner` describes; return the exit code."""
    console = Console()
    if not console.is_terminal:  # a log file or a pipe: room for the tables
        console = Console(width=120)
    err = Console(stderr=True)
    out = config.out_dir
    if config.arduplane is not None:
        try:  # before any child or thread: they all inherit the private namespace
            arduplane.enter_private_network()
        except arduplane.NamespaceError as exc:
            print(f"companion run: error: --arduplane needs a private network namespace "
                  f"(the binary binds 0.0.0.0): {exc}", file=sys.stderr)
            return 2
    _prepare_out(out)
    recording_id = f"{mission.name}-{uuid.uuid4().hex[:12]}"
    state = _RunState()
    sup = Supervisor(out / "logs")
    world: MissionLog | None = None
    with _sigterm_as_interrupt():
        try:
            urls = dict(config.connect)
            if config.netns:
                _start_network(sup, config, mission, state)
            if config.arduplane is not None:
                urls = _start_arduplanes(sup, config, mission, state)
            elif any(u.id not in urls for u in mission.uavs):
                sitl = _start_sitl(sup, config, mission, state)
                for i, u in enumerate(mission.uavs):
                    urls.setdefault(u.id, sitl[i])
                if not config.connect:
                    state.time_base = "the bundled SITL's clock (one for every vehicle)"
                if config.clock_offsets_s:
                    state.offsets_s = {
                        u.id: off
                        for u, off in zip(mission.uavs, config.clock_offsets_s, strict=True)
                    }
            world = _log_world(config, mission, recording_id)
            _start_flies(sup, config, mission, urls, recording_id, state)
            state.note("started", f"{len(mission.uavs)} fly processes, recording {recording_id}")
            try:
                _watch(config, mission, sup, state, err)
            finally:
                _end_live(err)
        except KeyboardInterrupt as exc:
            why = "SIGTERM" if isinstance(exc, _Terminated) else "Ctrl-C"
            state.reason = f"interrupted ({why})"
        except (RuntimeError, OSError) as exc:
            state.reason = str(exc)
        finally:
            with _no_interrupts():
                sup.stop(["fly"], grace_s=config.grace_s)
                sup.stop(["sensor"], grace_s=config.grace_s)
                sup.stop(["sitl"], grace_s=config.grace_s)
                sup.stop(["router"], grace_s=config.grace_s)
                if state.topology is not None:
                    state.topology.destroy()
    if state.reason is not None:
        err.print(f"companion run: {state.reason}", markup=False)
    with _no_interrupts():
        report = _finish(config, mission, state, world, console)
    if config.serve_web and (out / "mission.rrd").is_file():
        with _sigterm_as_interrupt():
            try:
                _serve_web(config, sup, console)
            except KeyboardInterrupt:
                pass
            finally:
                with _no_interrupts():
                    sup.stop(["viewer"], grace_s=3.0)
    return 0 if report["status"] == "complete" else 1
