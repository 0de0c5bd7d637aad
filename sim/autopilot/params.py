"""A flavour's parameter table, as the MAVLink PARAM protocol sees it.

Contract
--------
:class:`ParamTable` holds named values (floats; integers are whole floats), each with its
MAV_PARAM_TYPE, in the order PARAM_REQUEST_LIST sends them (sorted by name; the index of
a PARAM_VALUE is the position in that order).  An *alias* is an entry of its own (listed,
read, set) that mirrors another entry times a scale: ArduPlane 4.5 renamed
``ARSPD_FBW_MIN`` to ``AIRSPEED_MIN`` and ``LIM_ROLL_CD`` (centidegrees) to
``ROLL_LIMIT_DEG``; a client of either generation reads and sets the same value.

On the wire (:meth:`ParamTable.wire_value` / :meth:`ParamTable.from_wire`) a REAL32 is its
float; an integer is either cast to float (ArduPilot's ``PARAM_ENCODE_C_CAST``) or, with
``bytewise=True`` (PX4's ``PARAM_ENCODE_BYTEWISE``), its int32 bytes reinterpreted as the
float field.
"""

from __future__ import annotations

__all__ = ["Param", "ParamTable"]

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_M = mavlink
_INT_TYPES = frozenset(
    {
        _M.MAV_PARAM_TYPE_UINT8,
        _M.MAV_PARAM_TYPE_INT8,
        _M.MAV_PARAM_TYPE_UINT16,
        _M.MAV_PARAM_TYPE_INT16,
        _M.MAV_PARAM_TYPE_UINT32,
        _M.MAV_PARAM_TYPE_INT32,
    }
)


@dataclass(frozen=True)
class Param:
    """A parameter's boot value and MAV_PARAM_TYPE (REAL32 unless said)."""

    value: float
    type: int = _M.MAV_PARAM_TYPE_REAL32


class ParamTable:
    """Named parameters with types and aliases (see the module docstring).

    Parameters
    ----------
    params : dict of str to Param
        The entries at boot.
    aliases : dict of str to (str, float, int)
        ``alias -> (entry, scale, type)``: ``alias = entry * scale``.
    bytewise : bool
        Integers travel as their int32 bytes in the float field (PX4).
    """

    def __init__(
        self,
        params: dict[str, Param],
        aliases: dict[str, tuple[str, float, int]] | None = None,
        *,
        bytewise: bool = False,
    ) -> None:
        self._values = {k: float(p.value) for k, p in params.items()}
        self._types = {k: p.type for k, p in params.items()}
        self._aliases = dict(aliases or {})
        for alias, (entry, _, kind) in self._aliases.items():
            if entry not in self._values:
                raise ValueError(f"alias {alias} of unknown parameter {entry}")
            self._types[alias] = kind
        self.bytewise = bytewise
        self._names = sorted([*self._values, *self._aliases])

    # ------------------------------------------------------------------ mapping
    def __contains__(self, name: object) -> bool:
        return name in self._values or name in self._aliases

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, name: str) -> float:
        if name in self._aliases:
            entry, scale, _ = self._aliases[name]
            return self._values[entry] * scale
        return self._values[name]

    def get(self, name: str, default: float) -> float:
        """The value of ``name``, ``default`` when there is no such parameter."""
        if name in self:
            return self[name]
        return default

    def __setitem__(self, name: str, value: float) -> None:
        if name in self._aliases:
            entry, scale, _ = self._aliases[name]
            self._values[entry] = float(value) / scale
        elif name in self._values:
            self._values[name] = float(value)
        else:
            raise KeyError(name)

    # ------------------------------------------------------------------ protocol
    def index(self, name: str) -> int:
        """Position of ``name`` in the PARAM_REQUEST_LIST order."""
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        """The name at ``index`` (None when out of range)."""
        return self._names[index] if 0 <= index < len(self._names) else None

    def type_of(self, name: str) -> int:
        """MAV_PARAM_TYPE of ``name``."""
        return self._types[name]

    def wire_value(self, name: str) -> float:
        """The PARAM_VALUE.param_value field of ``name``."""
        value = self[name]
        if self._types[name] in _INT_TYPES:
            value = float(round(value))
            if self.bytewise:
                return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
        return value

    def from_wire(self, name: str, value: float, param_type: int) -> float | None:
        """The value a PARAM_SET asks for (None: not a valid value for ``name``)."""
        if self.bytewise and self._types[name] in _INT_TYPES and param_type in _INT_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", value))[0])
        if not math.isfinite(value):
            return None
        if self._types[name] in _INT_TYPES:
            return float(round(value))
        return float(value)
