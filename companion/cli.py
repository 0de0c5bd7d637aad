"""The ``companion`` command: a thin argparse dispatcher.

Each subcommand lives beside the code it drives and exposes ``register(subparsers)``, which
adds its parser and sets ``func`` (``args -> exit code``):

- ``plan``  (companion/plan_cmd.py)   plan a mission offline, print a summary, write JSON
- ``sitl``  (sim/cli.py)              run the bundled SITL autopilots
- ``fly``   (companion/fly.py)        one vehicle's companion process against a MAVLink link
- ``run``   (companion/runner.py)     the whole mission locally: SITL + one ``fly`` per vehicle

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

_COMMANDS = (
    "companion.plan_cmd",
    "sim.cli",
    "companion.fly",
    "companion.runner",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description="Cooperative target assignment and simultaneous intercept for UAV teams.",
    )
    parser.add_argument(
        "--log-level", default="WARNING", help="python logging level (DEBUG, INFO, WARNING...)"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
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
