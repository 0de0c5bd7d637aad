"""Compact wire forms of what crosses between vehicles: the cost table and the team message.

Contract
--------
A telemetry radio shares some 64 kbit/s among the whole team, so the two planning payloads of
an epoch (:class:`~companion.epoch.pipeline.CostTable`, stage 1, and
:class:`~companion.epoch.pipeline.TeamMessage`, stage 3) travel in a compact form made for
one mission (every vehicle loads the same one): ids become indices into the mission's lists,
numbers become fixed-point codes. The codecs are *lossy*, on purpose and alike for everyone:
the negotiator makes every vehicle compute on the decoded payloads, its own included
(``companion.comms.negotiate``), so all members still compute the same G* and TOT*. What the
rounding changes against the full-precision numbers is measured on real random missions by
``tools/bench_comms.py --check`` (and ``tests/test_comms_radio.py``).

:class:`TableCodec` (the target manager's input, eq. 5-7)
    Targets (-1: all of the mission's) and visited targets as bit masks over the mission's
    targets, the kept target as
    an index, ``t_propose_s`` in whole microseconds. The median lengths and the median threat
    costs are each quantised over the row's own range, ``[min, max]`` of its finite entries,
    to :data:`TABLE_BITS` bits; a code of all ones is ``inf`` (unreachable). The target
    manager only sees a row through eq. (5), which normalises it by its own range (an affine
    map), so the codes alone decide G*: each entry moves by half a step at most, each
    ``mu`` by two steps at most (``2**-11``), and the range itself is sent coarsely, as
    bfloat16 rounded outwards (the
    decoded medians are within 0.4 % of the true ones; G* does not depend on it). The
    reasons of ``unreachable`` (for reports) go as the fields of their sentence.

:class:`TeamMessageCodec` (the intercept manager's input, Sec. III-C)
    TOT* is computed from the member's boundary candidates and its limits
    (:func:`~companion.epoch.pipeline.compute_team`), so that is what is sent; the
    coordination function over the first ``planner.k`` candidates is rebuilt on decoding from
    the same numbers (:func:`~companion.intercept.coordination_function`). Lengths go in
    whole decimetres (a TOT moves by at most 0.05 m / V, under 1 ms); threat costs in
    :data:`CF_THREAT_BITS` bits over their range (float32); the speed range and the orbit
    threat cost per metre as float32. The nominal speed and the orbit time ``2 pi / c`` are
    the mission's and are not sent (unless they differ from it: then exactly).

Every decode is strict: a wrong length, a stray bit, an index beyond the mission, a range
that is not one raises ``ValueError`` or a msgspec error (the negotiator counts it as
``bad_payload``).
"""

from __future__ import annotations

import math
import re
import string
import struct
from collections.abc import Callable, Iterable, Sequence

import msgspec
import numpy as np

from companion.epoch.pipeline import CostTable, TeamMessage
from companion.epoch.plan import UNREACHABLE_REASONS, Unreachable, tg_orbit_time_s
from companion.intercept import coordination_function
from companion.mission import Mission

__all__ = ["CF_THREAT_BITS", "TABLE_BITS", "RadioForms", "TableCodec", "TeamMessageCodec"]

#: Bits per median length and per median threat of a table. On 40 random missions of 20
#: vehicles and 30 targets (float32 ranges), G* from the codes differed from full precision in
#: 9 at 7 bits, 3 at 8, 4 at 9, 1 at 10, none at 11 and 12. With these codes (bfloat16
#: ranges), 59 of 60 (seeds 1-40, 100-119) give the full-precision G*; the 60th an
#: assignment that ties with it exactly at full precision (two vehicles swap targets).
TABLE_BITS = 12
#: Bits per boundary threat cost of a team message (they only pick among candidates: at 10
#: bits one team of 100 moved its TOT*, a near tie; at 12 and more none moved by 1 ms).
CF_THREAT_BITS = 14
_F32 = struct.Struct("<ff")
_BF16 = struct.Struct("<HH")


class _Reason(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True,
              omit_defaults=True):  # fmt: skip
    """An :class:`Unreachable`: the fields of its sentence (``UNREACHABLE_REASONS[code]``,
    the target's taken from where it is filed), or with ``code`` -1 the sentence itself."""

    code: int
    fields: list[str]
    threat_index: int | None = None
    threat: str | None = None


