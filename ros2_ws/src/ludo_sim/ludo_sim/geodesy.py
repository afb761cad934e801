"""WGS-84 <-> local ENU (``ludo_map``) conversion: the one place geodetic maths lives.

Each subregion has a geodetic origin (its centre on the ground); ``ludo_map`` is the local
East-North-Up tangent frame at that origin. The conversion is the exact ECEF route (not a
flat-earth approximation), so a round trip is good to well below a millimetre over the few
hundred metres of a LUDO grid, and the MAVLink bridge can reuse it for waypoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# WGS-84 ellipsoid
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic origin of a local ENU frame: latitude/longitude in degrees, altitude in metres."""

    lat: float
    lon: float
    alt: float = 0.0

    def __post_init__(self) -> None:
        for name in ('lat', 'lon', 'alt'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(
                    f'geodetic origin field {name!r} has value {value!r}, expected a finite number'
                )
        if not -90.0 <= self.lat <= 90.0:
            raise ValueError(f'geodetic origin latitude {self.lat} outside -90..90')
        if not -180.0 <= self.lon <= 180.0:
            raise ValueError(f'geodetic origin longitude {self.lon} outside -180..180')

    def to_dict(self) -> dict[str, float]:
        return {'lat': float(self.lat), 'lon': float(self.lon), 'alt': float(self.alt)}

    @classmethod
    def from_dict(cls, data: dict, source: str = 'origin') -> GeoOrigin:
        try:
            return cls(float(data['lat']), float(data['lon']), float(data.get('alt', 0.0)))
        except KeyError as exc:
            raise ValueError(
                f'{source}: missing field {exc.args[0]!r} (expected lat, lon[, alt])'
            ) from None
        except (TypeError, ValueError) as exc:
            raise ValueError(f'{source}: {exc}') from None


def geodetic_to_ecef(lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    phi, lam = math.radians(lat), math.radians(lon)
    sin_phi, cos_phi = math.sin(phi), math.cos(phi)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sin_phi * sin_phi)
    return (
        (n + alt) * cos_phi * math.cos(lam),
        (n + alt) * cos_phi * math.sin(lam),
        (n * (1.0 - WGS84_E2) + alt) * sin_phi,
    )


def ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Bowring's method refined by a few fixed-point steps (sub-micrometre near the surface)."""
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    if p < 1e-9:  # on the polar axis
        lat = math.copysign(90.0, z)
        return lat, math.degrees(lon), abs(z) - WGS84_B
    theta = math.atan2(z * WGS84_A, p * WGS84_B)
    phi = math.atan2(
        z + WGS84_EP2 * WGS84_B * math.sin(theta) ** 3,
        p - WGS84_E2 * WGS84_A * math.cos(theta) ** 3,
    )
    for _ in range(3):
        n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(phi) ** 2)
        alt = p / math.cos(phi) - n
        phi = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(phi) ** 2)
    alt = p / math.cos(phi) - n
    return math.degrees(phi), math.degrees(lon), alt


def _rotation(origin: GeoOrigin) -> tuple[tuple[float, float, float], ...]:
    """Rows: east, north, up unit vectors of the origin in ECEF."""
    phi, lam = math.radians(origin.lat), math.radians(origin.lon)
    sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
    return ((-sl, cl, 0.0), (-sp * cl, -sp * sl, cp), (cp * cl, cp * sl, sp))


def enu_to_geodetic(x: float, y: float, z: float, origin: GeoOrigin) -> tuple[float, float, float]:
    """(lat, lon, alt) of the point x m east, y m north, z m up of ``origin``."""
    e, n, u = _rotation(origin)
    ox, oy, oz = geodetic_to_ecef(origin.lat, origin.lon, origin.alt)
    return ecef_to_geodetic(
        ox + e[0] * x + n[0] * y + u[0] * z,
        oy + e[1] * x + n[1] * y + u[1] * z,
        oz + e[2] * x + n[2] * y + u[2] * z,
    )


def geodetic_to_enu(
    lat: float, lon: float, alt: float, origin: GeoOrigin
) -> tuple[float, float, float]:
    """(x east, y north, z up) in metres of a geodetic point relative to ``origin``."""
    px, py, pz = geodetic_to_ecef(lat, lon, alt)
    ox, oy, oz = geodetic_to_ecef(origin.lat, origin.lon, origin.alt)
    dx, dy, dz = px - ox, py - oy, pz - oz
    e, n, u = _rotation(origin)
    return (
        e[0] * dx + e[1] * dy + e[2] * dz,
        n[0] * dx + n[1] * dy + n[2] * dz,
        u[0] * dx + u[1] * dy + u[2] * dz,
    )
