"""The bundled SITL process: many simulated autopilots on one sim clock, real sockets.

Contract
--------
Vehicle ``i`` (0-based) of a SITL process has

- MAVLink system id ``base_sysid + i``, component id 1;
- a UDP *server* socket bound to ``host:base_port + 10*i`` that replies to every peer that
  has sent it a datagram in the last ``peer_timeout_s`` seconds (wall clock), so clients
  connect the "udpout" way: pymavlink ``udpout:127.0.0.1:PORT``, MAVSDK
  ``udpout://127.0.0.1:PORT``, MAVProxy ``--master=udpout:127.0.0.1:PORT``;
- optionally a TCP server on ``host:tcp_base_port + 10*i`` (like ArduPilot's ``-I``
  instances on 5760 + 10*i): pymavlink ``tcp:127.0.0.1:PORT``, MAVSDK
  ``tcpout://127.0.0.1:PORT``.

A port of 0 asks the OS for free ports (tests); :attr:`SitlServer.endpoints` tells which.

Clock: physics runs on fixed steps of ``1 / physics_hz`` sim seconds; sim time is the only
time the autopilots know, and ``speedup`` is its *ceiling* relative to the wall clock.
Every step is computed exactly whatever the speed-up (a step is never skipped or
stretched).  When the host cannot keep up (a stall, a loaded machine), the SITL simply
runs slower: one loop iteration computes at most the steps due in ``max_burst_wall_s``
(50 ms) of wall time, with I/O polled between steps, and the rest of the lag is dropped,
so sim time lags the wall clock instead of racing to catch up (no backlog is ever flown
in a burst).  A warning is then logged and sent as STATUSTEXT (at most every 10 s of wall
time).  :class:`SitlStats` measures the *effective* speed-up: sim seconds per wall second
over the whole run (``effective_speedup``) and over windows of ``speedup_window_wall_s``
(``window_speedup``: the latest, ``min_window_speedup``: the slowest); a progress line
with them is logged every ``progress_interval_wall_s``.
Companion pacing (``pace_max_wait_wall_s`` > 0; ``companion run`` turns it on): a lockstep
with the companions, as PX4's SITL lockstep waits for its autopilot. A vehicle flying a
companion's stream (PX4 OFFBOARD, ArduPlane GUIDED) whose next setpoint is overdue, by more
than ``pace_factor`` times its usual interval (sim seconds, at least ``pace_min_gap_s``),
holds the sim clock until the setpoint comes, for at most ``pace_max_wait_wall_s`` of wall
time; past that the vehicle counts as no longer streaming (its failsafe then runs in sim
time) until a setpoint comes again.  So a companion's host stall of ``w`` wall seconds
costs the vehicle about what it would at speed-up 1, not ``w * speedup`` sim seconds of
flight on a stale setpoint.  The wall-time gaps are still measured and reported as they
were (``setpoint_gap_max_wall_s``: what a real autopilot would see at speed-up 1), and so
are the holds (``pace_holds``, ``pace_held_wall_s``, ``pace_timeouts``).
Setpoint-loss timeouts (PX4 ``COM_OF_LOSS_T``, the ArduPilot flavour's companion-stream
timeout) are never shorter than ``min_wall_timeout_s`` (0.5 s) of *wall* time, i.e. at least
``0.5 * speedup`` sim seconds, so a sped-up SITL does not fail safe on a loaded host's
scheduling hiccups (a guided timeout of 0 still disables that failsafe).
One thread, one ``selectors`` loop; garbage on a socket is counted
(:attr:`SitlServer.stats`), never raised.

Python API::

    server = SitlServer(SitlConfig(vehicles=3, base_port=0, tcp_base_port=None))
    thread = server.start()          # background thread; or server.run(stop_event)
    server.endpoints[0].udp_url      # "udpout:127.0.0.1:PORT"
    server.stop(); thread.join()

or :func:`run_sitl(config, stop_event)` which blocks until the event is set.
"""

from __future__ import annotations

__all__ = [
    "VehicleSpec",
    "SitlConfig",
    "Endpoint",
    "SitlStats",
    "SitlServer",
    "run_sitl",
    "default_specs",
]

