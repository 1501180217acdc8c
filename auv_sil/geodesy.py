"""Local NED <-> geodetic about an origin (flat earth with WGS-84 radii; fine for km-scale runs)."""

from __future__ import annotations

import math

_A = 6378137.0  # WGS-84 semi-major axis, m
_E2 = 6.69437999014e-3  # WGS-84 first eccentricity squared


def _radii(lat_rad: float) -> tuple[float, float]:
    """Meridian and prime-vertical radii of curvature at a latitude."""
    s2 = math.sin(lat_rad) ** 2
    prime_vertical = _A / math.sqrt(1.0 - _E2 * s2)
    meridian = prime_vertical * (1.0 - _E2) / (1.0 - _E2 * s2)
    return meridian, prime_vertical


class GeodeticOrigin:
    """Converts between local NED metres and latitude/longitude degrees about one origin."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float = 0.0):
        self.lat_deg, self.lon_deg, self.alt_m = lat_deg, lon_deg, alt_m
        meridian, prime_vertical = _radii(math.radians(lat_deg))
        self._m_per_rad_lat = meridian
        self._m_per_rad_lon = prime_vertical * math.cos(math.radians(lat_deg))

    def to_geodetic(self, north: float, east: float) -> tuple[float, float]:
        """(lat_deg, lon_deg) of a local NED point."""
        return (
            self.lat_deg + math.degrees(north / self._m_per_rad_lat),
            self.lon_deg + math.degrees(east / self._m_per_rad_lon),
        )

    def to_ned(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north, east) in metres of a geodetic point."""
        return (
            math.radians(lat_deg - self.lat_deg) * self._m_per_rad_lat,
            math.radians(lon_deg - self.lon_deg) * self._m_per_rad_lon,
        )

    def to_degE7(self, north: float, east: float) -> tuple[int, int]:
        lat, lon = self.to_geodetic(north, east)
        return round(lat * 1e7), round(lon * 1e7)

    def from_degE7(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        return self.to_ned(lat_e7 * 1e-7, lon_e7 * 1e-7)
