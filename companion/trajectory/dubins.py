"""Shortest turn-radius-limited connection of two poses (Dubins paths): the TG's fallback.

Contract
--------
Input: a start pose ``(east_m, north_m, heading_rad)``, an end pose, and the minimum turn
radius ``R = V / c`` (ENU, heading in the math convention of eq. (8): ``X' = V cos psi``,
``Y' = V sin psi``). Output: the shortest of the six Dubins words (LSL, RSR, LSR, RSL, LRL,
RLR) as a list of pieces ``(turn_sign, length_m)`` with ``turn_sign`` +1 (left, u1 = +c),
-1 (right, u1 = -c) or 0 (straight).

The trajectory generator uses it only where the paper's kappa family cannot be flown: the
turn from the vehicle's current heading onto the first leg (replanning), and corners whose
legs are too short for any family member (several such corners in a row are bridged by one
Dubins path, the look-ahead of Sec. III-D).

References
----------
L. E. Dubins, "On curves of minimal length with a constraint on average curvature ...",
Amer. J. Math. 79 (1957).
"""

from __future__ import annotations

import math

__all__ = [
    "WORDS",
    "Piece",
    "dubins_lengths",
    "dubins_pieces",
    "dubins_word",
    "dubins_word_length",
    "dubins_words",
    "pieces_length_m",
    "shortest",
]

Piece = tuple[int, float]
_TWO_PI = 2.0 * math.pi
_ANGLE_EPS = 1e-12


def _ccw(angle_rad: float) -> float:
    """Angle mapped to [0, 2 pi), with values within rounding of 2 pi mapped to 0."""
    a = angle_rad % _TWO_PI
    return 0.0 if a > _TWO_PI - _ANGLE_EPS else a


def _centre(e: float, n: float, h: float, s: int, r: float) -> tuple[float, float]:
    """Centre of the turn circle of sign ``s`` at pose (e, n, h)."""
    return e - s * r * math.sin(h), n + s * r * math.cos(h)


def _heading_on_circle(ce: float, cn: float, pe: float, pn: float, s: int) -> float:
    """Heading of a vehicle turning with sign ``s`` at point p of the circle centred c."""
    return math.atan2((pe - ce) * s, -(pn - cn) * s)


def _csc(
    start: tuple[float, float, float], end: tuple[float, float, float], s1: int, s2: int, r: float
) -> list[Piece] | None:
    c1 = _centre(*start, s1, r)
    c2 = _centre(*end, s2, r)
    de, dn = c2[0] - c1[0], c2[1] - c1[1]
    dist = math.hypot(de, dn)
    if s1 == s2:
        straight = dist
        psi = math.atan2(dn, de) if dist > 0.0 else start[2]
    else:
        if dist < 2.0 * r:
            return None
        straight = math.sqrt(max(0.0, dist * dist - 4.0 * r * r))
        psi = math.atan2(dn, de) + math.atan2(2.0 * s1 * r, straight)
    a1 = _ccw(s1 * (psi - start[2]))
    a2 = _ccw(s2 * (end[2] - psi))
    return [(s1, r * a1), (0, straight), (s2, r * a2)]


def _ccc(
    start: tuple[float, float, float], end: tuple[float, float, float], s: int, r: float
) -> list[list[Piece]]:
    c1 = _centre(*start, s, r)
    c3 = _centre(*end, s, r)
    de, dn = c3[0] - c1[0], c3[1] - c1[1]
    dist = math.hypot(de, dn)
    if dist > 4.0 * r or dist == 0.0:
        return []
    half = math.sqrt(max(0.0, 4.0 * r * r - dist * dist / 4.0))
    me, mn = (c1[0] + c3[0]) / 2.0, (c1[1] + c3[1]) / 2.0
    ue, un = -dn / dist, de / dist
    out = []
    for side in (1.0, -1.0):
        cm = (me + side * half * ue, mn + side * half * un)
        t1 = ((c1[0] + cm[0]) / 2.0, (c1[1] + cm[1]) / 2.0)
        t2 = ((cm[0] + c3[0]) / 2.0, (cm[1] + c3[1]) / 2.0)
        psi1 = _heading_on_circle(c1[0], c1[1], t1[0], t1[1], s)
        psi2 = _heading_on_circle(c3[0], c3[1], t2[0], t2[1], s)
        a1 = _ccw(s * (psi1 - start[2]))
        a2 = _ccw(-s * (psi2 - psi1))
        a3 = _ccw(s * (end[2] - psi2))
        out.append([(s, r * a1), (-s, r * a2), (s, r * a3)])
    return out


def pieces_length_m(pieces: list[Piece]) -> float:
    """Total length of a list of pieces, m."""
    return sum(length for _, length in pieces)


# The eight Dubins words: (kind, first turn sign, second turn sign or CCC side).
WORDS: tuple[tuple[str, int, int], ...] = (
    ("csc", 1, 1), ("csc", -1, -1), ("csc", 1, -1), ("csc", -1, 1),
    ("ccc", 1, 0), ("ccc", 1, 1), ("ccc", -1, 0), ("ccc", -1, 1),
)


def dubins_word(start: tuple[float, float, float], end: tuple[float, float, float],
                radius_m: float, word: int) -> list[Piece] | None:
    """The Dubins path of one word (index into :data:`WORDS`), or None where it does not exist.

    Non-shortest words serve bridges that must be *longer* than the shortest path.
    """
    kind, a, b = WORDS[word]
    if kind == "csc":
        return _csc(start, end, a, b, radius_m)
    both = _ccc(start, end, a, radius_m)
    return both[b] if both else None


