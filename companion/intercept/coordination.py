"""Coordination functions of one vehicle (Beard et al. 2002, Sec. III-C, Fig. 8).

Contract
--------
Inputs: the ``k`` candidate paths of one vehicle to its assigned target, given as their lengths
``L`` (m) and threat costs ``Jt`` (the planner's eq. (1) unit, m), the vehicle's speed range
``[V_min, V_max]`` (m/s), the nominal speed ``V_nom`` at which ``Jt`` was computed, and the
weight ``kappa`` of eq. (3).

**TOT is measured to the target's radar boundary**: the caller passes lengths (and threat costs)
of paths already truncated where they first enter the target's radar circle
(``companion.geometry.truncate_at_circle`` then ``companion.planner.polyline_threat_cost``).
TOTs are durations in seconds from the vehicle's plan start; the caller adds the epoch's start.

Model (one candidate flown at constant speed ``V``)::

    TOT = L / V,              TOT in [L / V_max, L / V_min]
    J   = kappa * L + (1 - kappa) * Jt * V_nom / V
        = kappa * L + (1 - kappa) * Jt * V_nom * TOT / L        (linear in TOT)

so each candidate is one line segment in the (TOT, J) plane (the paper's Fig. 8: "each candidate
path produces a line segment"). The coordination function is the lower envelope of those
segments, computed exactly (up to a relative tie tolerance of 1e-9) as a piecewise-linear
function whose breakpoints are where segments cross, start or end; the feasible TOT set
``S_TOT`` is the union of the segments' ranges (gaps are possible). Each piece remembers the
candidate (and orbit count) that realises the envelope there, so once TOT* is agreed the path and
speed are a look-up (the paper: "the best path for a specified TOT was determined when the
coordination function was computed").

Loiter orbits (beyond the paper)
--------------------------------
With ``max_orbits > 0`` and ``orbit_time_s = 2 pi / c`` (c: the trajectory generator's turn
rate), each candidate also gets variants that fly ``n = 1..max_orbits`` full loiter circles at the
START of the path at the same constant speed ``V``. A full circle takes exactly ``2 pi / c``
seconds whatever ``V`` is (its length is ``2 pi V / c``), so the variant's TOT range is the
candidate's shifted by ``n * orbit_time_s``. Its cost, with ``s = TOT - n * orbit_time_s`` the
time on the path and ``V = L / s``::

    J_n = kappa * (L + n * 2 pi V / c) + (1 - kappa) * Jt * V_nom / V
          + (1 - kappa) * q * n * 2 pi V_nom / c

where ``q`` (``orbit_threat_per_m``, default 0) is a caller-given threat cost per metre of orbit
flown at ``V_nom``; like ``Jt`` it is an exposure, so it scales with the time spent, which is
fixed for an orbit: that term is a constant. The length term ``kappa * n * orbit_time_s * L / s``
makes the variant convex and nonlinear in TOT. It is represented by chords (small linear
segments) whose breakpoints are uniform in ``s ** -0.5``: the chord error of ``A / s`` on
``[p, q]`` is exactly ``A (p ** -0.5 - q ** -0.5) ** 2``, so the chords are never below the true
cost and never more than ``orbit_cost_tol`` above it; the bound actually reached is stored in
``max_error``. The JSON form ``[[tot_lo_s, tot_hi_s, cost_at_lo, cost_at_hi], ...]`` therefore
stays a faithful piecewise-linear function (exact at every breakpoint).
"""

from __future__ import annotations

__all__ = [
    "CoordinationFunction",
    "coordination_function",
    "segment_cost",
]

import math

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

Segment = tuple[float, float, float, float]
Interval = tuple[float, float]

_TIE_REL = 1e-9