class _TableWire(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True,
                 omit_defaults=True):  # fmt: skip
    t_propose_us: int
    targets: int  # bit i: the mission's i-th target is in the table; -1: all of them
    visited: int
    committed: int  # index of the kept target, -1: none
    values: bytes  # ranges (2 bfloat16 pairs), then the length codes and the threat codes
    unreachable: dict[int, _Reason] = {}


class _TeamWire(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True,
                omit_defaults=True):  # fmt: skip
    n: int  # candidates
    flags: int  # bit 0: orbits offered; 1: orbit time, 2: nominal speed given in `exact`;
    # 3: more (the first planner.k candidates only)
    values: bytes  # float32 speed range, orbit threat, threat range; base dm; width; codes
    # (with a prefix: the prefix's threat codes, then the others' float32 range and codes)
    exact: list[float] = []
    prefix: int = 0  # candidates also sent in the member's first message (coded apart)


_ORBITS, _OWN_ORBIT, _OWN_NOMINAL, _MORE = 1, 2, 4, 8
_TEAM_HEAD = struct.Struct("<fffffIB")
_RANGE = struct.Struct("<ff")


class TableCodec:
    """:class:`CostTable` <-> its compact msgpack for ``mission`` (see the module docstring)."""

    def __init__(self, mission: Mission, bits: int = TABLE_BITS) -> None:
        if not 2 <= bits <= 32:
            raise ValueError(f"bits must be in 2..32, got {bits}")
        self.bits = bits
        self.targets = [t.id for t in mission.targets]
        self._index = {t: i for i, t in enumerate(self.targets)}

    def encode(self, table: CostTable) -> bytes:
        """The table's wire bytes (``ValueError`` for a target the mission does not have)."""
        order = sorted(range(len(table.targets)), key=lambda j: self._at(table.targets[j]))
        present = {self._at(table.targets[j]) for j in order}
        if len(present) != len(order):
            raise ValueError(f"a target appears twice in {table.targets}")
        lengths = [table.median_length_m[j] for j in order]
        threats = [table.median_threat[j] for j in order]
        ranges, codes = [], []
        for column in (lengths, threats):
            lo, hi, c = _quantise(column, self.bits, _BF16_ROUNDING)
            ranges.append(_BF16.pack(_bf16_bits(lo), _bf16_bits(hi)))
            codes.extend(c)
        wire = _TableWire(
            t_propose_us=round(table.t_propose_s * 1e6),
            targets=-1 if len(present) == len(self.targets) else _mask(present),
            visited=_mask(self._at(t) for t in table.visited),
            committed=-1 if table.committed_to is None else self._at(table.committed_to),
            values=b"".join(ranges) + _pack(codes, self.bits) if order else b"",
            unreachable={self._at(t): _reason(why, t) for t, why in table.unreachable.items()},
        )
        return msgspec.msgpack.encode(wire)

    def decode(self, data: bytes, sender: str, target: str | None = None) -> CostTable:
        """The table ``sender`` published (strict: see the module docstring)."""
        w = msgspec.msgpack.decode(data, type=_TableWire)
        n_all = len(self.targets)
        present = (1 << n_all) - 1 if w.targets == -1 else w.targets
        if present < 0 or present >> n_all or w.visited < 0 or w.visited >> n_all:
            raise ValueError("a target mask names a target beyond the mission's")
        cols = [i for i in range(n_all) if present >> i & 1]
        if not -1 <= w.committed < n_all or any(not 0 <= i < n_all for i in w.unreachable):
            raise ValueError("a target index beyond the mission's")
        m = len(cols)
        if m and len(w.values) != 2 * _BF16.size + _packed_size(2 * m, self.bits):
            raise ValueError(f"{len(w.values)} bytes of values for {m} targets")
        if not m and w.values:
            raise ValueError("values for an empty table")
        columns: list[list[float]] = [[], []]
        if m:
            codes = _unpack(w.values[2 * _BF16.size :], 2 * m, self.bits)
            for k in range(2):
                lo, hi = map(_bf16_value, _BF16.unpack_from(w.values, k * _BF16.size))
                columns[k] = _dequantise(lo, hi, codes[k * m : (k + 1) * m], self.bits)
        return CostTable(
            uav=sender,
            t_propose_s=w.t_propose_us / 1e6,
            targets=[self.targets[i] for i in cols],
            median_length_m=columns[0],
            median_threat=columns[1],
            visited=sorted(self.targets[i] for i in range(n_all) if w.visited >> i & 1),
            committed_to=None if w.committed < 0 else self.targets[w.committed],
            unreachable={
                self.targets[i]: _unreachable(r, self.targets[i])
                for i, r in sorted(w.unreachable.items())
            },
        )

    def _at(self, target: str) -> int:
        try:
            return self._index[target]
        except KeyError:
            raise ValueError(f"target {target!r} is not one of the mission's") from None