import collections
import contextlib
import dataclasses
import logging
import math
import selectors
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.priority import (
    FLIGHT_CRITICAL_NICE,
    prioritise_this_session,
    prioritise_this_thread,
)
from sim.autopilot import Autopilot, AutopilotOptions
from sim.netns import in_netns
from sim.vehicle import VehicleParams, VehicleState

_LOG = logging.getLogger("sim.server")
_SETPOINT_IDS = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    }
)
# ArduPlane GUIDED is steered by these COMMAND_INTs (course, speed, altitude)
_GUIDED_COMMANDS = frozenset({43000, 43001, 43002})
_MAX_DATAGRAM = 1400


def _is_setpoint(msg: Any) -> bool:
    """A position setpoint, or one of ArduPlane's guided course / speed / altitude commands."""
    mid = msg.get_msgId()
    return mid in _SETPOINT_IDS or (
        mid == mavlink.MAVLINK_MSG_ID_COMMAND_INT and msg.command in _GUIDED_COMMANDS
    )


@dataclass(frozen=True)
class VehicleSpec:
    """Airframe, initial state (ENU metres from home) and optional own system id."""

    params: VehicleParams = field(default_factory=VehicleParams)
    start: VehicleState = field(default_factory=VehicleState)
    sysid: int | None = None  # None: base_sysid + index


def default_specs(n: int, params: VehicleParams | None = None) -> tuple[VehicleSpec, ...]:
    """``n`` vehicles 200 m apart on the east axis, heading north."""
    p = params or VehicleParams()
    return tuple(
        VehicleSpec(p, VehicleState(east_m=200.0 * i, heading_rad=math.pi / 2.0)) for i in range(n)
    )


@dataclass(frozen=True)
class SitlConfig:
    """Everything a SITL process needs (sim seconds unless named ``wall``)."""

    vehicles: int = 1
    flavor: str = "px4"
    base_port: int = 14550
    tcp_base_port: int | None = 5760
    base_sysid: int = 1
    speedup: float = 1.0
    physics_hz: float = 50.0
    telemetry_hz: float = 10.0
    host: str = "127.0.0.1"
    home_lat_deg: float = -35.363261
    home_lon_deg: float = 149.165230
    home_alt_m: float = 584.0
    specs: tuple[VehicleSpec, ...] = ()
    airborne: bool = False
    prearm_delay_s: float = 2.0
    guided_timeout_s: float = 3.0
    offboard_loss_timeout_s: float = 1.0
    # Setpoint-loss timeouts never shorter than this many *wall* seconds: a companion runs on
    # a host scheduled in wall time, and at speed-up S a 1 s (sim) COM_OF_LOSS_T would be
    # 1/S s of wall time, shorter than a loaded host's scheduling hiccups.
    min_wall_timeout_s: float = 0.5
    loiter_radius_m: float = 0.0
    position_noise_m: float = 0.0
    wind_east_mps: float = 0.0  # constant wind added to every vehicle's own (if any)
    wind_north_mps: float = 0.0
    signing_key: bytes | None = None  # MAVLink 2 signing: sign all, refuse unsigned
    seed: int = 0
    epoch_unix_s: float = 1767225600.0
    # seconds added to vehicle i's SYSTEM_TIME Unix time (a team whose clocks disagree, as
    # separate autopilots' do); () = none
    clock_offsets_s: tuple[float, ...] = ()
    # vehicle i's sockets are opened in network namespace netns[i] (its own host: its
    # companion runs there); () = all here
    netns: tuple[str, ...] = ()
    peer_timeout_wall_s: float = 30.0
    max_sim_time_s: float | None = None
    # one loop iteration computes at most the steps due in this much wall time; more lag
    # is dropped (the SITL runs slower, it never flies a backlog in a burst)
    max_burst_wall_s: float = 0.05
    # companion pacing (module docstring): 0 = off
    pace_max_wait_wall_s: float = 0.0
    pace_min_gap_s: float = 0.25
    pace_factor: float = 3.0
    # the ArduPilot flavour's GUIDED roll and TECS speed lags (VehicleParams time
    # constants), as real ArduPlane responds; False flies every vehicle with them at 0
    # (turn rate and speed at once)
    guided_lags: bool = True
    speedup_window_wall_s: float = 5.0  # the window of SitlStats.window_speedup
    progress_interval_wall_s: float = 30.0  # a progress line in the log (0: none)

    def vehicle_specs(self) -> tuple[VehicleSpec, ...]:
        """The specs, defaulted and checked against ``vehicles``."""
        specs = self.specs or default_specs(self.vehicles)
        if len(specs) != self.vehicles:
            raise ValueError(f"{len(specs)} vehicle specs for {self.vehicles} vehicles")
        if self.netns and len(self.netns) != self.vehicles:
            raise ValueError(f"{len(self.netns)} namespaces for {self.vehicles} vehicles")
        return specs