class CoordinationFunction(msgspec.Struct, frozen=True, kw_only=True):
    """A vehicle's coordination function: cost of achieving a TOT, and which path achieves it.

    Plain data only (lists, floats, ints) so it crosses the network with ``msgspec.msgpack``
    and prints as JSON; it carries no version field (the comms layer wraps it in its own
    versioned envelope). Built by :func:`coordination_function`; validated on construction and
    on decoding.

    Attributes
    ----------
    segments : list of (tot_lo_s, tot_hi_s, cost_at_lo, cost_at_hi)
        Pieces of the lower envelope, sorted by TOT, non-overlapping (adjacent pieces may share
        an endpoint; a jump is possible there). Linear in between.
    segment_candidate : list of int
        Index (into ``lengths_m``) of the candidate path that realises each piece.
    segment_orbits : list of int
        Number of loiter orbits flown at the start of the path on each piece (0 = none).
    feasible_s : list of (tot_lo_s, tot_hi_s)
        ``S_TOT``: the union of the pieces' ranges as disjoint sorted closed intervals.
    lengths_m, threat_costs : list of float
        The candidates as given (length and threat cost to the radar boundary).
    speed_min_mps, speed_max_mps, speed_nom_mps, kappa : float
        The inputs of the model.
    orbit_time_s : float or None
        Duration of one loiter circle, ``2 pi / c``; None when orbits are not offered.
    max_orbits : int
        Largest orbit count offered.
    orbit_threat_per_m : float
        Threat cost per metre of orbit at the nominal speed.
    max_error : float
        Upper bound of (piece value - true cost) over every piece; 0 without orbits.
    """

    segments: list[Segment]
    segment_candidate: list[int]
    segment_orbits: list[int]
    feasible_s: list[Interval]
    lengths_m: list[float]
    threat_costs: list[float]
    speed_min_mps: float
    speed_max_mps: float
    speed_nom_mps: float
    kappa: float
    orbit_time_s: float | None = None
    max_orbits: int = 0
    orbit_threat_per_m: float = 0.0
    max_error: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.segments)
        if len(self.segment_candidate) != n or len(self.segment_orbits) != n:
            raise ValueError("segments, segment_candidate and segment_orbits differ in length")
        if len(self.lengths_m) != len(self.threat_costs):
            raise ValueError("lengths_m and threat_costs differ in length")
        k = len(self.lengths_m)
        prev_hi = -math.inf
        for (lo, hi, c_lo, c_hi), cand, orb in zip(
            self.segments, self.segment_candidate, self.segment_orbits, strict=True
        ):
            if not all(math.isfinite(x) for x in (lo, hi, c_lo, c_hi)):
                raise ValueError(f"non-finite segment {(lo, hi, c_lo, c_hi)}")
            if not prev_hi <= lo <= hi:
                raise ValueError(f"segments not sorted and disjoint at tot_lo_s={lo}")
            if not 0 <= cand < k or not 0 <= orb <= self.max_orbits:
                raise ValueError(f"segment refers to candidate {cand}, orbits {orb}")
            prev_hi = hi
        if not 0.0 < self.speed_min_mps < self.speed_max_mps:
            raise ValueError("need 0 < speed_min_mps < speed_max_mps")
        if self.max_orbits > 0 and not (self.orbit_time_s and self.orbit_time_s > 0.0):
            raise ValueError("max_orbits > 0 needs a positive orbit_time_s")

    def to_plain(self) -> dict[str, object]:
        """The function as JSON-ready builtins (dicts, lists, floats, ints)."""
        plain: dict[str, object] = msgspec.to_builtins(self)
        return plain

    @classmethod
    def from_plain(cls, plain: object) -> CoordinationFunction:
        """Inverse of :meth:`to_plain` (validates; raises ``msgspec.ValidationError``)."""
        return msgspec.convert(plain, cls)

    def evaluate(self, tot_s: ArrayLike) -> NDArray[np.float64]:
        """Envelope value at each TOT (``+inf`` outside ``S_TOT``); min of pieces at a joint."""
        t = np.atleast_1d(np.asarray(tot_s, dtype=float))
        seg = np.asarray(self.segments, dtype=float).reshape(-1, 4)
        return _evaluate_pieces(seg, t)