class TeamMessageCodec:
    """:class:`TeamMessage` <-> its compact msgpack for ``mission`` (see the module
    docstring); decoding rebuilds the coordination function."""

    def __init__(self, mission: Mission, threat_bits: int = CF_THREAT_BITS) -> None:
        self.mission = mission
        self.threat_bits = threat_bits

    def encode(self, msg: TeamMessage) -> bytes:
        cf, uav = msg.cf, self.mission.uav(msg.uav)
        dm = [round(x * 10.0) for x in msg.boundary_lengths_m]
        if any(x <= 0 for x in dm):
            raise ValueError("boundary lengths must be at least 0.05 m")
        if not all(math.isfinite(x) for x in msg.boundary_threats):
            raise ValueError("boundary threat costs must be finite")
        base = min(dm, default=0)
        width = max((x - base for x in dm), default=0).bit_length()
        _check_prefix(msg.prefix, len(dm), msg.more)
        # a full message's prefix is coded as its first message coded it: the same numbers
        split = msg.prefix or len(dm)
        t_lo, t_hi, t_codes = _quantise(msg.boundary_threats[:split], self.threat_bits)
        rest = b""
        if split < len(dm):
            lo2, hi2, codes2 = _quantise(msg.boundary_threats[split:], self.threat_bits)
            rest = _RANGE.pack(lo2, hi2) + _pack(codes2, self.threat_bits)
        flags, exact = (_ORBITS if cf.orbit_time_s is not None else 0) | (_MORE * msg.more), []
        if cf.orbit_time_s is not None and cf.orbit_time_s != tg_orbit_time_s(self.mission, uav):
            flags |= _OWN_ORBIT
            exact.append(cf.orbit_time_s)
        if cf.speed_nom_mps != uav.speed_nom_mps:
            flags |= _OWN_NOMINAL
            exact.append(cf.speed_nom_mps)
        head = _TEAM_HEAD.pack(cf.speed_min_mps, cf.speed_max_mps, cf.orbit_threat_per_m,
                               t_lo, t_hi, base, width)  # fmt: skip
        values = (
            head + _pack([x - base for x in dm], width) + _pack(t_codes, self.threat_bits)
            + rest
        )
        return msgspec.msgpack.encode(_TeamWire(len(dm), flags, values, exact, msg.prefix))

    def decode(self, data: bytes, sender: str, target: str | None) -> TeamMessage:
        if target is None:
            raise ValueError("a team message is decoded for its target")
        w = msgspec.msgpack.decode(data, type=_TeamWire)
        m, uav = self.mission, self.mission.uav(sender)
        if w.n < 0 or w.flags >> 4 or len(w.exact) != bin(w.flags >> 1 & 3).count("1"):
            raise ValueError(f"flags {w.flags} do not match {len(w.exact)} exact values")
        more = bool(w.flags & _MORE)
        _check_prefix(w.prefix, w.n, more)
        if w.flags & _OWN_ORBIT and not w.flags & _ORBITS:
            raise ValueError("an orbit time for a member that offers no orbits")
        if len(w.values) < _TEAM_HEAD.size:
            raise ValueError("team message values too short")
        v_lo, v_hi, q, t_lo, t_hi, base, width = _TEAM_HEAD.unpack_from(w.values)
        body = w.values[_TEAM_HEAD.size :]
        n_len = _packed_size(w.n, width)
        split, bits = w.prefix or w.n, self.threat_bits
        n_a = _packed_size(split, bits)
        n_b = _RANGE.size + _packed_size(w.n - split, bits) if split < w.n else 0
        if width > 32 or len(body) != n_len + n_a + n_b:
            raise ValueError(f"{len(body)} bytes of codes for {w.n} candidates")
        lengths = [(base + d) / 10.0 for d in _unpack(body[:n_len], w.n, width)]
        threats = _dequantise(t_lo, t_hi, _unpack(body[n_len : n_len + n_a], split, bits), bits)
        if n_b:
            lo2, hi2 = _RANGE.unpack_from(body, n_len + n_a)
            codes2 = _unpack(body[n_len + n_a + _RANGE.size :], w.n - split, bits)
            threats += _dequantise(lo2, hi2, codes2, bits)
        if not all(math.isfinite(x) for x in threats):
            raise ValueError("a boundary threat cost that is not finite")
        exact = list(w.exact)
        orbit = exact.pop(0) if w.flags & _OWN_ORBIT else tg_orbit_time_s(m, uav)
        nominal = exact.pop(0) if w.flags & _OWN_NOMINAL else uav.speed_nom_mps
        k = m.planner.k
        cf = coordination_function(
            lengths[:k], threats[:k], kappa=m.planner.kappa, speed_min_mps=v_lo,
            speed_max_mps=v_hi, speed_nom_mps=nominal,
            orbit_time_s=orbit if w.flags & _ORBITS else None, orbit_threat_per_m=q,
        )  # fmt: skip
        return TeamMessage(
            uav=sender,
            target=target,
            cf=cf,
            boundary_lengths_m=lengths,
            boundary_threats=threats,
            more=more,
            prefix=w.prefix,
        )


