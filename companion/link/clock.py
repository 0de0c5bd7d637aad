"""Mission clock: the autopilot's time, extrapolated between its messages.

Contract
--------
Inputs: the autopilot's SYSTEM_TIME (``time_unix_usec``, ``time_boot_ms``) and the
``time_boot_ms`` of its other telemetry, each observed with the host's monotonic time at
arrival. Outputs:

- :meth:`MissionClock.now` -- the autopilot's Unix time in seconds (the bundled SITL publishes
  ``epoch + sim time``; a real autopilot its GPS time), extrapolated to this instant;
- :meth:`MissionClock.boot_s` -- the autopilot's time since boot, in seconds;
- :attr:`MissionClock.rate` -- autopilot seconds per host second (1 at real time, S for a
  SITL at speed-up S), a least-squares slope over the last ``window_s`` host seconds;
- :meth:`MissionClock.lead` -- how far ahead of its autopilot's messages the clock read over
  the run (p50 / p90 / max of 0.25 host s windows), what a flight reports of its clock.

Between messages the clock extrapolates ``boot_i + rate * (host - host_i)`` from the sample
with the least transport delay in the window (the maximum of those extrapolations), and it
never runs backwards. A sample further behind that extrapolation than any transport delay
explains (``_STALL_HOST_S`` of host time at the fitted rate, at least ``_STALL_MIN_S``) means
the autopilot's time fell behind: a sped-up SITL that dropped a backlog after a host stall.
The older samples are then forgotten, so the clock slows to a quarter of the rate until the
autopilot's time catches up with it, and then follows it again (it would otherwise run
seconds ahead for a whole window, and setpoints would be stamped seconds into the
autopilot's future). It slows rather than holds still: a clock held still for seconds of
autopilot time gives the setpoint stream nothing fresh to send, and PX4's offboard-loss
failsafe took a vehicle out of a case-study flight after a SITL stall.

A smaller shift is told from transport delay by what follows it. A late sample is late
alone, or with the burst it came in, whose last is on time again; when the autopilot's time
itself held still (the bundled SITL holding its clock for a companion's overdue setpoint,
or dropping a short backlog), every later sample lies below the line. So when every sample
for ``_SHIFT_CONFIRM_MIN_S`` host seconds (at least ``_SHIFT_CONFIRM_PERIODS`` message
intervals) lay more than ``_SHIFT_HOST_S`` (host s at the rate, at least ``_SHIFT_MIN_S``)
below it, the clock extrapolates from those samples only, and slews down onto them. Without
this, a fly's clock kept its pre-hold anchor for the whole window: at speed-up 20 a 50 ms
hold put it 1 s ahead of its SITL for 5 host seconds, and holds added up to the stall
threshold's 3 s (a case-study team, chasing a reference that far ahead, arrived 1.6 s early).
A false alarm costs little: a sample on time again becomes the anchor at once.

A constant ``offset_s`` is added to the autopilot's Unix time (0 by default): the
correction onto a team's one clock when each vehicle is a separate SITL with a clock of its
own (``companion run --arduplane`` measures it); a real autopilot's GPS time needs none.

Before any SYSTEM_TIME with a non-zero Unix time arrived, :meth:`now` returns boot time
(``has_unix`` is False). So a companion paces itself on the autopilot's time and a SITL's
speed-up is handled without sleeps.

A sped-up SITL (rate above 1.5) that goes quiet (no message for five of its message
intervals, 0.02-0.5 host seconds) is most likely stalled itself (starved by its host, or
holding its clock for a companion's overdue setpoint: it no longer catches up afterwards,
it runs slower): the clock then runs on at real time (one autopilot second per host second,
at most a quarter of the rate) instead of racing ahead of it, so it is about as far ahead
when the autopilot's messages resume as the quiet spell was long (at speed-up 20, a 0.5 s
stall had put it 10 s into the autopilot's future, and a quarter of the rate still 2.5 s:
its setpoints, stamped that far ahead, turned the vehicle into a turn it had not reached).
It still moves on, so the setpoint stream has fresh setpoints to send.

The host clock is passed in (``monotonic``), so tests drive the clock exactly.
"""

from __future__ import annotations

import math
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterator

__all__ = ["MissionClock"]

