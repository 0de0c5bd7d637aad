"""``companion sitl``: run the bundled SITL from the shell.

``companion sitl --vehicles N [--mission M] [--speedup S] [--flavor ardupilot|px4]
[--base-port P] [--tcp-base-port P | --no-tcp] [--sysid-base N | --sysids A,B,...]
[--airborne] [--wind E,N] [--noise-m S] [--no-guided-lags] [--netns NS,NS,...]``

Prints one line per vehicle (sysid and endpoints), runs until SIGINT/SIGTERM (or
``--duration`` sim seconds) and shuts down cleanly (exit 0).  With ``--mission`` each
vehicle starts at its ``[[uav]]`` start_m / heading_deg with its altitude and speed and
turn-rate limits, and home is the mission's home.  Vehicle i is system ``N + i`` (default
1 + i) unless ``--sysids`` (or the mission's ``sysid``) names each; the autopilot's
``SYSID_THISMAV`` / ``MAV_SYS_ID`` parameter says the same.

The SITL runs at most ``--speedup`` times the wall clock (slower when the host cannot keep
up); at shutdown it prints a summary with the *effective* speed-up and a last line
``SITL stats {json}`` (:func:`sitl_stats`: ``effective_speedup``, ``min_window_speedup``,
``window_speedup``, ``lag_events``, ``lag_dropped_wall_s``, ``max_burst_steps``,
``setpoint_gaps``, ``unstamped``, ...).
"""

from __future__ import annotations

__all__ = [
    "register",
    "main",
    "config_from_args",
    "specs_from_mission",
    "sitl_stats",
    "SitlUsageError",
    "STATS_LINE_PREFIX",
]

import argparse
import json
import logging
import math
import signal
import sys
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

from sim.autopilot import FLAVORS
from sim.server import SitlConfig, SitlServer, VehicleSpec, default_specs
from sim.vehicle import VehicleParams, VehicleState

#: the shutdown line that carries :func:`sitl_stats` as JSON (for the runner's report)
STATS_LINE_PREFIX = "SITL stats "


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``sitl`` subcommand to the ``companion`` CLI's subparsers."""
    p = subparsers.add_parser(
        "sitl",
        help="run the bundled SITL autopilot(s)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(p)
    p.set_defaults(func=_run_from_args)
    return p


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--vehicles",
        type=int,
        default=None,
        help="number of vehicles (default: the mission's UAV count, else 1)",
    )
    p.add_argument("--mission", type=Path, default=None, help="mission TOML: starts, limits, home")
    p.add_argument("--speedup", type=float, default=1.0, help="sim time / wall time (default 1)")
    p.add_argument("--flavor", choices=FLAVORS, default="px4", help="autopilot to imitate")
    p.add_argument(
        "--base-port",
        type=int,
        default=14550,
        help="UDP server port of vehicle 0; vehicle i uses base + 10*i (default 14550)",
    )
    p.add_argument(
        "--tcp-base-port",
        type=int,
        default=5760,
        help="TCP server port of vehicle 0; vehicle i uses base + 10*i (default 5760)",
    )
    p.add_argument("--no-tcp", action="store_true", help="no TCP servers")
    p.add_argument(
        "--netns",
        type=lambda t: tuple(t.split(",")),
        default=(),
        metavar="NS,NS,...",
        help="open vehicle i's ports in network namespace i (one per vehicle, made by "
        "`ip netns add`; its companion runs there): separate hosts, one simulation",
    )
    p.add_argument(
        "--sysid-base",
        "--base-sysid",
        dest="base_sysid",
        type=int,
        default=1,
        help="system id of vehicle 0; vehicle i is base + i (default 1)",
    )
    p.add_argument(
        "--sysids",
        type=_sysids,
        default=None,
        metavar="ID,ID,...",
        help="one system id per vehicle, in order (instead of --sysid-base)",
    )
    p.add_argument("--physics-hz", type=float, default=50.0, help="physics rate (default 50)")
    p.add_argument("--telemetry-hz", type=float, default=10.0, help="position telemetry rate")
    p.add_argument(
        "--airborne",
        action="store_true",
        help="start armed, flying at altitude, loitering (no take-off needed)",
    )
    lags = p.add_mutually_exclusive_group()
    lags.add_argument(
        "--guided-lags",
        dest="guided_lags",
        action="store_true",
        help="ArduPilot flavour: fly GUIDED with ArduPlane's roll (0.5 s, its RLL2SRV_TCONST) "
        "and TECS speed (4 s) lags, as real ArduPlane responds (the default)",
    )
    lags.add_argument(
        "--no-guided-lags",
        dest="guided_lags",
        action="store_false",
        help="fly GUIDED turn-rate and speed commands at once (an idealised autopilot)",
    )
    p.set_defaults(guided_lags=True)
    p.add_argument(
        "--pace-wall-s",
        type=float,
        default=1.0,
        metavar="S",
        help="companion pacing: sim time waits up to S wall seconds for a streaming "
        "companion's overdue setpoint (a lockstep, as PX4 SITL's; default 1; 0 = off)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this many sim seconds")
    p.add_argument("--noise-m", type=float, default=0.0, help="reported-position noise std (m)")
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase, as the "
        "companion reads it): sign everything, refuse unsigned packets",
    )
    p.add_argument(
        "--wind",
        type=_wind,
        default=(0.0, 0.0),
        metavar="EAST,NORTH",
        help="constant wind in m/s, ENU components (default 0,0)",
    )
    p.add_argument(
        "--clock-offsets-s",
        type=_offsets,
        default=(),
        metavar="S0,S1,...",
        help="seconds added to each vehicle's SYSTEM_TIME Unix time (clocks that disagree, "
        "as separate autopilots' do; default none)",
    )


