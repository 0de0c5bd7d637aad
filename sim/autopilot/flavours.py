"""The registry of autopilot flavours: name -> :class:`~sim.autopilot.base.Flavour` class.

Contract
--------
:data:`FLAVOURS` is the only place that lists the flavours; ``AutopilotOptions.flavor``,
``companion sitl --flavor`` and :data:`FLAVORS` (the names, in this order) come from it.
A new flavour is a module with a ``Flavour`` subclass and one entry here.
"""

from __future__ import annotations

__all__ = ["FLAVOURS", "FLAVORS"]

from sim.autopilot.ardupilot import ArduPlane
from sim.autopilot.base import Flavour
from sim.autopilot.px4 import Px4

FLAVOURS: dict[str, type[Flavour]] = {"ardupilot": ArduPlane, "px4": Px4}
FLAVORS: tuple[str, ...] = tuple(FLAVOURS)
