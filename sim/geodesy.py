"""The SITL's WGS-84 local frame: :class:`companion.geodesy.LocalFrame` (one implementation
for the autopilot side and the companion's telemetry path)."""

from __future__ import annotations

from companion.geodesy import LocalFrame

__all__ = ["LocalFrame"]