def segment_cost(
    length_m: float,
    threat_cost: float,
    tot_s: ArrayLike,
    *,
    orbits: int,
    speed_nom_mps: float,
    kappa: float,
    orbit_time_s: float | None = None,
    orbit_threat_per_m: float = 0.0,
) -> NDArray[np.float64]:
    """True cost of one candidate (with ``orbits`` loiter circles) reaching the boundary at TOT.

    No speed-range check: the caller passes TOTs inside the candidate's range.
    """
    t = np.asarray(tot_s, dtype=float)
    tau = (orbit_time_s or 0.0) * orbits
    path_time_s = t - tau
    speed = length_m / path_time_s
    cost = kappa * length_m + (1.0 - kappa) * threat_cost * speed_nom_mps / speed
    if orbits:
        cost = cost + kappa * tau * speed + (1.0 - kappa) * orbit_threat_per_m * tau * speed_nom_mps
    return np.asarray(cost, dtype=float)


def coordination_function(
    lengths_m: ArrayLike,
    threat_costs: ArrayLike,
    *,
    speed_min_mps: float,
    speed_max_mps: float,
    speed_nom_mps: float,
    kappa: float,
    orbit_time_s: float | None = None,
    max_orbits: int = 0,
    orbit_threat_per_m: float = 0.0,
    orbit_cost_tol: float = 1.0,
    min_orbits: int = 0,
) -> CoordinationFunction:
    """Build a vehicle's coordination function from its candidate paths.

    Parameters
    ----------
    lengths_m : (k,) array_like
        Candidate path lengths to the target's radar boundary, m (> 0). ``k = 0`` gives an
        empty function (no feasible TOT).
    threat_costs : (k,) array_like
        Their threat costs (eq. (1) summed along the truncated path; >= 0), at ``speed_nom_mps``.
    speed_min_mps, speed_max_mps : float
        Speed range, ``0 < min < max``.
    speed_nom_mps : float
        Speed at which ``threat_costs`` hold (exposure scales with ``V_nom / V``).
    kappa : float
        Length weight in ``[0, 1]`` (eq. (3)).
    orbit_time_s : float, optional
        ``2 pi / c``, duration of one loiter circle; required when ``max_orbits > 0``.
    max_orbits : int
        Offer variants with ``1..max_orbits`` loiter circles at the start (see module doc).
    orbit_threat_per_m : float
        Threat cost per metre of loiter orbit at ``V_nom`` (0: the start is safe).
    orbit_cost_tol : float
        Largest allowed chord error of an orbit variant's cost (same unit as the cost).
    min_orbits : int
        Offer only the variants with ``min_orbits..max_orbits`` circles (the candidates as
        they are, no circle, only when 0): a team whose members' feasible sets lie far apart
        needs many circles of one member and none of the few (see
        :func:`companion.intercept.plan_team`).

    Returns
    -------
    CoordinationFunction

    Raises
    ------
    ValueError
        On shapes, non-finite or out-of-range inputs.

    Notes
    -----
    The envelope is a kinetic sweep over TOT: at each event (a segment starts, ends, or crosses
    the current minimum from above) the minimum is re-picked. Each step is one vectorised pass
    over the ``n`` segments, so the cost is O(n * events).

    Examples
    --------
    >>> cf = coordination_function([30000.0, 33000.0], [900.0, 400.0], speed_min_mps=100.0,
    ...     speed_max_mps=150.0, speed_nom_mps=125.0, kappa=0.25)
    >>> cf.feasible_s
    [(200.0, 330.0)]
    >>> cf.segment_candidate
    [0, 1]
    """
    L = np.asarray(lengths_m, dtype=float).reshape(-1)
    Jt = np.asarray(threat_costs, dtype=float).reshape(-1)
    _check_inputs(L, Jt, speed_min_mps, speed_max_mps, speed_nom_mps, kappa, orbit_cost_tol)
    if max_orbits < 0:
        raise ValueError("max_orbits must be >= 0")
    if not 0 <= min_orbits <= max(max_orbits, 0):
        raise ValueError(f"need 0 <= min_orbits <= max_orbits, got {min_orbits}, {max_orbits}")
    if max_orbits > 0 and not (orbit_time_s is not None and orbit_time_s > 0.0):
        raise ValueError("max_orbits > 0 needs a positive orbit_time_s")
    segs, cand, orbs, err = _candidate_segments(
        L,
        Jt,
        speed_min_mps,
        speed_max_mps,
        speed_nom_mps,
        kappa,
        orbit_time_s,
        max_orbits,
        orbit_threat_per_m,
        orbit_cost_tol,
        min_orbits,
    )
    pieces, which = _lower_envelope(segs, cand, orbs)
    return CoordinationFunction(
        segments=[tuple(map(float, p)) for p in pieces],  # type: ignore[misc]
        segment_candidate=[int(cand[w]) for w in which],
        segment_orbits=[int(orbs[w]) for w in which],
        feasible_s=_union(pieces),
        lengths_m=[float(x) for x in L],
        threat_costs=[float(x) for x in Jt],
        speed_min_mps=float(speed_min_mps),
        speed_max_mps=float(speed_max_mps),
        speed_nom_mps=float(speed_nom_mps),
        kappa=float(kappa),
        orbit_time_s=None if orbit_time_s is None else float(orbit_time_s),
        max_orbits=int(max_orbits),
        orbit_threat_per_m=float(orbit_threat_per_m),
        max_error=float(err),
    )


