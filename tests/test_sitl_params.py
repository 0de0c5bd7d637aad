"""The SITL's parameter table (sim.autopilot.params): order, aliases, wire encodings."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega

from sim.autopilot.params import Param, ParamTable

M = ardupilotmega
INT16, INT32, REAL32 = M.MAV_PARAM_TYPE_INT16, M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32


def _table(**kw: bool) -> ParamTable:
    return ParamTable(
        {"ROLL_LIMIT_DEG": Param(22.5), "SYSID": Param(3, INT32)},
        {"LIM_ROLL_CD": ("ROLL_LIMIT_DEG", 100.0, INT16)},
        **kw,
    )


def test_entries_and_aliases_are_listed_in_name_order_with_their_index():
    t = _table()
    assert list(t) == ["LIM_ROLL_CD", "ROLL_LIMIT_DEG", "SYSID"]
    assert [t.index(n) for n in t] == [0, 1, 2]
    assert t.name_at(1) == "ROLL_LIMIT_DEG" and t.name_at(3) is None and t.name_at(-1) is None


def test_an_alias_reads_its_entry_times_the_scale_and_sets_it_back():
    t = _table()
    assert t["LIM_ROLL_CD"] == pytest.approx(2250.0)
    t["LIM_ROLL_CD"] = 3000.0
    assert t["ROLL_LIMIT_DEG"] == pytest.approx(30.0)


def test_an_alias_of_an_unknown_entry_is_refused():
    with pytest.raises(ValueError, match="unknown parameter"):
        ParamTable({}, {"OLD": ("NEW", 1.0, REAL32)})


def test_integers_travel_c_cast_unless_bytewise():
    assert _table().wire_value("SYSID") == 3.0
    bits = _table(bytewise=True).wire_value("SYSID")
    assert struct.unpack("<i", struct.pack("<f", bits))[0] == 3


def test_a_bytewise_integer_set_is_decoded_from_its_bits():
    t = _table(bytewise=True)
    bits = struct.unpack("<f", struct.pack("<i", 7))[0]
    assert t.from_wire("SYSID", bits, INT32) == 7.0
    assert t.from_wire("SYSID", 7.0, REAL32) == 7.0  # a float-minded client: its value


def test_a_non_finite_value_is_not_a_value():
    assert _table().from_wire("ROLL_LIMIT_DEG", math.nan, REAL32) is None
    assert _table().from_wire("ROLL_LIMIT_DEG", math.inf, REAL32) is None