class RadioForms:
    """A table and a team message as every vehicle decodes them from the radio: the
    :class:`~companion.epoch.pipeline.Radio` of ``plan_epoch`` (``companion plan``)."""

    def __init__(self, mission: Mission) -> None:
        self.tables = TableCodec(mission)
        self.messages = TeamMessageCodec(mission)

    def table(self, table: CostTable) -> CostTable:
        return self.tables.decode(self.tables.encode(table), table.uav)

    def message(self, message: TeamMessage) -> TeamMessage:
        data = self.messages.encode(message)
        return self.messages.decode(data, message.uav, message.target)


# -- why a target is unreachable, by the fields of its sentence ------------------------------


def _fields(template: str) -> list[str]:
    return [f for _, f, _, _ in string.Formatter().parse(template) if f]


def _pattern(template: str) -> re.Pattern[str]:
    """A regex matching ``template``'s sentences, one group per field."""
    out = []
    for literal, name, _, _ in string.Formatter().parse(template):
        out.append(re.escape(literal))
        if name:
            out.append(f"(?P<{name}>.+?)")
    return re.compile("".join(out) + r"\Z")


_PATTERNS = [_pattern(t) for t in UNREACHABLE_REASONS]


def _reason(why: Unreachable, target: str) -> _Reason:
    """The fields of ``why``'s sentence, ``UNREACHABLE_REASONS[why.code]`` (checked by
    writing it again); else the sentence itself."""
    code = why.code
    if code is not None and 0 <= code < len(UNREACHABLE_REASONS):
        found = _PATTERNS[code].match(why.reason)
        if found is not None and found.group("target") == target:
            names = [f for f in _fields(UNREACHABLE_REASONS[code]) if f != "target"]
            r = _Reason(code, [found.group(f) for f in names], why.threat_index, why.threat)
            if _unreachable(r, target) == why:
                return r
    return _Reason(-1, [why.reason], why.threat_index, why.threat)


def _unreachable(r: _Reason, target: str) -> Unreachable:
    if r.code == -1 and len(r.fields) == 1:
        return Unreachable(reason=r.fields[0], threat_index=r.threat_index, threat=r.threat)
    if not 0 <= r.code < len(UNREACHABLE_REASONS):
        raise ValueError(f"unreachable reason code {r.code}")
    template = UNREACHABLE_REASONS[r.code]
    names = [f for f in _fields(template) if f != "target"]
    if len(r.fields) != len(names):
        raise ValueError(f"reason {r.code} has {len(names)} fields, got {len(r.fields)}")
    sentence = template.format(target=target, **dict(zip(names, r.fields, strict=True)))
    return Unreachable(reason=sentence, threat_index=r.threat_index, threat=r.threat,
                       code=r.code)