_MIN_FIT_SPAN_S = 0.2  # host seconds of samples needed before the slope is trusted
_REBOOT_JUMP_S = 1.0  # boot time going backwards by more than this = autopilot reboot
_STALL_HOST_S = 0.15  # a sample this far behind the extrapolation (host s at the rate) ...
_STALL_MIN_S = 1.0  # ... and at least this far (autopilot s): the autopilot's time fell behind
_SLEW = 0.25  # while the autopilot's time catches up with the clock, the clock runs this slow
_QUIET_PERIODS = 5.0  # the autopilot silent for this many message intervals ...
_QUIET_MIN_S, _QUIET_MAX_S = 0.02, 0.5  # ... (host s, bounded): run on at _SLEW, not the rate
_SPED_UP = 1.5  # ... when it is a sped-up SITL (a real autopilot's time goes on in a radio gap)
_QUIET_RUN_ON = 1.0  # ... then at this rate (autopilot s per host s; at most _SLEW * the rate)
_SHIFT_HOST_S = 0.01  # every sample this far below the line (host s at the rate) ...
_SHIFT_MIN_S = 0.02  # ... and at least this far (autopilot s) ...
_SHIFT_CONFIRM_MIN_S = 0.05  # ... for this long (host s) ...
_SHIFT_CONFIRM_PERIODS = 3.0  # ... and this many message intervals: the autopilot's time held
_LEAD_WINDOW_S = 0.25  # host s: lead() is over these windows' least leads


class _Window:
    """The clock's rate samples ``(host_s, boot_s)``, oldest first, with the running sums
    their least-squares slope needs, so a fit costs the same at any number of samples.

    The sums are of offsets from a reference sample (the oldest when they were last summed
    afresh, which they are every ``maxlen`` changes and whenever the window empties), so
    they stay small and exact to ~1e-12 of the slope however long the clock runs.
    """

    __slots__ = ("_q", "_ref", "_sh", "_sb", "_shh", "_shb", "_changes")

    def __init__(self, maxlen: int) -> None:
        self._q: deque[tuple[float, float]] = deque(maxlen=maxlen)
        self._ref = (0.0, 0.0)
        self._sh = self._sb = self._shh = self._shb = 0.0
        self._changes = 0

    def __len__(self) -> int:
        return len(self._q)

    def __bool__(self) -> bool:
        return bool(self._q)

    def __getitem__(self, i: int) -> tuple[float, float]:
        return self._q[i]

    def __iter__(self) -> Iterator[tuple[float, float]]:
        return iter(self._q)

    @property
    def maxlen(self) -> int:
        return self._q.maxlen or 1

    def append(self, sample: tuple[float, float]) -> None:
        if len(self._q) == self._q.maxlen:
            self.popleft()
        if not self._q:
            self._ref = sample
        self._q.append(sample)
        self._sum(sample, 1.0)
        self._changed()

    def replace_last(self, sample: tuple[float, float]) -> None:
        self._sum(self._q[-1], -1.0)
        self._q[-1] = sample
        self._sum(sample, 1.0)
        self._changed()

    def popleft(self) -> None:
        self._sum(self._q.popleft(), -1.0)
        if not self._q:
            self.clear()
        self._changed()

    def clear(self) -> None:
        self._q.clear()
        self._sh = self._sb = self._shh = self._shb = 0.0
        self._changes = 0

    def slope(self) -> float | None:
        """The least-squares d boot / d host of the samples (None if it is not defined)."""
        n = len(self._q)
        sxx = self._shh - self._sh * self._sh / n
        if sxx <= 0.0:
            return None
        return (self._shb - self._sh * self._sb / n) / sxx

    def least_delayed(self, rate: float, since_host_s: float = -math.inf
                      ) -> tuple[float, float] | None:
        """The sample of the largest ``boot - rate * host`` (the first of equals) of those
        from ``since_host_s`` on, or None."""
        best, best_v = None, -math.inf
        for h, b in self._q:
            v = b - rate * h
            if v > best_v and h >= since_host_s:
                best, best_v = (h, b), v
        return best

    def _sum(self, sample: tuple[float, float], sign: float) -> None:
        dh, db = sample[0] - self._ref[0], sample[1] - self._ref[1]
        self._sh += sign * dh
        self._sb += sign * db
        self._shh += sign * dh * dh
        self._shb += sign * dh * db

    def _changed(self) -> None:
        self._changes += 1
        if self._changes >= self.maxlen and self._q:  # afresh, from the oldest
            self._ref = self._q[0]
            self._sh = self._sb = self._shh = self._shb = 0.0
            for sample in self._q:
                self._sum(sample, 1.0)
            self._changes = 0