def _check_inputs(
    L: NDArray[np.float64],
    Jt: NDArray[np.float64],
    v_min: float,
    v_max: float,
    v_nom: float,
    kappa: float,
    tol: float,
) -> None:
    if L.shape != Jt.shape:
        raise ValueError(f"lengths_m {L.shape} and threat_costs {Jt.shape} differ in shape")
    if not (np.all(np.isfinite(L)) and np.all(L > 0.0)):
        raise ValueError("lengths_m must be finite and > 0")
    if not (np.all(np.isfinite(Jt)) and np.all(Jt >= 0.0)):
        raise ValueError("threat_costs must be finite and >= 0")
    if not 0.0 < v_min < v_max < math.inf:
        raise ValueError(f"need 0 < speed_min_mps < speed_max_mps, got {v_min}, {v_max}")
    if not 0.0 < v_nom < math.inf:
        raise ValueError(f"speed_nom_mps must be > 0, got {v_nom}")
    if not 0.0 <= kappa <= 1.0:
        raise ValueError(f"kappa must be in [0, 1], got {kappa}")
    if not tol > 0.0:
        raise ValueError("orbit_cost_tol must be > 0")


def _candidate_segments(
    L: NDArray[np.float64],
    Jt: NDArray[np.float64],
    v_min: float,
    v_max: float,
    v_nom: float,
    kappa: float,
    orbit_time_s: float | None,
    max_orbits: int,
    q: float,
    tol: float,
    min_orbits: int = 0,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64], float]:
    """All segments ``(t0, t1, c0, c1)`` with their candidate index and orbit count."""
    t0 = L / v_max
    t1 = L / v_min
    slope = (1.0 - kappa) * Jt * v_nom / L
    base = kappa * L
    rows = [np.column_stack([t0, t1, base + slope * t0, base + slope * t1])]
    cands = [np.arange(L.size)]
    orbs = [np.zeros(L.size, dtype=np.int64)]
    if min_orbits > 0:  # only the loiter variants
        rows, cands, orbs = [np.zeros((0, 4))], [np.zeros(0, dtype=np.int64)], [cands[0][:0]]
    err = 0.0
    orbits = np.arange(max(1, min_orbits), max_orbits + 1)
    if orbits.size and L.size:
        seg, err = _loiter_segments(t0, t1, L, base, slope, kappa, orbit_time_s, orbits, q,
                                    v_nom, tol)  # fmt: skip
        rows.append(seg[0])
        cands.append(seg[1])
        orbs.append(seg[2])
    return (
        np.concatenate(rows).reshape(-1, 4),
        np.concatenate(cands).astype(np.int64),
        np.concatenate(orbs).astype(np.int64),
        err,
    )


