"""Which autopilot a link speaks for: the systems heard on its URL, adoption, conflicts.

Contract
--------
Pure bookkeeping, no I/O and no threads (the link calls it under its lock).

- ``Identity(sysid, url)``: ``sysid`` given (``pinned``) is the autopilot's system id; None
  means *adopt*: :meth:`Identity.hear` takes the system of the first autopilot HEARTBEAT
  (the link passes only component ``autopilot_component``, type not GCS / onboard
  controller / gimbal / ADS-B / camera) and :attr:`Identity.sysid` is 0 until then.
- :meth:`Identity.settled` ``(host_s, listen_s)``: pinned, or adopted at least ``listen_s``
  host seconds ago (a real autopilot sends HEARTBEAT at 1 Hz: a little more than a second
  hears every other autopilot on the URL).
- :meth:`Identity.problem` names what leaves the id open, or returns None: two (or more)
  autopilots heard and none pinned ("two autopilots answer on udpin:...: system 1
  (ArduPilot) and system 2 (PX4); pick one with --sysid"), or a pinned id nobody answers to
  while others do ("no autopilot system 5 on ...: heard only system 1 (PX4); ...").
"""

from __future__ import annotations

from typing import Literal

from companion.link.flavour import Flavour

__all__ = ["Heard", "Identity"]

Heard = Literal["adopted", "other", "known"]


class Identity:
    """The system id a link speaks for, and every autopilot system heard (module docstring)."""

    def __init__(self, sysid: int | None, url: str) -> None:
        self.sysid = sysid or 0
        self.pinned = sysid is not None
        self.url = url
        self._heard: dict[int, tuple[Flavour, float]] = {}  # sysid -> (flavour, first host s)

    @property
    def heard(self) -> dict[int, Flavour]:
        """Every autopilot system heard, with its flavour."""
        return {sysid: flavour for sysid, (flavour, _) in self._heard.items()}

    def hear(self, sysid: int, flavour: Flavour, host_s: float) -> Heard:
        """Note an autopilot HEARTBEAT of system ``sysid``: ``"adopted"`` (now the link's),
        ``"other"`` (first heard, not the link's), or ``"known"`` (heard before, or its own)."""
        if sysid in self._heard:
            return "known"
        self._heard[sysid] = (flavour, host_s)
        if not self.sysid:
            self.sysid = sysid
            return "adopted"
        return "known" if sysid == self.sysid else "other"

    def settled(self, host_s: float, listen_s: float) -> bool:
        """True when the id is pinned, or adopted and listened ``listen_s`` for others."""
        if self.pinned:
            return True
        first = self._heard.get(self.sysid)
        return first is not None and host_s - first[1] >= listen_s

    def problem(self) -> str | None:
        """Why the autopilots heard leave the system id open (module docstring), or None."""
        heard = self.heard
        if not any(s != self.sysid for s in heard):
            return None
        names = [f"system {s} ({f.title})" for s, f in sorted(heard.items())]
        listed = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
        if not self.pinned:
            count = "two" if len(heard) == 2 else str(len(heard))
            return f"{count} autopilots answer on {self.url}: {listed}; pick one with --sysid"
        if self.sysid not in heard:
            return (f"no autopilot system {self.sysid} on {self.url}: heard only {listed}; "
                    f"pick one of those with --sysid, or none to adopt it")
        return None
