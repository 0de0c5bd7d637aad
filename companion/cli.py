"""The ``companion`` command: a thin argparse dispatcher.

Each subcommand lives beside the code it drives and exposes ``register(subparsers)``, which
adds its parser and sets ``func`` (``args -> exit code``):

- ``plan``  (companion/run/plan_cmd.py)   plan a mission offline, print a summary, write JSON
- ``sitl``  (sim/cli.py)              run the bundled SITL autopilots
- ``fly``   (companion/vehicle/fly.py)        one vehicle's companion process against a MAVLink link
- ``run``   (companion/run/runner.py)     the whole mission locally: SITL + one ``fly`` per vehicle
- ``sensor`` (companion/run/sensor.py)    the simulated pop-up sensor: reports from the states

Exit codes: 0 success, 1 runtime failure, 2 bad input (mission file, arguments).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from companion.mission import MissionError

__all__ = ["build_parser", "main"]

# name -> (module whose register(subparsers) adds the parser, one-line help)
_COMMANDS = {
    "plan": ("companion.run.plan_cmd", "plan a mission offline and print / write the plan"),
    "sitl": ("sim.cli", "run the bundled SITL autopilots"),
    "fly": ("companion.vehicle.fly", "fly one vehicle: plan, agree with the team, stream"),
    "run": ("companion.run.runner", "fly a whole mission locally: SITL + a companion each"),
    "sensor": ("companion.run.sensor", "the simulated pop-up sensor (reports over Zenoh)"),
    "router": ("companion.run.router", "the team's Zenoh router (ground station)"),
}


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The parser; only the module of the command named in ``argv`` is imported (start-up
    stays fast and ``companion plan`` never loads zenoh, pymavlink or rerun)."""
    parser = argparse.ArgumentParser(
        prog="companion",
        description="Cooperative target assignment and simultaneous intercept for UAV teams.",
    )
    parser.add_argument(
        "--log-level", default="WARNING", help="python logging level (DEBUG, INFO, WARNING...)"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = next((a for a in argv if a in _COMMANDS), None)
    for name, (module, help_text) in _COMMANDS.items():
        if name == chosen:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except MissionError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
