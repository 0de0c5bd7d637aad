"""One simulated autopilot: a common MAVLink server and one module per flavour.

Contract
--------
:class:`Autopilot` (:mod:`sim.autopilot.core`) is the part every flavour shares: HEARTBEAT,
SYS_STATUS, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE, COMMAND_ACK,
AUTOPILOT_VERSION, message intervals, the PARAM protocol, arming, mode switching; the
server (:mod:`sim.server`) feeds it messages and physics steps on the sim clock.  The
vehicle's physics is :mod:`sim.vehicle`, its guidance laws :mod:`sim.control`.

Each flavour (``AutopilotOptions.flavor``) is one module with its modes (one small class
per flight mode: ``enter``, ``update``, ``exit``, as ArduPlane's ``mode_*.cpp``), take-off
flow, failsafes, parameters and own commands:

- ``"ardupilot"``: :mod:`sim.autopilot.ardupilot` (ArduPlane, GUIDED);
- ``"px4"``: :mod:`sim.autopilot.px4` (PX4 fixed-wing, OFFBOARD).

The interface a flavour implements is :mod:`sim.autopilot.base`; the registry of names
is :mod:`sim.autopilot.flavours` (a third flavour is a new module and one line there).
"""

from sim.autopilot.ardupilot import ARDUPLANE_MODES
from sim.autopilot.core import Autopilot, AutopilotOptions, Counters
from sim.autopilot.flavours import FLAVORS, FLAVOURS
from sim.autopilot.px4 import PX4_MODES, px4_custom_mode

__all__ = [
    "ARDUPLANE_MODES",
    "PX4_MODES",
    "AutopilotOptions",
    "Autopilot",
    "px4_custom_mode",
    "FLAVORS",
    "FLAVOURS",
    "Counters",
]