def _loiter_segments(
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    L: NDArray[np.float64],
    base: NDArray[np.float64],
    slope: NDArray[np.float64],
    kappa: float,
    orbit_time_s: float | None,
    orbits: NDArray[np.int64],
    q: float,
    v_nom: float,
    tol: float,
) -> tuple[tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]], float]:
    """The loiter variants' chords, every (orbit count, candidate) at once, orbit-major.

    Variant ``(n, i)`` flies ``n`` orbits of ``tau = n T`` seconds more: its cost at the
    speed-time ``s`` has the orbit's length term ``a / s`` (``a = kappa tau L_i``), cut into
    ``m`` chords evenly spaced in ``u = s**-0.5`` (``m`` from the chord tolerance). The same
    operations, element by element, as one ``np.linspace`` per variant (``j * step + start``,
    the end set to ``stop``), so the same numbers; returns ``(rows (M, 4), candidate index,
    orbit count)`` and the largest chord error.

    Only correctly rounded operations (``+ - * /`` and ``sqrt``): ``s**-0.5`` is
    ``1 / sqrt(s)`` and ``u**-2`` is ``1 / (u u)``. Every member builds its team mates'
    variants (``team_plan``'s adaptive k) and the team agrees on the digest of the result,
    so the numbers must not depend on the computer: numpy's ``power`` on an array takes
    AVX-512 code (SVML) where the CPU has it and the C library's ``pow`` where it does not,
    and the two differ in the last bit for about one value in twenty."""
    tau = orbits * float(orbit_time_s or 0.0)
    const = (1.0 - kappa) * q * tau * v_nom
    a = (kappa * tau)[:, None] * L[None, :]  # kappa * tau * L_i, as the scalar product
    lo, hi = 1.0 / np.sqrt(t0), 1.0 / np.sqrt(t1)
    m = np.maximum(1, np.ceil((lo - hi)[None, :] * np.sqrt(a / tol))).astype(np.int64)
    n_rows, n_c = m.shape
    m, a = m.reshape(-1), a.reshape(-1)
    cand = np.tile(np.arange(n_c), n_rows)
    orb = np.repeat(orbits, n_c)
    size = m + 1  # points of each variant
    first = np.concatenate([[0], np.cumsum(size)[:-1]])
    last = first + m
    j = (np.arange(int(size.sum())) - np.repeat(first, size)).astype(float)
    step = (hi[cand] - lo[cand]) / m
    u = j * np.repeat(step, size) + np.repeat(lo[cand], size)
    u[last] = hi[cand]
    s = 1.0 / (u * u)
    s[first], s[last] = t0[cand], t1[cand]
    c = (np.repeat(base[cand], size) + np.repeat(slope[cand], size) * s
         + np.repeat(a, size) / s + np.repeat(np.repeat(const, n_c), size))
    tail = np.ones(s.size, dtype=bool)
    tail[last] = False  # a chord starts at every point but a variant's last
    head = np.ones(s.size, dtype=bool)
    head[first] = False
    shift = np.repeat(np.repeat(tau, n_c), m)
    rows = np.column_stack([s[tail] + shift, s[head] + shift, c[tail], c[head]])
    d2 = np.diff(u) ** 2
    d2[last[:-1]] = 0.0  # the step from one variant's last point to the next one's first
    worst = np.maximum.reduceat(d2, first)
    err = float(np.max(a * worst))
    return (rows, np.repeat(cand, m), np.repeat(orb, m)), err


