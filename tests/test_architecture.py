"""The tree's rules, read from the sources: which rooms may import what.

- the paper's blocks and the epoch pipeline are pure: no Zenoh, MAVLink, rerun, no clock;
- the companion that flies a vehicle (``companion/vehicle``, and everything below it) never
  imports the simulator: pop-ups reach it as reports, like on a real vehicle;
- the link imports downwards only: nothing in ``companion/link`` imports the sequences.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = ["planner", "assign", "intercept", "trajectory", "epoch"]
ADAPTERS = (
    "companion.vehicle",
    "companion.run",
    "companion.link",
    "companion.comms",
    "companion.log",
)
IO_LIBS = {"zenoh", "pymavlink", "rerun", "mavsdk", "socket", "serial", "subprocess"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _modules(folder: str) -> list[Path]:
    return sorted((ROOT / "companion" / folder).rglob("*.py"))


@pytest.mark.parametrize("folder", PURE)
def test_the_pure_rooms_import_no_io_library_and_no_clock(folder: str) -> None:
    for path in _modules(folder):
        roots = {name.split(".")[0] for name in _imports(path)}
        assert not roots & IO_LIBS, (path, roots & IO_LIBS)
        assert "time" not in roots or path.name == "pipeline.py", path  # timings only
        adapters = [n for n in _imports(path) if n.startswith(ADAPTERS)]
        assert not adapters, (path, adapters)


@pytest.mark.parametrize(
    "folder", ["vehicle", "epoch", "link", "comms", "planner", "assign", "intercept", "trajectory"]
)
def test_the_flying_companion_never_imports_the_simulator(folder: str) -> None:
    for path in _modules(folder):
        assert not any(n == "sim" or n.startswith("sim.") for n in _imports(path)), path


def test_nothing_below_the_vehicle_imports_the_vehicle_or_the_runner() -> None:
    for folder in ["epoch", "link", "comms", "planner", "assign", "intercept", "trajectory"]:
        for path in _modules(folder):
            bad = [n for n in _imports(path) if n.startswith(ADAPTERS[:2])]
            assert not bad, (path, bad)