@dataclass(frozen=True)
class Endpoint:
    """Where vehicle ``index`` listens."""

    index: int
    sysid: int
    host: str
    udp_port: int
    tcp_port: int | None

    @property
    def udp_url(self) -> str:
        """pymavlink / MAVProxy connection string."""
        return f"udpout:{self.host}:{self.udp_port}"

    @property
    def mavsdk_url(self) -> str:
        """MAVSDK connection string (TCP if enabled, else UDP)."""
        if self.tcp_port is not None:
            return f"tcpout://{self.host}:{self.tcp_port}"
        return f"udpout://{self.host}:{self.udp_port}"

    def describe(self) -> str:
        """One human line: sysid and endpoints."""
        tcp = f"  tcp:{self.host}:{self.tcp_port}" if self.tcp_port is not None else ""
        return f"vehicle {self.index}: sysid {self.sysid}  udp:{self.host}:{self.udp_port}{tcp}"


@dataclass
class SitlStats:
    """Counters of one SITL run."""

    steps: int = 0
    datagrams_in: int = 0
    messages_in: int = 0
    bad_data: int = 0
    parse_errors: int = 0
    sent_datagrams: int = 0
    send_errors: int = 0
    signature_refused: int = 0
    wall_started_s: float = 0.0
    # the host could not keep up: loop iterations that dropped lag, the wall seconds
    # dropped in all (sim time fell behind the wall clock by that times the speed-up)
    lag_events: int = 0
    lag_dropped_wall_s: float = 0.0
    max_burst_steps: int = 0  # most physics steps computed in one loop iteration
    # measured sim seconds per wall second: whole run, latest window, slowest window
    # (None until a window has closed)
    effective_speedup: float = 0.0
    window_speedup: float | None = None
    min_window_speedup: float | None = None
    # the longest gap between two setpoints any vehicle received (position targets, or
    # ArduPilot's guided course/speed/altitude commands), in wall and in sim seconds
    setpoint_gap_max_wall_s: float = 0.0
    setpoint_gap_max_sim_s: float = 0.0
    # where the longest wall gap ended: sim time and the vehicle's system id (to match with
    # what its companion was doing then)
    setpoint_gap_max_wall_at_s: float | None = None
    setpoint_gap_max_wall_sysid: int | None = None
    # companion pacing: holds of the sim clock for an overdue setpoint, the wall seconds
    # held in all, and holds that ran out (the vehicle then counts as not streaming)
    pace_holds: int = 0
    pace_held_wall_s: float = 0.0
    pace_timeouts: int = 0

    def speed_line(self, speedup: float) -> str:
        """One human line: the effective speed-up against the nominal one."""

        def fmt(x: float | None) -> str:
            return "n/a" if x is None else f"{x:.2f}"

        return (
            f"effective speed-up {self.effective_speedup:.2f} of {speedup:g} (window "
            f"{fmt(self.window_speedup)}, slowest window {fmt(self.min_window_speedup)}), "
            f"{self.lag_events} lag events dropping {self.lag_dropped_wall_s:.2f} s of wall time"
        )

    def as_dict(self) -> dict[str, Any]:
        """The counters as plain JSON-able data (what ``sitl.json`` and ``SITL stats`` hold)."""
        return dataclasses.asdict(self)