def _offsets(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated seconds") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: offsets must be finite")
    return values


class SitlUsageError(ValueError):
    """A command line that cannot be run (exit status 2)."""


def _wind(text: str) -> tuple[float, float]:
    try:
        east, north = (float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected EAST,NORTH in m/s, got {text!r}") from exc
    if not (math.isfinite(east) and math.isfinite(north)):
        raise argparse.ArgumentTypeError(f"wind must be finite, got {text!r}")
    return east, north


def _sysids(text: str) -> tuple[int, ...]:
    try:
        ids = tuple(int(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected ID,ID,... got {text!r}") from exc
    if not all(1 <= i <= 255 for i in ids) or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"system ids must be distinct, 1..255: {text!r}")
    return ids


def _checked_netns(names: tuple[str, ...], n: int) -> tuple[str, ...]:
    if names and len(names) != n:
        raise SitlUsageError(f"--netns names {len(names)} namespaces for {n} vehicles")
    return names


def specs_from_mission(mission: Any) -> tuple[VehicleSpec, ...]:
    """Vehicle specs from a loaded mission (``companion.mission.load_mission``)."""
    specs = []
    for uav in mission.uavs:
        params = VehicleParams(
            speed_min_mps=float(uav.speed_min_mps),
            speed_max_mps=float(uav.speed_max_mps),
            turn_rate_max_rad_s=math.radians(float(uav.turn_rate_max_deg_s)),
            altitude_m=float(uav.altitude_m),
            accel_max_mps2=float(getattr(uav, "accel_max_mps2", 2.0)),
        )
        east, north = (float(x) for x in uav.start_m)
        heading = math.remainder(math.pi / 2.0 - math.radians(float(uav.heading_deg)), math.tau)
        start = VehicleState(east_m=east, north_m=north, heading_rad=heading)
        specs.append(VehicleSpec(params, start, sysid=getattr(uav, "sysid", None)))
    return tuple(specs)


def _with_sysids(
    specs: tuple[VehicleSpec, ...], sysids: tuple[int, ...]
) -> tuple[VehicleSpec, ...]:
    if len(sysids) != len(specs):
        raise SitlUsageError(f"--sysids gives {len(sysids)} ids for {len(specs)} vehicles")
    return tuple(replace(s, sysid=i) for s, i in zip(specs, sysids, strict=True))


def config_from_args(args: argparse.Namespace) -> SitlConfig:
    """The :class:`SitlConfig` a parsed command line asks for."""
    specs: tuple[VehicleSpec, ...] = ()
    d = SitlConfig()
    home = (d.home_lat_deg, d.home_lon_deg, d.home_alt_m)
    if args.mission is not None:
        from companion.mission import load_mission  # lazily: sim works without the planner

        mission = load_mission(args.mission)
        specs = specs_from_mission(mission)
        h = mission.mission.home
        home = (float(h.lat_deg), float(h.lon_deg), float(h.alt_m))
        if args.vehicles is not None and args.vehicles != len(specs):
            if args.vehicles > len(specs):
                raise SitlUsageError(
                    f"--vehicles {args.vehicles} but {args.mission} has {len(specs)} UAVs"
                )
            specs = specs[: args.vehicles]
    n = len(specs) if specs else (args.vehicles or 1)
    if args.sysids is not None:
        specs = _with_sysids(specs or default_specs(n), args.sysids)
    key = None
    if args.signing_key is not None:
        from companion.link.signing import load_signing_key  # one key format for both ends

        key = load_signing_key(args.signing_key)
    return SitlConfig(
        vehicles=n,
        flavor=args.flavor,
        base_port=args.base_port,
        tcp_base_port=None if args.no_tcp else args.tcp_base_port,
        base_sysid=args.base_sysid,
        speedup=args.speedup,
        physics_hz=args.physics_hz,
        telemetry_hz=args.telemetry_hz,
        home_lat_deg=home[0],
        home_lon_deg=home[1],
        home_alt_m=home[2],
        specs=specs,
        airborne=args.airborne,
        position_noise_m=args.noise_m,
        seed=args.seed,
        max_sim_time_s=args.duration,
        wind_east_mps=args.wind[0],
        wind_north_mps=args.wind[1],
        signing_key=key,
        guided_lags=args.guided_lags,
        pace_max_wait_wall_s=max(0.0, args.pace_wall_s),
        clock_offsets_s=_checked_offsets(args.clock_offsets_s, n),
        netns=_checked_netns(args.netns, n),
    )


def _checked_offsets(offsets: tuple[float, ...], n: int) -> tuple[float, ...]:
    if offsets and len(offsets) != n:
        raise SitlUsageError(f"--clock-offsets-s: {len(offsets)} offsets for {n} vehicles")
    return offsets


def _run_from_args(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        config = config_from_args(args)
    except (SitlUsageError, ValueError) as exc:
        print(f"companion sitl: error: {exc}", file=sys.stderr)
        return 2
    try:
        server = SitlServer(config)
    except OSError as exc:
        print(f"companion sitl: cannot bind: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"companion sitl: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def _on_signal(signum: int, frame: Any) -> None:
        stop.set()

    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(
            f"SITL {config.flavor} x{len(server.endpoints)} at speed-up {config.speedup:g}, "
            f"physics {config.physics_hz:g} Hz",
            flush=True,
        )
        for ep in server.endpoints:
            print(ep.describe(), flush=True)
        server.run(stop)
    finally:
        server.close()
        for s, h in previous.items():
            signal.signal(s, h)
    _print_summary(server)
    return 0


def _print_summary(server: SitlServer) -> None:
    """The shutdown summary: human lines, then one ``SITL stats {json}`` line."""
    st = server.stats
    print(
        f"SITL stopped at sim time {server.sim_time_s:.1f} s: {st.messages_in} messages in, "
        f"{st.bad_data} bad; {st.speed_line(server.config.speedup)}",
        flush=True,
    )
    for i, ap in enumerate(server.autopilots):
        c = ap.counters
        print(
            f"vehicle {i}: {c.setpoints} setpoints ({c.setpoints_unstamped} taken on "
            f"arrival, {c.setpoints_malformed} malformed), longest gap "
            f"{c.setpoint_gap_max_s:.2f} s, {c.failsafes} failsafes; gaps > 1 s: "
            f"{c.setpoint_gaps[:20]}",
            flush=True,
        )
    print(f"{STATS_LINE_PREFIX}{json.dumps(sitl_stats(server))}", flush=True)


def sitl_stats(server: SitlServer) -> dict[str, Any]:
    """What a run of the SITL measured, as JSON-able data (``sitl.json``, ``SITL stats``).

    ``speedup`` (nominal ceiling), ``sim_time_s``, the :class:`~sim.server.SitlStats`
    counters (``effective_speedup``, ``window_speedup``, ``min_window_speedup``,
    ``lag_events``, ``lag_dropped_wall_s``, ``max_burst_steps``, ...) and per vehicle
    ``setpoint_gaps`` (sim time, gap > 1 s) and ``unstamped`` setpoint counts.
    """
    return {
        "speedup": server.config.speedup,
        "sim_time_s": server.sim_time_s,
        **server.stats.as_dict(),
        "setpoint_gaps": [ap.counters.setpoint_gaps for ap in server.autopilots],
        "unstamped": [ap.counters.setpoints_unstamped for ap in server.autopilots],
    }


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m sim.cli``)."""
    parser = argparse.ArgumentParser(
        prog="companion sitl",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(parser)
    return _run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
