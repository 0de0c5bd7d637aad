"""Autopilot flavours: detection from HEARTBEAT and the numbers each one uses.

Contract
--------
- :func:`detect_flavour` maps a HEARTBEAT's ``autopilot`` field to a :class:`Flavour`:
  ``MAV_AUTOPILOT_ARDUPILOTMEGA`` (3) => ARDUPILOT, ``MAV_AUTOPILOT_PX4`` (12) => PX4, anything
  else => GENERIC.
- :func:`decode_param_value` reads PARAM_VALUE's float field as the flavour encodes it
  (MAVLink parameter protocol): ArduPilot C-casts every value to float; PX4 copies the bytes
  of an integer parameter into the field (bytewise), so an INT32 5 arrives as the float whose
  bit pattern is the integer 5.
- :data:`MODES` gives, per flavour, the ``(base_mode, custom_mode, custom_sub_mode)`` arguments
  of ``MAV_CMD_DO_SET_MODE`` for the modes the link needs (``control``: the mode in which the
  companion steers, ``loiter``, ``takeoff``, ``rtl``) and how a HEARTBEAT ``custom_mode`` is
  read back (:func:`mode_name`).

ArduPlane numbers (``Mode::Number``): MANUAL 0, CIRCLE 1, STABILIZE 2, AUTO 10, RTL 11,
LOITER 12, TAKEOFF 13, GUIDED 15. PX4 packs ``custom_mode = main << 16 | sub << 24`` with
main modes MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7 and AUTO sub
modes READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6. The GENERIC flavour (an autopilot
that announces ``MAV_AUTOPILOT_GENERIC`` or anything else) is driven exactly like PX4: its
mode numbers (``MAV_CMD_DO_SET_MODE`` with the custom-mode flag) and its setpoint path
(SET_POSITION_TARGET_LOCAL_NED), the most widely implemented convention.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

__all__ = [
    "MODES",
    "Flavour",
    "ModeSpec",
    "decode_param_value",
    "detect_flavour",
    "heartbeat_custom_mode",
    "mode_by_name",
    "mode_name",
]

_MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_MAV_AUTOPILOT_PX4 = 12
_CUSTOM_MODE_ENABLED = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
#: MAV_PARAM_TYPE of the integers up to 32 bits -> struct format of their low bytes.
_BYTEWISE_INTS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


class Flavour(enum.Enum):
    """Which autopilot the link talks to; decides mode numbers and the setpoint path."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    GENERIC = "generic"

    @property
    def title(self) -> str:
        """The autopilot's own spelling, for messages: ArduPilot, PX4, generic."""
        return {"ardupilot": "ArduPilot", "px4": "PX4"}.get(self.value, self.value)


@dataclass(frozen=True)
class ModeSpec:
    """One mode: the ``MAV_CMD_DO_SET_MODE`` parameters and the HEARTBEAT value it shows."""

    name: str
    base_mode: int
    custom_mode: int
    custom_sub_mode: int = 0


def _ap(name: str, number: int) -> ModeSpec:
    return ModeSpec(name, _CUSTOM_MODE_ENABLED, number)


def _px4(name: str, main: int, sub: int = 0) -> ModeSpec:
    return ModeSpec(name, _CUSTOM_MODE_ENABLED, main, sub)


_ARDUPLANE = {
    "MANUAL": _ap("MANUAL", 0),
    "CIRCLE": _ap("CIRCLE", 1),
    "STABILIZE": _ap("STABILIZE", 2),
    "FBWA": _ap("FBWA", 5),
    "AUTO": _ap("AUTO", 10),
    "RTL": _ap("RTL", 11),
    "LOITER": _ap("LOITER", 12),
    "TAKEOFF": _ap("TAKEOFF", 13),
    "GUIDED": _ap("GUIDED", 15),
    "INITIALISING": _ap("INITIALISING", 16),
}