@dataclass
class _Peer:
    parser: Any
    last_seen_wall_s: float


@dataclass
class _Vehicle:
    ap: Autopilot
    udp: socket.socket
    tcp_listen: socket.socket | None
    udp_peers: dict[tuple[str, int], _Peer] = field(default_factory=dict)
    tcp_peers: dict[socket.socket, _Peer] = field(default_factory=dict)
    setpoint_wall_s: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=100_000)
    )
    last_setpoint: tuple[float, float] | None = None  # (wall s, sim s) of the latest
    setpoint_gap_max_wall_s: float = 0.0
    setpoint_gap_max_sim_s: float = 0.0
    # companion pacing: streaming (a setpoint came since the last hold ran out), the usual
    # sim interval between setpoints (a running mean), the wall time a hold began
    streaming: bool = False
    interval_sim_s: float | None = None
    held_since_wall_s: float | None = None

    def note_setpoint(self, wall_s: float, sim_s: float) -> tuple[float, float]:
        """Count a setpoint's arrival; the gaps since the previous one (wall s, sim s)."""
        gap = (0.0, 0.0)
        if self.last_setpoint is not None:
            gap = (wall_s - self.last_setpoint[0], sim_s - self.last_setpoint[1])
            self.setpoint_gap_max_wall_s = max(self.setpoint_gap_max_wall_s, gap[0])
            self.setpoint_gap_max_sim_s = max(self.setpoint_gap_max_sim_s, gap[1])
            if self.streaming and gap[1] > 0.0:
                mean = self.interval_sim_s
                self.interval_sim_s = gap[1] if mean is None else 0.9 * mean + 0.1 * gap[1]
        self.last_setpoint = (wall_s, sim_s)
        self.streaming = True
        self.held_since_wall_s = None
        self.setpoint_wall_s.append(wall_s)
        return gap


_SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink 2 signing timestamps: 10 us since 2015-01-01


def _signing_timestamp() -> int:
    # signing timestamps are wall-clock by definition (replay protection), not sim time
    return max(int((time.time() - _SIGNING_EPOCH_UNIX_S) * 100_000), 0)


def _new_parser(key: bytes | None = None) -> Any:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    if key is not None:  # refuse unsigned and badly signed packets (they parse as BAD_DATA)
        p.signing.secret_key = key
        p.signing.allow_unsigned_callback = None
    return p