def _lower_envelope(
    segs: NDArray[np.float64], cand: NDArray[np.int64], orbs: NDArray[np.int64]
) -> tuple[list[NDArray[np.float64]], list[int]]:
    """Exact lower envelope of closed segments by a kinetic sweep over TOT.

    Returns the pieces ``(lo, hi, c_lo, c_hi)`` and, per piece, the index of its segment.
    Ties (values within a relative 1e-9) go to the smaller slope (lower just to the right),
    then the lower candidate index, then fewer orbits.
    """
    if segs.shape[0] == 0:
        return [], []
    t0, t1, c0, c1 = segs.T
    slope = (c1 - c0) / (t1 - t0)
    # Static tie order: slope, then candidate, then orbits (lexsort: last key is primary).
    rank = np.empty(t0.size, dtype=np.int64)
    rank[np.lexsort((orbs, cand, slope))] = np.arange(t0.size)
    if t0.size <= _SCALAR_SWEEP_MAX:
        return _sweep_scalar(t0.tolist(), t1.tolist(), c0.tolist(), slope.tolist(), rank.tolist())
    t_last = float(t1.max())
    t = float(t0.min())
    pieces: list[NDArray[np.float64]] = []
    which: list[int] = []
    for _ in range(8 * t0.size * t0.size + 64):
        act = (t0 <= t) & (t1 > t)
        if not act.any():
            later = t0[t0 > t]
            if later.size == 0:
                break
            t = float(later.min())
            continue
        idx = np.flatnonzero(act)
        val = c0[idx] + slope[idx] * (t - t0[idx])
        vmin = float(val.min())
        near = idx[val <= vmin + _TIE_REL * max(1.0, abs(vmin))]
        cur = int(near[np.argmin(rank[near])])
        t_next = _next_event(t, cur, t0, t1, c0, slope)
        f_cur = c0[cur] + slope[cur] * (np.array([t, t_next]) - t0[cur])
        if which and which[-1] == cur and pieces[-1][1] == t:
            pieces[-1] = np.array([pieces[-1][0], t_next, pieces[-1][2], f_cur[1]])
        else:
            pieces.append(np.array([t, t_next, f_cur[0], f_cur[1]]))
            which.append(cur)
        t = t_next
        if t >= t_last:
            break
    else:  # pragma: no cover - the sweep always terminates; guard against a float pathology
        raise RuntimeError("lower envelope sweep did not terminate")
    return pieces, which


#: Up to this many segments the sweep runs on Python floats (:func:`_sweep_scalar`): a
#: member's first-k function (k = 10, no orbits) is swept ~10 times an epoch per team mate,
#: decoding its message, and at that size each of the numpy sweep's ~40 array operations an
#: event costs more than the arithmetic. Beyond it (the orbit variants of a team's
#: functions: hundreds of segments) the numpy sweep's O(n) per event wins.
_SCALAR_SWEEP_MAX = 32


def _sweep_scalar(
    t0: list[float], t1: list[float], c0: list[float], slope: list[float], rank: list[int]
) -> tuple[list[NDArray[np.float64]], list[int]]:
    """:func:`_lower_envelope`'s sweep on Python floats: the same operations in the same
    order on each segment, so the same pieces bit for bit (IEEE doubles both)."""
    n = len(t0)
    t_last = max(t1)
    t = min(t0)
    pieces: list[NDArray[np.float64]] = []
    which: list[int] = []
    for _ in range(8 * n * n + 64):
        act = [i for i in range(n) if t0[i] <= t and t1[i] > t]
        if not act:
            later = [x for x in t0 if x > t]
            if not later:
                break
            t = min(later)
            continue
        val = [c0[i] + slope[i] * (t - t0[i]) for i in act]
        vmin = min(val)
        tie = vmin + _TIE_REL * max(1.0, abs(vmin))
        cur = min((i for i, v in zip(act, val, strict=True) if v <= tie), key=rank.__getitem__)
        t_next = _next_event_scalar(t, cur, t0, t1, c0, slope)
        f0 = c0[cur] + slope[cur] * (t - t0[cur])
        f1 = c0[cur] + slope[cur] * (t_next - t0[cur])
        if which and which[-1] == cur and pieces[-1][1] == t:
            pieces[-1] = np.array([pieces[-1][0], t_next, pieces[-1][2], f1])
        else:
            pieces.append(np.array([t, t_next, f0, f1]))
            which.append(cur)
        t = t_next
        if t >= t_last:
            break
    else:  # pragma: no cover - as in _lower_envelope
        raise RuntimeError("lower envelope sweep did not terminate")
    return pieces, which


