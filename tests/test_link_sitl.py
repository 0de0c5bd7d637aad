"""companion.link against the bundled SITL (sim/), both flavours, over real UDP and TCP.

The reference is planned from wherever the vehicle is when the stream starts (as the
companion does): a straight leg, a 90 degree left turn at 5 deg/s (the vehicle's limit is
10 deg/s), another straight leg. Tracking is judged on the SITL's own telemetry against the
reference at the same mission time.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link import (
    EventKind,
    Flavour,
    Geodetic,
    GuidanceConfig,
    Link,
    LinkConfig,
    LinkError,
    start,
)
from companion.trajectory import Setpoint
from tests.conftest import wait_until as wait

server = pytest.importorskip("sim.server")

SPEEDUP = 10.0

SPEED_MPS = 22.0
TURN_RAD_S = math.radians(5.0)
LEG_S = 25.0
TURN_S = (math.pi / 2) / TURN_RAD_S  # 18 s




class LegTurnLeg:
    """Straight, left turn, straight, starting at the vehicle's pose on the first call."""

    def __init__(self, link: Link) -> None:
        self._link = link
        self.origin: tuple[float, float, float, float] | None = None  # t, east, north, psi
        self._lock = threading.Lock()

    def __call__(self, t_s: float) -> Setpoint | None:
        with self._lock:
            if self.origin is None:
                state = self._link.state
                if state is None:
                    return None
                self.origin = (t_s, state.east_m, state.north_m, state.course_rad)
        return self.at(t_s)

    def restart(self) -> None:
        """Plan again from where the vehicle is at the next call (the companion plans from the
        vehicle's pose once it is handed over: `Agent._starting` resets its reference after
        the take-off, which kept flying, and turning, until the hand-over)."""
        with self._lock:
            self.origin = None

    def at(self, t_abs_s: float) -> Setpoint:
        t0, e0, n0, psi0 = self.origin or (0.0, 0.0, 0.0, 0.0)
        t_s = t_abs_s - t0
        sp = self._at(t_s, e0, n0, psi0)
        return Setpoint(t_abs_s, sp.east_m, sp.north_m, sp.heading_rad, sp.speed_mps,
                  sp.turn_rate_rad_s)

    @staticmethod
    def _at(t_s: float, e0: float, n0: float, psi0: float) -> Setpoint:
        v, w = SPEED_MPS, TURN_RAD_S
        if t_s <= LEG_S:
            return Setpoint(t_s, e0 + v * t_s * math.cos(psi0), n0 + v * t_s * math.sin(psi0), psi0,
                      v, 0.0)
        e1, n1 = e0 + v * LEG_S * math.cos(psi0), n0 + v * LEG_S * math.sin(psi0)
        r = v / w
        ce, cn = e1 - r * math.sin(psi0), n1 + r * math.cos(psi0)  # centre on the left
        if t_s <= LEG_S + TURN_S:
            psi = psi0 + w * (t_s - LEG_S)
            return Setpoint(t_s, ce + r * math.sin(psi), cn - r * math.cos(psi), psi, v, w)
        psi = psi0 + math.pi / 2
        e2, n2 = ce + r * math.sin(psi), cn - r * math.cos(psi)
        d = v * (t_s - LEG_S - TURN_S)
        return Setpoint(t_s, e2 + d * math.cos(psi), n2 + d * math.sin(psi), psi, v, 0.0)