class SitlServer:
    """Many autopilots, their sockets and the sim clock (see module docstring).

    Sockets are bound in the constructor, so :attr:`endpoints` is valid at once.
    """

    def __init__(self, config: SitlConfig, *, clock: Callable[[], float] = time.monotonic):
        if config.speedup <= 0.0 or not math.isfinite(config.speedup):
            raise ValueError(f"speedup must be a positive number, got {config.speedup}")
        self.config = config
        self.clock = clock
        self.stats = SitlStats()
        self.dt_s = 1.0 / config.physics_hz
        self._k = 0
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._vehicles: list[_Vehicle] = []
        self._last_lag_report_wall = -math.inf
        # the steps due in max_burst_wall_s of wall time: the most one iteration computes
        self._max_burst_steps = max(
            1, round(config.max_burst_wall_s * config.speedup * config.physics_hz)
        )
        self._meter = _SpeedMeter(clock(), 0.0, config)
        self._closed = False
        try:
            for i, spec in enumerate(config.vehicle_specs()):
                self._vehicles.append(self._make_vehicle(i, spec))
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ set-up
    def _make_vehicle(self, i: int, spec: VehicleSpec) -> _Vehicle:
        c = self.config
        options = AutopilotOptions(
            flavor=c.flavor,
            sysid=spec.sysid if spec.sysid is not None else c.base_sysid + i,
            home_lat_deg=c.home_lat_deg,
            home_lon_deg=c.home_lon_deg,
            home_alt_m=c.home_alt_m,
            telemetry_hz=c.telemetry_hz,
            prearm_delay_s=c.prearm_delay_s,
            guided_timeout_s=(
                max(c.guided_timeout_s, c.speedup * c.min_wall_timeout_s)
                if c.guided_timeout_s > 0.0
                else 0.0  # 0 disables the SITL's companion-stream failsafe
            ),
            offboard_loss_timeout_s=max(
                c.offboard_loss_timeout_s, c.speedup * c.min_wall_timeout_s
            ),
            # the lag a stall leaves between our clock and a companion's grows with the
            # speed-up
            stamp_window_s=max(5.0, 0.3 * c.speedup),
            loiter_radius_m=c.loiter_radius_m,
            epoch_unix_s=c.epoch_unix_s + (c.clock_offsets_s[i] if c.clock_offsets_s else 0.0),
            airborne=c.airborne,
            position_noise_m=c.position_noise_m,
            noise_seed=c.seed + i,
            signing_key=c.signing_key,
        )
        params = spec.params
        if not c.guided_lags:
            params = replace(params, roll_time_constant_s=0.0, speed_time_constant_s=0.0)
        if c.wind_east_mps or c.wind_north_mps:
            params = replace(
                params,
                wind_east_mps=params.wind_east_mps + c.wind_east_mps,
                wind_north_mps=params.wind_north_mps + c.wind_north_mps,
            )
        ap = Autopilot(options, params, spec.start)
        if c.signing_key is not None:
            ap.mav.signing.timestamp = _signing_timestamp()
        with in_netns(c.netns[i] if c.netns else None):
            udp, tcp = self._open_sockets(i)
        return _Vehicle(ap, udp, tcp)

    def _open_sockets(self, i: int) -> tuple[socket.socket, socket.socket | None]:
        c = self.config
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        udp.setblocking(False)
        udp.bind((c.host, c.base_port + 10 * i if c.base_port else 0))
        self._sel.register(udp, selectors.EVENT_READ, ("udp", i))
        tcp = None
        if c.tcp_base_port is not None:
            tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            tcp.setblocking(False)
            tcp.bind((c.host, c.tcp_base_port + 10 * i if c.tcp_base_port else 0))
            tcp.listen(4)
            self._sel.register(tcp, selectors.EVENT_READ, ("listen", i))
        return udp, tcp

    # ------------------------------------------------------------------ public
    @property
    def endpoints(self) -> list[Endpoint]:
        """Sysid and bound ports of every vehicle."""
        out = []
        for i, v in enumerate(self._vehicles):
            host, port = v.udp.getsockname()[:2]
            tcp_port = v.tcp_listen.getsockname()[1] if v.tcp_listen is not None else None
            out.append(Endpoint(i, v.ap.sysid, host, port, tcp_port))
        return out

    @property
    def autopilots(self) -> list[Autopilot]:
        """The simulated autopilots (read their ``state`` / ``mode_name()`` in tests)."""
        return [v.ap for v in self._vehicles]

    @property
    def sim_time_s(self) -> float:
        """Current sim time (s since the SITL started)."""
        return self._k * self.dt_s

    def setpoint_arrivals_wall_s(self, index: int) -> list[float]:
        """Wall-clock arrival times of the position setpoints vehicle ``index`` received."""
        return list(self._vehicles[index].setpoint_wall_s)

    def start(self) -> threading.Thread:
        """Run in a daemon thread; returns it (call :meth:`stop` then ``join``)."""
        thread = threading.Thread(target=self.run, name="sitl", daemon=True)
        thread.start()
        return thread

    def stop(self) -> None:
        """Ask :meth:`run` to return (thread-safe)."""
        self._stop.set()

    @contextlib.contextmanager
    def running(self, join_timeout_s: float = 5.0) -> Iterator[SitlServer]:
        """Run in a daemon thread for the ``with`` block; then stop, join and close."""
        thread = self.start()
        try:
            yield self
        finally:
            self.stop()
            thread.join(timeout=join_timeout_s)
            self.close()

    def close(self) -> None:
        """Close every socket."""
        if self._closed:
            return
        self._closed = True
        for v in self._vehicles:
            for s in [v.udp, v.tcp_listen, *v.tcp_peers]:
                if s is not None:
                    with contextlib.suppress(KeyError, ValueError):
                        self._sel.unregister(s)
                    s.close()
        self._sel.close()

    def __enter__(self) -> SitlServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.close()

    # ------------------------------------------------------------------ loop
    def run(self, stop_event: threading.Event | None = None) -> None:
        """Run the event loop until :meth:`stop`, ``stop_event`` or ``max_sim_time_s``."""
        # an autopilot has a processor of its own: ask for priority over the planners
        # (refused without CAP_SYS_NICE; a busy host then makes the SITL run slower)
        prioritise_this_thread(FLIGHT_CRITICAL_NICE)
        prioritise_this_session(FLIGHT_CRITICAL_NICE)  # when started as a session of its own
        stop = stop_event or self._stop
        c = self.config
        max_k = None if c.max_sim_time_s is None else round(c.max_sim_time_s / self.dt_s)
        now = self.clock()
        self.stats.wall_started_s = now
        self._meter = _SpeedMeter(now, self.sim_time_s, c)
        wall0 = now - self.sim_time_s / c.speedup  # wall time at which sim time was 0
        try:
            while not (stop.is_set() or self._stop.is_set()):
                if max_k is not None and self._k >= max_k:
                    break
                wall0 = self._iterate(wall0, max_k)
        finally:
            self._meter.measure(self.clock(), self.sim_time_s, self.stats, final=True)
            if stop_event is None:
                self.close()

    def _iterate(self, wall0: float, max_k: int | None) -> float:
        """One loop iteration: the steps due (at most a bounded burst), then I/O.

        Returns the (possibly shifted) wall time of sim time 0.
        """
        c, dt = self.config, self.dt_s
        now = self.clock()
        target_k = math.floor((now - wall0) * c.speedup / dt + 1e-9)
        if max_k is not None:
            target_k = min(target_k, max_k)
        if target_k - self._k > self._max_burst_steps:
            # behind: never race to catch up; the SITL runs slower (sim time lags)
            dropped_steps = target_k - self._k - self._max_burst_steps
            wall0 += dropped_steps * dt / c.speedup
            target_k = self._k + self._max_burst_steps
            self._note_lag(now, dropped_steps * dt / c.speedup)
        held = False
        if c.pace_max_wait_wall_s > 0.0:
            limit_k = self._pace_limit_k(now)
            if limit_k is not None and target_k > max(limit_k, self._k):
                # a companion's setpoint is overdue: sim time waits for it
                held_steps = target_k - max(limit_k, self._k)
                wall0 += held_steps * dt / c.speedup
                self.stats.pace_held_wall_s += held_steps * dt / c.speedup
                target_k = max(limit_k, self._k)
                held = target_k == self._k
        burst = max(0, target_k - self._k)
        self.stats.max_burst_steps = max(self.stats.max_burst_steps, burst)
        for _ in range(burst):
            self._step()
            self._poll(0.0)
        self._meter.measure(now, self.sim_time_s, self.stats)
        next_wall = wall0 + (self._k + 1) * dt / c.speedup
        # held: wait for the setpoint (select wakes on it), a step's wall time at most
        wait = dt / c.speedup if held else next_wall - self.clock()
        self._poll(min(0.05, max(0.0, wait)))
        return wall0

    def _pace_limit_k(self, now: float) -> int | None:
        """The last step sim time may reach before a companion setpoint is overdue, or None."""
        c = self.config
        limit: int | None = None
        for v in self._vehicles:
            if not (v.streaming and v.last_setpoint and v.ap.mode.follows_companion):
                continue
            interval = v.interval_sim_s if v.interval_sim_s is not None else c.pace_min_gap_s
            due_s = v.last_setpoint[1] + max(c.pace_min_gap_s, c.pace_factor * interval)
            due_k = math.floor(due_s / self.dt_s + 1e-9)
            if due_k <= self._k:  # overdue: hold, for pace_max_wait_wall_s at most
                if v.held_since_wall_s is None:
                    v.held_since_wall_s = now
                    self.stats.pace_holds += 1
                elif now - v.held_since_wall_s > c.pace_max_wait_wall_s:
                    v.streaming = False  # gone: its failsafe runs in sim time from here
                    v.held_since_wall_s = None
                    self.stats.pace_timeouts += 1
                    continue
            limit = due_k if limit is None else min(limit, due_k)
        return limit

    def _note_lag(self, now: float, dropped_wall_s: float) -> None:
        st, c = self.stats, self.config
        st.lag_events += 1
        st.lag_dropped_wall_s += dropped_wall_s
        if now - self._last_lag_report_wall < 10.0:
            return
        self._last_lag_report_wall = now
        achieved = self.sim_time_s / max(now - st.wall_started_s, 1e-9)
        st.effective_speedup = achieved
        text = f"SITL behind: speedup {achieved:.1f} of {c.speedup:g}"
        _LOG.warning("%s (%d vehicles; %s)", text, len(self._vehicles), st.speed_line(c.speedup))
        for i, v in enumerate(self._vehicles):
            v.ap.statustext(mavlink.MAV_SEVERITY_WARNING, text)
            self._broadcast(i, v.ap.take_outbox())

    def _step(self) -> None:
        self._k += 1
        t = self._k * self.dt_s
        for i, v in enumerate(self._vehicles):
            v.ap.step(self.dt_s, t)
            out = v.ap.due(t)
            if out:
                self._broadcast(i, out)
        self.stats.steps += 1

    # ------------------------------------------------------------------ I/O
    def _poll(self, timeout: float) -> None:
        for key, _ in self._sel.select(timeout):
            kind, i = key.data
            if kind == "udp":
                self._read_udp(i)
            elif kind == "listen":
                self._accept(i)
            else:
                self._read_tcp(i, key.fileobj)  # type: ignore[arg-type]

    def _read_udp(self, i: int) -> None:
        v = self._vehicles[i]
        for _ in range(64):
            try:
                data, addr = v.udp.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.stats.send_errors += 1  # ICMP port unreachable from a dead peer
                continue
            self.stats.datagrams_in += 1
            peer = v.udp_peers.get(addr)
            if peer is None:
                peer = v.udp_peers[addr] = _Peer(_new_parser(self.config.signing_key), -math.inf)
            self._feed(i, peer, data)  # only a peer that sent valid MAVLink is served
            if peer.parser.buf_len():
                # a MAVLink packet never spans datagrams: drop a truncated tail so it
                # cannot swallow the next datagram's packets
                self.stats.bad_data += 1
                peer.parser = _new_parser(self.config.signing_key)

    def _accept(self, i: int) -> None:
        v = self._vehicles[i]
        assert v.tcp_listen is not None
        try:
            conn, _ = v.tcp_listen.accept()
        except (BlockingIOError, InterruptedError):
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        v.tcp_peers[conn] = _Peer(_new_parser(self.config.signing_key), -math.inf)
        self._sel.register(conn, selectors.EVENT_READ, ("tcp", i))

    def _read_tcp(self, i: int, conn: socket.socket) -> None:
        v = self._vehicles[i]
        try:
            data = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop_tcp(v, conn)
            return
        peer = v.tcp_peers[conn]
        self._feed(i, peer, data)

    def _drop_tcp(self, v: _Vehicle, conn: socket.socket) -> None:
        v.tcp_peers.pop(conn, None)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(conn)
        conn.close()

    def _feed(self, i: int, peer: _Peer, data: bytes) -> int:
        """Parse and handle one chunk of bytes; returns the number of valid messages."""
        v = self._vehicles[i]
        try:
            msgs = peer.parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt input even when robust
            self.stats.parse_errors += 1
            peer.parser = _new_parser(self.config.signing_key)
            return 0
        t = self.sim_time_s
        good = 0
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_data += 1
                if "signature" in str(getattr(msg, "reason", "")):
                    self.stats.signature_refused += 1
                continue
            self.stats.messages_in += 1
            if not good:
                peer.last_seen_wall_s = self.clock()  # a valid peer: served from now on
            good += 1
            if _is_setpoint(msg):
                gap_wall, gap_sim = v.note_setpoint(self.clock(), t)
                st = self.stats
                if gap_wall > st.setpoint_gap_max_wall_s:
                    st.setpoint_gap_max_wall_at_s = round(t, 3)
                    st.setpoint_gap_max_wall_sysid = v.ap.sysid
                st.setpoint_gap_max_wall_s = max(st.setpoint_gap_max_wall_s, gap_wall)
                st.setpoint_gap_max_sim_s = max(st.setpoint_gap_max_sim_s, gap_sim)
            try:
                out = v.ap.handle(msg, t)
            except Exception:  # a malformed field must never stop the SITL
                _LOG.exception("vehicle %d: error handling %s", i, msg.get_type())
                self.stats.parse_errors += 1
                continue
            if out:
                self._broadcast(i, out)
        return good

    def _broadcast(self, i: int, packets: list[bytes]) -> None:
        v = self._vehicles[i]
        now = self.clock()
        chunks = _chunk(packets)
        stale = []
        for addr, peer in v.udp_peers.items():
            if now - peer.last_seen_wall_s > self.config.peer_timeout_wall_s:
                stale.append(addr)
                continue
            for chunk in chunks:
                try:
                    v.udp.sendto(chunk, addr)
                    self.stats.sent_datagrams += 1
                except OSError:
                    self.stats.send_errors += 1
        for addr in stale:
            del v.udp_peers[addr]
        for conn in list(v.tcp_peers):  # a TCP client is served from accept (as ArduPilot)
            for chunk in chunks:
                try:
                    conn.send(chunk)
                except (BlockingIOError, InterruptedError):
                    self.stats.send_errors += 1  # slow reader: drop, like a radio would
                except OSError:
                    self._drop_tcp(v, conn)
                    break


