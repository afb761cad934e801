"""Goal poses in ``ludo_map`` as Mavic-style waypoints, and the geofence that guards them.

A waypoint is what a Mavic waypoint mission (DJI Pilot 2, WPML) and a MAVLink mission both
need: WGS-84 latitude/longitude, altitude relative to home (the take-off point), the aircraft
heading and gimbal pitch aimed at the subregion centre (the camera geometry of the data
collection), a speed, a hover time and a take-photo flag.

Home is the environment's geodetic origin (the subregion centre on the ground), so the
altitude relative to home is the geodetic height difference, not the ENU ``z`` (they differ by
the earth's curvature, ~3 mm at 200 m). Conversions go through ``ludo_sim.geodesy`` (exact ECEF
route, no flat-earth shortcut); the grid geometry and the camera aim come from
``ludo_sim.grid``. Nothing here imports rclpy or pymavlink.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from ludo_msgs_py.actions import ActionType, displacement, from_flat
from ludo_sim.geodesy import GeoOrigin, enu_to_geodetic, geodetic_to_enu
from ludo_sim.grid import PAPER_GRID, Cell, GridSpec, look_at_centre


class BridgeError(Exception):
    """Root of every ludo_bridge error (the mission exports, the MAVLink client, the emulator)."""


class GeofenceError(BridgeError):
    """A waypoint outside the environment's grid volume (plus margin), or above the limits."""


@dataclass(frozen=True)
class Waypoint:
    """One Mavic-style waypoint (WGS-84, altitude relative to home)."""

    latitude: float  # degrees
    longitude: float  # degrees
    altitude_rel_m: float  # metres above home (take-off point)
    heading_deg: float  # aircraft heading, clockwise from north, [0, 360)
    gimbal_pitch_deg: float  # 0 level, -90 straight down
    speed_m_s: float  # cruise speed to this waypoint
    hover_s: float  # hover time on arrival
    take_photo: bool  # trigger one photo on arrival (after the hover)

    @property
    def heading_signed_deg(self) -> float:
        """Heading in (-180, 180], DJI's convention (0 = north)."""
        h = self.heading_deg % 360.0
        return h - 360.0 if h > 180.0 else h


@dataclass(frozen=True)
class WaypointPlanner:
    """Turns ``ludo_map`` positions and grid cells into waypoints of one environment."""

    origin: GeoOrigin
    grid: GridSpec = PAPER_GRID
    speed_m_s: float = 8.0
    hover_s: float = 2.0
    take_photo: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_m_s) and self.speed_m_s > 0):
            raise ValueError(f'waypoint speed {self.speed_m_s!r} m/s must be > 0')
        if not (math.isfinite(self.hover_s) and self.hover_s >= 0):
            raise ValueError(f'waypoint hover time {self.hover_s!r} s must be >= 0')

    @property
    def home(self) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) of home: the environment's origin."""
        return self.origin.lat, self.origin.lon, self.origin.alt

    def waypoint(self, x: float, y: float, z: float) -> Waypoint:
        """Waypoint at ENU position (x east, y north, z up) metres, aimed at the centre."""
        for name, v in (('x', x), ('y', y), ('z', z)):
            if not math.isfinite(v):
                raise ValueError(f'goal position {name}={v!r} is not finite')
        lat, lon, alt = enu_to_geodetic(x, y, z, self.origin)
        heading, pitch = look_at_centre(x, y, z)
        return Waypoint(
            lat,
            lon,
            alt - self.origin.alt,
            heading,
            pitch,
            self.speed_m_s,
            self.hover_s,
            self.take_photo,
        )

    def waypoint_of_cell(self, cell: Cell) -> Waypoint:
        return self.waypoint(*self.grid.position(cell))

    def enu(self, wp: Waypoint) -> tuple[float, float, float]:
        """ENU position of a waypoint (the inverse of ``waypoint``)."""
        return geodetic_to_enu(
            wp.latitude, wp.longitude, self.origin.alt + wp.altitude_rel_m, self.origin
        )

    def enu_of_geodetic(
        self, lat: float, lon: float, alt_rel: float
    ) -> tuple[float, float, float]:
        return geodetic_to_enu(lat, lon, self.origin.alt + alt_rel, self.origin)

    def geodetic(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """(lat, lon, altitude relative to home) of an ENU position."""
        lat, lon, alt = enu_to_geodetic(x, y, z, self.origin)
        return lat, lon, alt - self.origin.alt


@dataclass(frozen=True)
class Geofence:
    """The environment's grid volume plus a margin, with altitude and speed limits.

    A waypoint outside it is refused (``GeofenceError``); callers log and count the refusal and
    never send the waypoint. The fence is checked in ENU, where the grid is an axis-aligned box.
    """

    grid: GridSpec = PAPER_GRID
    margin_m: float = 5.0
    max_altitude_m: float = 260.0
    max_speed_m_s: float = 15.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f'geofence margin {self.margin_m!r} m must be >= 0')

    def box(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        (x0, x1), (y0, y1), (z0, z1) = self.grid.bounds()
        m = self.margin_m
        return (x0 - m, x1 + m), (y0 - m, y1 + m), (z0 - m, z1 + m)

    def violation(
        self, x: float, y: float, z: float, speed_m_s: float | None = None
    ) -> str | None:
        """Why (x, y, z) is refused, or None when it is inside the fence."""
        if not all(math.isfinite(v) for v in (x, y, z)):
            return f'position ({x}, {y}, {z}) is not finite'
        for axis, v, (lo, hi) in zip('xyz', (x, y, z), self.box()):
            if not lo <= v <= hi:
                return (
                    f'{axis}={v:.2f} m outside the grid volume [{lo:.1f}, {hi:.1f}] '
                    f'(margin {self.margin_m:g} m)'
                )
        if z > self.max_altitude_m:
            return f'altitude {z:.2f} m above the maximum {self.max_altitude_m:g} m'
        if speed_m_s is not None and not 0 < speed_m_s <= self.max_speed_m_s:
            return f'speed {speed_m_s:g} m/s outside (0, {self.max_speed_m_s:g}] m/s'
        return None

    def check(self, x: float, y: float, z: float, speed_m_s: float | None = None) -> None:
        reason = self.violation(x, y, z, speed_m_s)
        if reason is not None:
            raise GeofenceError(f'geofence: {reason}')


def episode_cells(
    start_cell: Sequence[int],
    actions: Iterable[int],
    max_range: int = 4,
    grid: GridSpec = PAPER_GRID,
) -> list[Cell]:
    """The viewpoints of one episode: the start cell, then the cell after each move.

    Actions are flat indices (``ludo_msgs_py.actions``). A stop ends the path; a move out of the
    grid ends the episode without a viewpoint (the environment's out-of-bounds rule), so it is
    not part of the flown path.
    """
    cell = tuple(int(c) for c in start_cell)
    if len(cell) != 3 or not grid.contains(cell):
        raise ValueError(f'start cell {list(start_cell)} is not a cell of the grid {grid.shape}')
    cells: list[Cell] = [cell]  # type: ignore[list-item]
    for flat in actions:
        kind, rng = from_flat(int(flat), max_range)
        if kind is ActionType.STOP:
            break
        delta = displacement(kind, rng)
        nxt = tuple(c + d for c, d in zip(cell, delta))
        if not grid.contains(nxt):
            break
        cell = nxt
        cells.append(cell)  # type: ignore[arg-type]
    return cells