def dubins_pieces(start: tuple[float, float, float], end: tuple[float, float, float],
                  radius_m: float) -> list[Piece]:
    """The shortest Dubins path from pose ``start`` to pose ``end``.

    Parameters
    ----------
    start, end : (east_m, north_m, heading_rad)
        Poses in ENU metres, heading in the ENU math convention.
    radius_m : float
        Minimum turn radius, > 0.

    Returns
    -------
    list of (turn_sign, length_m)
        Three pieces (some possibly of zero length).

    Examples
    --------
    >>> p = dubins_pieces((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), 1.0)
    >>> [round(length, 9) for _, length in p]
    [0.0, 10.0, 0.0]
    """
    return shortest(dubins_words(start, end, radius_m))


def dubins_words(start: tuple[float, float, float], end: tuple[float, float, float],
                 radius_m: float) -> list[list[Piece] | None]:
    """Every word's path (:func:`dubins_word` of each index of :data:`WORDS`, in order)."""
    words = [_csc(start, end, a, b, radius_m) for kind, a, b in WORDS if kind == "csc"]
    for s in (1, -1):  # each CCC pair (both sides of one turn sign) solved once
        words.extend(_ccc(start, end, s, radius_m) or [None, None])
    return words


def shortest(words: list[list[Piece] | None]) -> list[Piece]:
    """The shortest of the words that exist (the first of equals)."""
    return min((w for w in words if w is not None), key=pieces_length_m)


def dubins_lengths(start: tuple[float, float, float], end: tuple[float, float, float],
                   radius_m: float) -> list[float]:
    """Every word's length (``inf`` where it does not exist), in the order of :data:`WORDS`.

    Exactly ``pieces_length_m`` of :func:`dubins_words`' paths (the same operations in the
    same order), without building them: the TG's bridge searches compare lengths many times
    for each path they keep.
    """
    r = radius_m
    se, sn, sh = start
    ee, en, eh = end
    rs0, rc0 = r * math.sin(sh), r * math.cos(sh)
    rs1, rc1 = r * math.sin(eh), r * math.cos(eh)
    # turn circles of sign +1 (left) and -1 (right) at each pose (as _centre computes them)
    l0e, l0n, r0e, r0n = se - rs0, sn + rc0, se + rs0, sn - rc0
    l1e, l1n, r1e, r1n = ee - rs1, en + rc1, ee + rs1, en - rc1
    out = [
        _csc_length(l0e, l0n, l1e, l1n, sh, eh, 1, 1, r),
        _csc_length(r0e, r0n, r1e, r1n, sh, eh, -1, -1, r),
        _csc_length(l0e, l0n, r1e, r1n, sh, eh, 1, -1, r),
        _csc_length(r0e, r0n, l1e, l1n, sh, eh, -1, 1, r),
    ]
    out.extend(_ccc_lengths(l0e, l0n, l1e, l1n, sh, eh, 1, r))
    out.extend(_ccc_lengths(r0e, r0n, r1e, r1n, sh, eh, -1, r))
    return out


def dubins_word_length(start: tuple[float, float, float], end: tuple[float, float, float],
                       radius_m: float, word: int) -> float:
    """The length of :func:`dubins_word` (``inf`` where the word does not exist)."""
    kind, a, b = WORDS[word]
    r = radius_m
    c1 = _centre(*start, a, r)
    if kind == "csc":
        c2 = _centre(*end, b, r)
        return _csc_length(c1[0], c1[1], c2[0], c2[1], start[2], end[2], a, b, r)
    c3 = _centre(*end, a, r)
    return _ccc_lengths(c1[0], c1[1], c3[0], c3[1], start[2], end[2], a, r)[b]


def _csc_length(c1e: float, c1n: float, c2e: float, c2n: float, h0: float, h1: float,
                s1: int, s2: int, r: float) -> float:
    """:func:`_csc`'s length from its circles' centres (``inf``: no such word)."""
    de, dn = c2e - c1e, c2n - c1n
    dist = math.hypot(de, dn)
    if s1 == s2:
        straight = dist
        psi = math.atan2(dn, de) if dist > 0.0 else h0
    else:
        if dist < 2.0 * r:
            return math.inf
        straight = math.sqrt(max(0.0, dist * dist - 4.0 * r * r))
        psi = math.atan2(dn, de) + math.atan2(2.0 * s1 * r, straight)
    return r * _ccw(s1 * (psi - h0)) + straight + r * _ccw(s2 * (h1 - psi))


def _ccc_lengths(c1e: float, c1n: float, c3e: float, c3n: float, h0: float, h1: float,
                 s: int, r: float) -> tuple[float, float]:
    """:func:`_ccc`'s two lengths from the end circles' centres (``inf``: no such word)."""
    de, dn = c3e - c1e, c3n - c1n
    dist = math.hypot(de, dn)
    if dist > 4.0 * r or dist == 0.0:
        return math.inf, math.inf
    half = math.sqrt(max(0.0, 4.0 * r * r - dist * dist / 4.0))
    me, mn = (c1e + c3e) / 2.0, (c1n + c3n) / 2.0
    ue, un = -dn / dist, de / dist
    out = []
    for side in (1.0, -1.0):
        cme, cmn = me + side * half * ue, mn + side * half * un
        t1e, t1n = (c1e + cme) / 2.0, (c1n + cmn) / 2.0
        t2e, t2n = (cme + c3e) / 2.0, (cmn + c3n) / 2.0
        psi1 = math.atan2((t1e - c1e) * s, -(t1n - c1n) * s)
        psi2 = math.atan2((t2e - c3e) * s, -(t2n - c3n) * s)
        out.append(r * _ccw(s * (psi1 - h0)) + r * _ccw(-s * (psi2 - psi1))
                   + r * _ccw(s * (h1 - psi2)))
    return out[0], out[1]