def _next_event_scalar(
    t: float, cur: int, t0: list[float], t1: list[float], c0: list[float], slope: list[float]
) -> float:
    """:func:`_next_event` on Python floats (the same operations, segment by segment)."""
    t_end = t1[cur]
    c_cur, s_cur, t0_cur = c0[cur], slope[cur], t0[cur]
    best = math.inf
    for j in range(len(t0)):
        lo = t0[j] if t0[j] > t else t
        hi = t1[j] if t1[j] < t_end else t_end
        if j == cur or not lo < hi:
            continue
        d_lo = (c0[j] + slope[j] * (lo - t0[j])) - (c_cur + s_cur * (lo - t0_cur))
        dm = slope[j] - s_cur
        if lo > t and (d_lo < 0.0 or (d_lo == 0.0 and dm < 0.0)):
            tau = lo
        elif dm < 0.0 and d_lo >= 0.0:
            tau = lo + d_lo / -dm
        else:
            continue
        if tau < hi and tau < best:
            best = tau
    t_next = min(t_end, best)
    return t_next if t_next > t else math.nextafter(t, math.inf)


def _next_event(
    t: float,
    cur: int,
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    c0: NDArray[np.float64],
    slope: NDArray[np.float64],
) -> float:
    """First TOT after ``t`` where the current segment ends or another one gets below it."""
    t_end = float(t1[cur])
    lo = np.maximum(t0, t)
    hi = np.minimum(t1, t_end)
    ok = lo < hi
    ok[cur] = False
    if not ok.any():
        return t_end
    j = np.flatnonzero(ok)
    lo_j = lo[j]
    d_lo = (c0[j] + slope[j] * (lo_j - t0[j])) - (c0[cur] + slope[cur] * (lo_j - t0[cur]))
    dm = slope[j] - slope[cur]
    starts_below = (lo_j > t) & ((d_lo < 0.0) | ((d_lo == 0.0) & (dm < 0.0)))
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.where((dm < 0.0) & (d_lo >= 0.0), lo_j + d_lo / -dm, np.inf)
    tau = np.where(starts_below, lo_j, cross)
    tau = np.where(tau < hi[j], tau, np.inf)
    t_next = min(t_end, float(tau.min()))
    # Rounding may put a crossing at (or before) t: step one ulp so the sweep re-picks there.
    return t_next if t_next > t else float(np.nextafter(t, np.inf))


def _union(pieces: list[NDArray[np.float64]]) -> list[Interval]:
    """Merge touching pieces into disjoint closed intervals."""
    out: list[list[float]] = []
    for p in pieces:
        lo, hi = float(p[0]), float(p[1])
        if out and lo <= out[-1][1]:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(lo, hi) for lo, hi in out]


def _evaluate_pieces(seg: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Min over closed pieces containing each TOT of the linear interpolation (+inf if none)."""
    if seg.shape[0] == 0:
        return np.full(t.shape, np.inf)
    lo, hi, c_lo, c_hi = (col[:, None] for col in seg.T)
    width = hi - lo
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(width > 0.0, (t[None, :] - lo) / width, 0.0)
    val = c_lo + frac * (c_hi - c_lo)
    inside = (t[None, :] >= lo) & (t[None, :] <= hi)
    return np.asarray(np.where(inside, val, np.inf).min(axis=0), dtype=float)
