"""The agent's one link object: a :class:`Link` with the flavour sequences as methods.

Contract
--------
The top of :mod:`companion.link`: imports :class:`~companion.link.link.Link`,
:mod:`~companion.link.params` and :mod:`~companion.link.sequences`; nothing in the package
imports it but the package facade. :class:`FlightLink` adds no behaviour of its own and no
state but the limits it read; it only calls:

- :meth:`FlightLink.read_limits` -> :func:`companion.link.params.read_limits` (cached: the
  take-off reuses the ``TKOFF_ALT`` / ``MIS_TAKEOFF_ALT`` it read);
- :meth:`FlightLink.arm_and_start` -> :func:`companion.link.sequences.start`.

Code that holds a plain :class:`Link` calls those functions directly.
"""

from __future__ import annotations

from companion.link.link import Link
from companion.link.params import AutopilotLimits, read_limits
from companion.link.sequences import Started, start
from companion.link.streaming import SetpointSource

__all__ = ["FlightLink"]


class FlightLink(Link):
    """:class:`Link` + :func:`~companion.link.sequences.start` + limits (module docstring)."""

    _limits: AutopilotLimits | None = None

    def read_limits(self, timeout_s: float = 2.0) -> AutopilotLimits:
        """The autopilot's limits (:func:`companion.link.params.read_limits`), read once."""
        if self._limits is None:
            self._limits = read_limits(self, timeout_s)
        return self._limits

    def arm_and_start(self, source: SetpointSource, *, altitude_m: float,
                      time_origin_s: float = 0.0, timeout_s: float = 120.0) -> Started:
        """Take off if on the ground, adopt if airborne, hand over to ``source``.

        :func:`companion.link.sequences.start` with the limits already read, if any.
        """
        return start(self, source, altitude_m=altitude_m, time_origin_s=time_origin_s,
                     timeout_s=timeout_s, limits=self._limits)