_PX4 = {
    "MANUAL": _px4("MANUAL", 1),
    "ALTCTL": _px4("ALTCTL", 2),
    "POSCTL": _px4("POSCTL", 3),
    "AUTO.READY": _px4("AUTO.READY", 4, 1),
    "AUTO.TAKEOFF": _px4("AUTO.TAKEOFF", 4, 2),
    "AUTO.LOITER": _px4("AUTO.LOITER", 4, 3),
    "AUTO.MISSION": _px4("AUTO.MISSION", 4, 4),
    "AUTO.RTL": _px4("AUTO.RTL", 4, 5),
    "AUTO.LAND": _px4("AUTO.LAND", 4, 6),
    "ACRO": _px4("ACRO", 5),
    "OFFBOARD": _px4("OFFBOARD", 6),
    "STABILIZED": _px4("STABILIZED", 7),
}

#: Per flavour, the role of each mode the link uses -> its name in that flavour's table.
_ROLES = {
    Flavour.ARDUPILOT: {"control": "GUIDED", "loiter": "LOITER", "takeoff": "TAKEOFF",
                        "rtl": "RTL"},
    Flavour.PX4: {"control": "OFFBOARD", "loiter": "AUTO.LOITER", "takeoff": "AUTO.TAKEOFF",
                  "rtl": "AUTO.RTL"},
    Flavour.GENERIC: {"control": "OFFBOARD", "loiter": "AUTO.LOITER", "takeoff": "AUTO.TAKEOFF",
                      "rtl": "AUTO.RTL"},
}

_TABLES = {Flavour.ARDUPILOT: _ARDUPLANE, Flavour.PX4: _PX4, Flavour.GENERIC: _PX4}

#: ``MODES[flavour][role]`` -> :class:`ModeSpec`, roles: control, loiter, takeoff, rtl.
MODES: dict[Flavour, dict[str, ModeSpec]] = {
    flavour: {role: _TABLES[flavour][name] for role, name in roles.items()}
    for flavour, roles in _ROLES.items()
}


def detect_flavour(autopilot: int) -> Flavour:
    """Flavour from a HEARTBEAT ``autopilot`` field (``MAV_AUTOPILOT``)."""
    if autopilot == _MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Flavour.ARDUPILOT
    if autopilot == _MAV_AUTOPILOT_PX4:
        return Flavour.PX4
    return Flavour.GENERIC


def heartbeat_custom_mode(flavour: Flavour, spec: ModeSpec) -> int:
    """The HEARTBEAT ``custom_mode`` value that means ``spec`` for this flavour."""
    if flavour is Flavour.ARDUPILOT:
        return spec.custom_mode
    return (spec.custom_mode << 16) | (spec.custom_sub_mode << 24)


def mode_name(flavour: Flavour, custom_mode: int) -> str:
    """Readable name of a HEARTBEAT ``custom_mode`` (``"MODE(n)"`` when unknown)."""
    for spec in _TABLES[flavour].values():
        if heartbeat_custom_mode(flavour, spec) == custom_mode:
            return spec.name
    if flavour is not Flavour.ARDUPILOT:
        # PX4 reports some main modes with a zero sub mode that we list with one.
        main = (custom_mode >> 16) & 0xFF
        for spec in _TABLES[flavour].values():
            if spec.custom_mode == main and spec.custom_sub_mode == 0:
                return spec.name
    return f"MODE({custom_mode})"


def mode_by_name(flavour: Flavour, name: str) -> ModeSpec | None:
    """The flavour's mode called ``name`` (e.g. ``"LOITER"``, ``"AUTO.LOITER"``), or None."""
    return _TABLES[flavour].get(name)


def decode_param_value(flavour: Flavour, raw: float, param_type: int) -> float:
    """The value a PARAM_VALUE's ``param_value`` field stands for (see the module docstring).

    PX4 (and GENERIC, driven like PX4) integer types 1-6 (UINT8 .. INT32) are read from the
    field's bytes; every other case is the float itself.
    """
    fmt = _BYTEWISE_INTS.get(param_type)
    if flavour is Flavour.ARDUPILOT or fmt is None:
        return float(raw)
    packed = struct.pack("<f", raw)
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, packed[:size])[0])