@contextmanager
def sitl(flavor: str, **overrides: float) -> Iterator[tuple[object, Link]]:
    cfg = server.SitlConfig(vehicles=1, flavor=flavor, base_port=0, tcp_base_port=0,
                            speedup=SPEEDUP, **overrides)
    p = server.default_specs(1)[0].params
    guidance = GuidanceConfig(speed_min_mps=p.speed_min_mps, speed_max_mps=p.speed_max_mps,
                              turn_rate_max_rad_s=p.turn_rate_max_rad_s)
    home = Geodetic(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
    with server.SitlServer(cfg).running() as srv:
        ep = srv.endpoints[0]
        with Link.open(ep.udp_url, ep.sysid, home=home,
                       config=LinkConfig(guidance=guidance)) as link:
            yield srv, link


def fly_and_measure(link: Link, ref: LegTurnLeg, origin_s: float,
                    until_s: float) -> list[tuple[float, float, float]]:
    """(reference t, cross-track m, along-track m) of the SITL's telemetry vs the reference."""
    out: list[tuple[float, float, float]] = []
    last_t = -math.inf
    while True:
        state = link.state
        if state is not None and state.t_s > last_t and ref.origin is not None:
            last_t = state.t_s
            sp = ref.at(state.t_s - origin_s)
            t = sp.t_s - ref.origin[0]
            de, dn = state.east_m - sp.east_m, state.north_m - sp.north_m
            c, s = math.cos(sp.heading_rad), math.sin(sp.heading_rad)
            out.append((t, -de * s + dn * c, de * c + dn * s))
            if t > until_s:
                return out
        time.sleep(0.005)


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_link_takes_off_hands_over_and_tracks_a_turning_reference_in_the_sitl(
    flavor: str,
) -> None:
    # paced, as `companion sitl` and `companion run` fly by default: a companion descheduled
    # by a busy host holds the sim clock instead of leaving the vehicle 10 s of flight a
    # wall second on a stale setpoint (unpaced, a parallel test's flight beside it put the
    # px4 flavour 38 m off in the turn)
    with sitl(flavor, pace_max_wait_wall_s=1.0) as (_srv, link):
        assert link.wait_ready(10.0) is Flavour(flavor)
        ref = LegTurnLeg(link)
        origin = link.clock.now()
        start(link, ref, altitude_m=100.0, time_origin_s=origin, timeout_s=30.0)
        # planned from the pose where the stream began (before OFFBOARD), the reference left a
        # px4 vehicle that a busy host handed over late 40 m to the side of its path, in a
        # loiter turn it flew until OFFBOARD was accepted (CI)
        ref.restart()
        samples = fly_and_measure(link, ref, origin, 2 * LEG_S + TURN_S)
        settled = [(c, a) for t, c, a in samples if t > 15.0]
        assert settled
        worst_cross = max(abs(c) for c, _ in settled)
        worst_along = max(abs(a) for _, a in settled)
        assert worst_cross < 8.0, f"cross-track up to {worst_cross:.1f} m"
        assert worst_along < 15.0, f"along-track up to {worst_along:.1f} m"
        status = link.status
        assert status is not None and status.mode == ("OFFBOARD" if flavor == "px4" else
                                                      "GUIDED")


def test_an_ardupilot_sitl_on_the_ground_takes_off_to_its_tkoff_alt_then_climbs_to_90_m() -> None:
    """The autopilot's TKOFF_ALT (50 m, its owner's setting) is not the mission's 90 m: the
    take-off ends at 50 m and GUIDED takes the vehicle on to 90 m."""
    with sitl("ardupilot") as (_srv, link):
        link.wait_ready(10.0)
        assert link.set_param("TKOFF_ALT", 50.0)  # as its owner configured it
        ref = LegTurnLeg(link)
        started = start(link, ref, altitude_m=90.0, time_origin_s=link.clock.now(),
                        timeout_s=60.0)
        assert started.took_off and started.takeoff_alt_m == pytest.approx(50.0)
        assert started.took_off_to_m is not None and 47.0 <= started.took_off_to_m <= 52.0
        assert wait(lambda: bool(link.state and link.state.altitude_rel_m >= 88.0), 20.0)
        assert link.status is not None and link.status.mode == "GUIDED"


@pytest.mark.parametrize(("flavor", "control"), [("px4", "OFFBOARD"), ("ardupilot", "GUIDED")])
def test_an_airborne_sitl_vehicle_is_adopted_without_a_take_off(flavor: str,
                                                                control: str) -> None:
    with sitl(flavor, airborne=True) as (_srv, link):
        link.wait_ready(10.0)
        ref = LegTurnLeg(link)
        started = start(link, ref, altitude_m=100.0, time_origin_s=link.clock.now(),
                        timeout_s=30.0)
        assert not started.took_off
        assert link.status is not None and link.status.mode == control


@pytest.mark.parametrize(("flavor", "loiter"), [("px4", "AUTO.LOITER"), ("ardupilot", "LOITER")])
def test_watchdog_puts_the_sitl_in_loiter_when_the_planner_stalls(flavor: str,
                                                                  loiter: str) -> None:
    # the SITL's own failsafes are pushed out of the way: the LOITER must be the link's
    with sitl(flavor, guided_timeout_s=0.0, offboard_loss_timeout_s=1000.0) as (_srv, link):
        link.wait_ready(10.0)
        ref = LegTurnLeg(link)
        planner_dead = threading.Event()

        def stalling(t_s: float) -> Setpoint | None:
            return None if planner_dead.is_set() else ref(t_s)

        start(link, stalling, altitude_m=100.0, time_origin_s=link.clock.now(),
              timeout_s=30.0)
        assert link.status is not None and link.status.mode != loiter
        planner_dead.set()
        in_loiter = wait(lambda: bool(link.status and link.status.mode == loiter), 5.0)
        events = []
        while not link.events.empty():
            events.append(link.events.get_nowait())
        assert in_loiter, f"mode {link.status and link.status.mode}, events {events}"
        assert EventKind.LOITER_COMMANDED in [e.kind for e in events]


def test_link_over_tcp_detects_the_sitl_flavour() -> None:
    cfg = server.SitlConfig(vehicles=1, flavor="ardupilot", base_port=0, tcp_base_port=0)
    with server.SitlServer(cfg).running() as srv:
        ep = srv.endpoints[0]
        with Link.open(f"tcp:127.0.0.1:{ep.tcp_port}", ep.sysid) as link:
            assert link.wait_ready(10.0) is Flavour.ARDUPILOT
            assert link.home is not None  # from the SITL's HOME_POSITION


KEY = bytes(range(7, 39))


def _signing_sitl(flavor: str = "px4") -> Any:
    if "signing_key" not in server.SitlConfig.__dataclass_fields__:
        pytest.skip("the bundled SITL has no MAVLink 2 signing yet (SitlConfig.signing_key)")
    cfg = server.SitlConfig(vehicles=1, flavor=flavor, base_port=0, tcp_base_port=None,
                            speedup=SPEEDUP, signing_key=KEY, airborne=True)
    return server.SitlServer(cfg)


def _hold(link: Link) -> Callable[[float], Setpoint | None]:
    def source(t_s: float) -> Setpoint | None:
        state = link.state
        if state is None:
            return None
        return Setpoint(t_s, state.east_m, state.north_m, state.course_rad, SPEED_MPS, 0.0)
    return source


def test_signed_link_flies_a_signed_sitl() -> None:
    with _signing_sitl().running() as srv:
        ep = srv.endpoints[0]
        with Link.open(ep.udp_url, ep.sysid, signing_key=KEY) as link:
            assert link.wait_ready(10.0) is Flavour.PX4
            link.stream(_hold(link), altitude_m=100.0, time_origin_s=link.clock.now())
            assert wait(lambda: len(srv.setpoint_arrivals_wall_s(0)) > 10, 5.0)
            assert srv.stats.signature_refused == 0


def test_a_signed_sitl_refuses_an_unsigned_setpoint() -> None:
    with _signing_sitl().running() as srv, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        ep = srv.endpoints[0]
        unsigned = mavlink2.MAVLink(None, srcSystem=ep.sysid, srcComponent=191)
        setpoint = unsigned.set_position_target_local_ned_encode(
            0, ep.sysid, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0b111000000, 100.0, 0.0, -100.0,
            20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        for _ in range(20):
            sock.sendto(bytes(setpoint.pack(unsigned)), (ep.host, ep.udp_port))
        assert wait(lambda: srv.stats.signature_refused >= 20, 5.0)
        assert srv.setpoint_arrivals_wall_s(0) == []


def test_states_missed_while_busy_are_replayed_in_order() -> None:
    """A consumer that looked away (the agent planning an epoch) gets every state it missed,
    oldest first, and they join up: consecutive states are one telemetry period apart."""
    with sitl("px4") as (_srv, link):
        link.wait_ready(10.0)
        assert wait(lambda: link.state is not None, 10.0)
        first = link.state
        assert first is not None
        time.sleep(1.0)  # busy: at speed-up SPEEDUP, SPEEDUP seconds of flight
        missed = link.states_since(first.t_s)
        latest = link.state
        assert latest is not None and missed and missed[-1].t_s <= latest.t_s
        t = np.array([s.t_s for s in missed])
        assert t[0] > first.t_s and np.all(np.diff(t) > 0.0)
        assert t[-1] - first.t_s > 0.5 * SPEEDUP  # the whole second, not just the latest
        gaps = np.diff(np.concatenate([[first.t_s], t]))
        assert gaps.max() < 5.0 * np.median(gaps), gaps.max()
        # only what came after (the telemetry runs on: a state may have arrived since)
        assert all(s.t_s > latest.t_s for s in link.states_since(latest.t_s + 1e-9))


def test_offboard_refused_without_a_stream_is_retried_at_a_paced_rate() -> None:
    """PX4 answers TEMPORARILY_REJECTED to OFFBOARD until it sees setpoints; set_mode keeps
    asking until its deadline, but a few times a second, never in a tight loop."""
    with sitl("px4", airborne=True) as (srv, link):
        assert link.wait_ready(10.0) is Flavour.PX4
        autopilot = srv.autopilots[0]
        before = autopilot.counters.commands_refused
        t0 = time.monotonic()
        with pytest.raises(LinkError, match="not reached"):
            link.set_mode("control", timeout_s=1.5)
        elapsed = time.monotonic() - t0
        refused = autopilot.counters.commands_refused - before
        assert 1.4 < elapsed < 3.0
        assert 3 <= refused <= 1 + 1.5 / 0.2, refused  # kept asking, at most every 0.2 s