class MissionClock:
    """Autopilot time, estimated from its telemetry and the host's monotonic clock.

    Parameters
    ----------
    monotonic : callable, optional
        Host monotonic clock in seconds (default :func:`time.monotonic`).
    window_s : float
        Host seconds of samples used for the rate estimate.
    max_samples : int
        Most samples kept in the window.
    offset_s : float
        Seconds added to the autopilot's Unix time (module docstring); not to boot time.
    """

    def __init__(
        self,
        monotonic: Callable[[], float] = time.monotonic,
        *,
        window_s: float = 5.0,
        max_samples: int = 100,
        offset_s: float = 0.0,
    ) -> None:
        self._monotonic = monotonic
        self._offset_s = float(offset_s)
        self._window_s = window_s
        self._samples = _Window(max_samples)
        # the sample the extrapolation starts from (the largest boot - rate * host: the
        # least transport delay at the fitted rate), kept with the samples and the rate
        self._anchor: tuple[float, float] | None = None
        # a shift of the autopilot's time: the host time since which every sample lay below
        # the anchor's line (None: the last was on it), and the host time of the last shift
        # confirmed (samples before it are not anchors)
        self._below_since: float | None = None
        self._anchor_since = -math.inf
        self._first_slot_h = -math.inf  # host time the only sample's slot began
        # the reading against each sample's stamp (lead()): each window's least, and the
        # current window's end and least
        self._leads = array("d")
        self._lead_window_end, self._lead_window_min = -math.inf, math.inf
        self._lock = threading.Lock()
        self._unix_minus_boot_s: float | None = None
        self._rate = 1.0
        self._rate_fitted = False
        self._last_out_boot_s = float("-inf")
        self._last_out_host_s = float("-inf")
        self._last_msg: tuple[float, float] | None = None  # (host s, boot s) of the newest
        self._msg_interval_s = _QUIET_MAX_S / _QUIET_PERIODS  # host s between messages (EMA)
        self._changed = threading.Condition(self._lock)

    # -- observations ------------------------------------------------------------------
    def observe_system_time(
        self, time_unix_usec: int, time_boot_ms: int, host_s: float | None = None
    ) -> None:
        """Record a SYSTEM_TIME message (``time_unix_usec`` 0 means the Unix time is unknown)."""
        boot_s = time_boot_ms / 1000.0
        with self._lock:
            if time_unix_usec > 0:
                self._unix_minus_boot_s = time_unix_usec / 1e6 + self._offset_s - boot_s
            self._add(boot_s, self._host(host_s))

    def observe_boot(self, time_boot_ms: int, host_s: float | None = None) -> None:
        """Record the ``time_boot_ms`` of any other telemetry message."""
        with self._lock:
            self._add(time_boot_ms / 1000.0, self._host(host_s))

    def resync(self) -> None:
        """Forget the rate samples (after a link outage); the clock still never runs back."""
        with self._lock:
            self._samples.clear()
            self._anchor, self._below_since = None, None

    # -- readings ----------------------------------------------------------------------
    @property
    def synced(self) -> bool:
        """True once at least one autopilot time sample arrived."""
        with self._lock:
            return bool(self._samples) or self._last_out_boot_s > float("-inf")

    @property
    def rate_known(self) -> bool:
        """True once the rate was fitted (samples over at least 0.2 host seconds)."""
        with self._lock:
            return self._rate_fitted

    @property
    def has_unix(self) -> bool:
        """True once a SYSTEM_TIME with a non-zero Unix time arrived."""
        with self._lock:
            return self._unix_minus_boot_s is not None

    @property
    def rate(self) -> float:
        """Autopilot seconds per host second (the SITL's speed-up)."""
        with self._lock:
            return self._rate

    def lead(self) -> dict[str, float | int] | None:
        """How far ahead of its autopilot the clock read: over windows of
        ``_LEAD_WINDOW_S`` (0.25 host s), each window's least ``reading - stamp`` at a
        message's arrival (autopilot s), as ``{"p50_s", "p90_s", "max_s", "windows"}`` over
        the windows so far; None before the rate is known. A message arrives after its
        stamp, so one reading's lead is its error plus the transport delay (at the rate); a
        window's least is the error when one message in it came on time, and a lead that
        lasts (a clock on a pre-hold anchor) shows whole. A sped-up SITL starved by its host
        runs slower than the clock extrapolates, so a loaded host shows leads of a few tenths
        of a second now and then (the max), a clock that keeps a lead shows it at p50 / p90."""
        with self._lock:
            leads = sorted([*self._leads, *([self._lead_window_min]
                                            if self._lead_window_min < math.inf else [])])
        if not leads:
            return None
        n = len(leads)
        return {"p50_s": leads[(n - 1) // 2], "p90_s": leads[min(n - 1, int(0.9 * n))],
                "max_s": leads[-1], "windows": n}

    def latest(self) -> tuple[float, float] | None:
        """The newest autopilot time sample as ``(host_s, t_s)``: the host monotonic time it
        arrived and the autopilot's time then on the :meth:`now` scale; None before any (or
        right after a stall, until the next). Not extrapolated; a busy host may have received
        it late, so comparisons of autopilots' clocks use :meth:`least_delayed`."""
        with self._lock:
            if not self._samples:
                return None
            host_s, boot_s = self._samples[-1]
            return host_s, boot_s + (self._unix_minus_boot_s or 0.0)

    def least_delayed(self) -> tuple[float, float] | None:
        """The kept sample that arrived with the least transport delay (at the fitted rate),
        as ``(host_s, t_s)`` like :meth:`latest`: a real reading too, not extrapolated, but
        not one that a busy host received late (the newest is, now and then, by tens of
        milliseconds). ``latest()`` until the rate is known."""
        with self._lock:
            if not self._samples:
                return None
            host_s, boot_s = (self._anchor if self._rate_fitted and self._anchor
                              else self._samples[-1])  # fmt: skip
            return host_s, boot_s + (self._unix_minus_boot_s or 0.0)

    def boot_s(self) -> float:
        """The autopilot's time since boot now, in seconds (``nan`` before any sample)."""
        with self._lock:
            return self._boot_now(self._monotonic())

    def now(self) -> float:
        """The autopilot's Unix time now in seconds (boot time while the Unix time is unknown)."""
        with self._lock:
            boot = self._boot_now(self._monotonic())
            return boot + (self._unix_minus_boot_s or 0.0)

    def to_unix_s(self, time_boot_ms: int) -> float:
        """Convert an autopilot ``time_boot_ms`` stamp to the timescale of :meth:`now`."""
        with self._lock:
            return time_boot_ms / 1000.0 + (self._unix_minus_boot_s or 0.0)

    def to_boot_s(self, t_s: float) -> float:
        """Convert a time on the :meth:`now` scale back to autopilot boot seconds."""
        with self._lock:
            return t_s - (self._unix_minus_boot_s or 0.0)

    def host_seconds(self, autopilot_s: float) -> float:
        """Host seconds that ``autopilot_s`` of autopilot time take at the current rate."""
        with self._lock:
            return autopilot_s / max(self._rate, 1e-6)

    def wait_until(self, t_s: float, timeout_s: float, *, poll_s: float = 0.05) -> bool:
        """Wait until :meth:`now` reaches ``t_s``; False if ``timeout_s`` host seconds pass.

        A bounded wait on a condition (new samples wake it), not a fixed sleep.
        """
        deadline = self._monotonic() + timeout_s
        with self._changed:
            while True:
                host = self._monotonic()
                remaining = t_s - (self._boot_now(host) + (self._unix_minus_boot_s or 0.0))
                if remaining <= 0.0:
                    return True
                if host >= deadline:
                    return False
                wait = min(remaining / max(self._rate, 1e-6), poll_s, deadline - host)
                self._changed.wait(max(wait, 1e-4))

    # -- internals (lock held) ------------------------------------------------------------
    def _host(self, host_s: float | None) -> float:
        return self._monotonic() if host_s is None else host_s

    def _add(self, boot_s: float, host_s: float) -> None:
        last = self._last_msg
        if self._samples and boot_s < self._samples[-1][1] - _REBOOT_JUMP_S:
            self._samples.clear()  # autopilot rebooted: its boot clock restarted
            self._last_out_boot_s = float("-inf")
            last = None
        if last is not None and self._rate_fitted:  # (before _last_msg is this one)
            self._note_lead(host_s, boot_s)
        if last is not None and host_s > last[0]:
            self._msg_interval_s += 0.1 * (host_s - last[0] - self._msg_interval_s)
        self._last_msg = (host_s, boot_s if last is None else max(boot_s, last[1]))
        below = False
        if last is not None and self._rate_fitted and self._samples and self._anchor:
            h, b = self._anchor
            ahead = b + self._rate * (host_s - h) - boot_s
            if ahead > max(_STALL_HOST_S * self._rate, _STALL_MIN_S):
                self._samples.clear()  # keeps _last_out_boot_s: never back, slews until caught up
            else:
                below = ahead > max(_SHIFT_HOST_S * self._rate, _SHIFT_MIN_S)
        if not below:
            self._below_since = None
        elif self._below_since is None:
            self._below_since = host_s
        spacing = 0.5 * self._window_s / self._samples.maxlen
        changed = False
        # (a sample below the line gets a slot of its own, not one kept by a sample before;
        # the first slot holds a burst too, else its first, late, sample skews the rate)
        slot_h = self._samples[-2][0] if len(self._samples) >= 2 else self._first_slot_h
        if (self._samples and host_s - slot_h < spacing
                and (self._below_since is None or self._samples[-1][0] >= self._below_since)):
            # more messages than the samples can hold over the window (a fast SITL, many
            # streams): the newest slot keeps its least delayed sample, so the kept samples
            # always span the window and the rate can be fitted at any message rate
            h, b = self._samples[-1]
            if boot_s - self._rate * host_s >= b - self._rate * h:
                self._samples.replace_last((host_s, boot_s))
                changed = True
        else:
            if not self._samples:
                self._first_slot_h = host_s
            self._samples.append((host_s, boot_s))
            changed = True
        while self._samples and host_s - self._samples[0][0] > self._window_s:
            self._samples.popleft()
            changed = True
        if self._below_since is not None and host_s - self._below_since >= max(
                _SHIFT_CONFIRM_MIN_S, _SHIFT_CONFIRM_PERIODS * self._msg_interval_s):
            self._anchor_since, self._below_since = self._below_since, None  # it held still
            changed = True
        if changed:  # else the samples, so the rate and the anchor, are those of before
            self._rate = self._fit_rate()
            self._anchor = (self._samples.least_delayed(self._rate, self._anchor_since)
                            or self._samples.least_delayed(self._rate))
        self._changed.notify_all()

    def _fit_rate(self) -> float:
        n = len(self._samples)
        if n < 3 or self._samples[-1][0] - self._samples[0][0] < _MIN_FIT_SPAN_S:
            return self._rate
        slope = self._samples.slope()
        if slope is None:
            return self._rate
        self._rate_fitted = True
        return max(slope, 0.0)

    def _boot_now(self, host_s: float) -> float:
        est = self._reading(host_s)
        if self._samples:
            self._last_out_boot_s = est
            self._last_out_host_s = max(host_s, self._last_out_host_s)
        return est

    def _note_lead(self, host_s: float, boot_s: float) -> None:
        """Account the reading at ``host_s`` against a sample stamped ``boot_s`` then."""
        lead = self._reading(host_s) - boot_s
        if math.isnan(lead):
            return
        if host_s >= self._lead_window_end:
            if self._lead_window_min < math.inf:
                self._leads.append(self._lead_window_min)
            self._lead_window_end, self._lead_window_min = host_s + _LEAD_WINDOW_S, math.inf
        self._lead_window_min = min(self._lead_window_min, lead)

    def _reading(self, host_s: float) -> float:
        """What the clock reads at ``host_s`` (the state is left as it was)."""
        if not self._samples:
            return self._last_out_boot_s if self._last_out_boot_s > float("-inf") else float("nan")
        h, b = self._anchor or self._samples[-1]
        est = b + self._rate * (host_s - h)  # the largest of the samples' extrapolations
        if self._last_msg is not None and self._rate > _SPED_UP:  # a quiet, sped-up SITL
            quiet = min(max(_QUIET_PERIODS * self._msg_interval_s, _QUIET_MIN_S), _QUIET_MAX_S)
            silent = host_s - self._last_msg[0]
            if silent > quiet:
                run_on = self._rate * quiet + min(_SLEW * self._rate, _QUIET_RUN_ON) * (
                    silent - quiet
                )
                est = min(est, self._last_msg[1] + run_on)
        if est < self._last_out_boot_s:  # the autopilot's time is behind what we said: slew
            slew = _SLEW * self._rate * max(host_s - self._last_out_host_s, 0.0)
            est = self._last_out_boot_s + slew
        return est