def _check_prefix(prefix: int, n: int, more: bool) -> None:
    """A full message's prefix is some of its candidates, not all; a first one has none."""
    if prefix < 0 or prefix and (prefix >= n or more):
        raise ValueError(f"a prefix of {prefix} of {n} candidates (more: {more})")


# -- fixed-point codes -----------------------------------------------------------------------


def _quantise(
    values: Sequence[float], bits: int, toward: Callable[[float, float], float] | None = None
) -> tuple[float, float, list[int]]:
    """Codes of ``values`` over their finite range ``[lo, hi]``, as float32 (or as
    ``toward`` rounds) outwards; the top code (all ones) for a value that is not finite."""
    toward = toward or _f32_toward
    x = np.asarray(values, dtype=float)
    ok = np.isfinite(x)
    top = (1 << bits) - 1
    if not ok.any():
        return 0.0, 0.0, [top] * len(x)
    lo = toward(float(x[ok].min()), -math.inf)
    hi = toward(float(x[ok].max()), math.inf)
    n = top - 1
    codes = np.full(len(x), top, dtype=np.int64)
    if hi > lo:
        codes[ok] = np.clip(np.rint((x[ok] - lo) / (hi - lo) * n), 0, n)
    else:
        codes[ok] = 0
    return lo, hi, [int(c) for c in codes]


def _dequantise(lo: float, hi: float, codes: Sequence[int], bits: int) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"[{lo}, {hi}] is not a range")
    top = (1 << bits) - 1
    step = (hi - lo) / (top - 1)
    return [math.inf if c == top else lo + c * step for c in codes]


def _f32_toward(x: float, direction: float) -> float:
    """``x`` as a float32, rounded towards ``direction`` when not exact."""
    y = np.float32(x)
    if (float(y) - x) * direction < 0 or not math.isfinite(float(y)):
        y = np.nextafter(y, np.float32(direction))
    if not math.isfinite(float(y)):
        raise ValueError(f"{x} is beyond float32")
    return float(y)


def _bf16_bits(x: float) -> int:
    """The bfloat16 (the top half of a float32) that ``x`` is exactly."""
    (bits,) = struct.unpack("<I", struct.pack("<f", x))
    if bits & 0xFFFF:
        raise ValueError(f"{x} is not a bfloat16")
    return int(bits >> 16)


def _bf16_value(bits: int) -> float:
    value: float = struct.unpack("<f", struct.pack("<I", bits << 16))[0]
    return value


def _bf16_toward(x: float, direction: float) -> float:
    """``x`` as a bfloat16 (a float32 with its low 16 bits clear), rounded towards
    ``direction`` when not exact."""
    y = _f32_toward(x, direction)
    (bits,) = struct.unpack("<I", struct.pack("<f", y))
    low = bits & 0xFFFF
    bits -= low
    value = _bf16_value(bits >> 16)
    if low and (value - y) * direction < 0:  # truncation went the wrong way: one step on
        bits += 0x10000 if (direction > 0) == (value >= 0) else -0x10000
        value = _bf16_value(bits >> 16)
    if not math.isfinite(value):
        raise ValueError(f"{x} is beyond bfloat16")
    return value


_BF16_ROUNDING = _bf16_toward


def _mask(indices: Iterable[int]) -> int:
    out = 0
    for i in indices:
        out |= 1 << i
    return out


def _packed_size(n: int, bits: int) -> int:
    return (n * bits + 7) // 8


def _pack(codes: Sequence[int], bits: int) -> bytes:
    """Codes of ``bits`` bits each, little-endian, the first in the lowest bits."""
    acc = 0
    for i, c in enumerate(codes):
        if c < 0 or c >> bits:
            raise ValueError(f"code {c} does not fit in {bits} bits")
        acc |= c << (i * bits)
    return acc.to_bytes(_packed_size(len(codes), bits), "little")


def _unpack(data: bytes, n: int, bits: int) -> list[int]:
    if len(data) != _packed_size(n, bits):
        raise ValueError(f"{len(data)} bytes for {n} codes of {bits} bits")
    acc = int.from_bytes(data, "little")
    if acc >> (n * bits):
        raise ValueError("stray bits after the last code")
    mask = (1 << bits) - 1
    return [acc >> (i * bits) & mask for i in range(n)]