class _SpeedMeter:
    """Measures the effective speed-up (sim s / wall s) of a run into :class:`SitlStats`.

    Whole run since ``wall0_s``; windows of ``speedup_window_wall_s``; a progress line in
    the log every ``progress_interval_wall_s`` (0: none).
    """

    def __init__(self, wall0_s: float, sim0_s: float, config: SitlConfig) -> None:
        self._wall0_s, self._sim0_s = wall0_s, sim0_s
        self._win_wall_s, self._win_sim_s = wall0_s, sim0_s
        self._window_s = config.speedup_window_wall_s
        self._progress_s = config.progress_interval_wall_s
        self._speedup = config.speedup
        self._last_progress_s = wall0_s

    def measure(self, now_s: float, sim_s: float, stats: SitlStats, *, final: bool = False) -> None:
        """Update ``stats`` at wall time ``now_s``, sim time ``sim_s``.

        ``final``: the run ends; a partial window of at least half the length counts.
        """
        if now_s > self._wall0_s:
            stats.effective_speedup = (sim_s - self._sim0_s) / (now_s - self._wall0_s)
        win = now_s - self._win_wall_s
        if win >= self._window_s or (final and win >= 0.5 * self._window_s > 0.0):
            w = (sim_s - self._win_sim_s) / win
            stats.window_speedup = w
            low = stats.min_window_speedup
            stats.min_window_speedup = w if low is None else min(low, w)
            self._win_wall_s, self._win_sim_s = now_s, sim_s
        if self._progress_s > 0.0 and now_s - self._last_progress_s >= self._progress_s:
            self._last_progress_s = now_s
            _LOG.info("SITL progress: sim %.1f s: %s", sim_s, stats.speed_line(self._speedup))


def _chunk(packets: list[bytes]) -> list[bytes]:
    """Pack MAVLink packets into datagrams of at most ~1400 bytes (whole packets only)."""
    out: list[bytes] = []
    cur: list[bytes] = []
    size = 0
    for p in packets:
        if cur and size + len(p) > _MAX_DATAGRAM:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(p)
        size += len(p)
    if cur:
        out.append(b"".join(cur))
    return out


def run_sitl(config: SitlConfig, stop_event: threading.Event) -> SitlStats:
    """Run a SITL until ``stop_event`` is set (or ``max_sim_time_s``); returns its stats."""
    server = SitlServer(config)
    try:
        server.run(stop_event)
    finally:
        server.close()
    return server.stats
