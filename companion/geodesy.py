"""WGS-84 local ENU frame <-> latitude/longitude/altitude, scalar and fast.

The SITL converts every telemetry sample it sends and the link every GLOBAL_POSITION_INT it
receives, so both avoid pymap3d's numpy overhead (about 150 us a call) with the same exact
algorithms in plain ``math``: geodetic -> ECEF, the ENU rotation about the origin, and
Heikkinen's closed-form ECEF -> geodetic (exact to well below a millimetre). Results agree
with ``pymap3d.enu2geodetic`` / ``geodetic2enu`` to 1e-9 degrees (tested).
"""

from __future__ import annotations

__all__ = ["LocalFrame"]

import math

_A = 6378137.0
_F = 1.0 / 298.257223563
_B = _A * (1.0 - _F)
_E2 = _F * (2.0 - _F)
_EP2 = _E2 / (1.0 - _E2)


def _geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = _A / math.sqrt(1.0 - _E2 * sl * sl)
    return (
        (n + alt_m) * cl * math.cos(lon),
        (n + alt_m) * cl * math.sin(lon),
        (n * (1.0 - _E2) + alt_m) * sl,
    )


def _ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Heikkinen (1982) closed form, as given by Zhu (1994)."""
    p = math.hypot(x, y)
    zz = z * z
    f = 54.0 * _B * _B * zz
    g = p * p + (1.0 - _E2) * zz - _E2 * (_A * _A - _B * _B)
    c = _E2 * _E2 * f * p * p / (g * g * g)
    s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
    k = s + 1.0 + 1.0 / s
    pp = f / (3.0 * k * k * g * g)
    q = math.sqrt(1.0 + 2.0 * _E2 * _E2 * pp)
    r0 = -(pp * _E2 * p) / (1.0 + q) + math.sqrt(
        0.5 * _A * _A * (1.0 + 1.0 / q) - pp * (1.0 - _E2) * zz / (q * (1.0 + q)) - 0.5 * pp * p * p
    )
    t = p - _E2 * r0
    u = math.sqrt(t * t + zz)
    v = math.sqrt(t * t + (1.0 - _E2) * zz)
    z0 = _B * _B * z / (_A * v)
    alt = u * (1.0 - _B * _B / (_A * v))
    lat = math.atan2(z + _EP2 * z0, p)
    lon = math.atan2(y, x)
    return math.degrees(lat), math.degrees(lon), alt


class LocalFrame:
    """ENU metres about an origin (lat_deg, lon_deg, alt_m) on WGS-84."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float):
        self.origin = (lat_deg, lon_deg, alt_m)
        self._x0, self._y0, self._z0 = _geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        self._sf, self._cf = math.sin(lat), math.cos(lat)
        self._sl, self._cl = math.sin(lon), math.cos(lon)

    def enu_to_geodetic(
        self, east_m: float, north_m: float, up_m: float
    ) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of an ENU point."""
        sf, cf, sl, cl = self._sf, self._cf, self._sl, self._cl
        x = self._x0 - sl * east_m - sf * cl * north_m + cf * cl * up_m
        y = self._y0 + cl * east_m - sf * sl * north_m + cf * sl * up_m
        z = self._z0 + cf * north_m + sf * up_m
        return _ecef_to_geodetic(x, y, z)

    def geodetic_to_enu(
        self, lat_deg: float, lon_deg: float, alt_m: float
    ) -> tuple[float, float, float]:
        """(east_m, north_m, up_m) of a geodetic point."""
        x, y, z = _geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        dx, dy, dz = x - self._x0, y - self._y0, z - self._z0
        sf, cf, sl, cl = self._sf, self._cf, self._sl, self._cl
        east = -sl * dx + cl * dy
        north = -sf * cl * dx - sf * sl * dy + cf * dz
        up = cf * cl * dx + cf * sl * dy + sf * dz
        return east, north, up
