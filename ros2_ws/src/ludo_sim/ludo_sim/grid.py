"""Viewpoint grid geometry: the one place cells, positions and camera aiming are defined.

A subregion is observed from an 11 x 11 x 5 lattice of viewpoints (40 m horizontal, 30 m
vertical spacing, layers at 120..240 m) in the local ENU frame ``ludo_map`` whose origin is the
subregion centre on the ground. A cell is (i, j, k): i indexes x (east), j indexes y (north),
k indexes z (up). Real data may use other units, so a grid is built from the sorted unique
coordinate values found in the file names (``GridSpec.from_values``); ``PAPER_GRID`` is the
layout the paper describes and the synthetic generator writes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

Cell = tuple[int, int, int]


@dataclass(frozen=True)
class GridSpec:
    xs: tuple[float, ...]  # east offsets of the columns, ascending
    ys: tuple[float, ...]  # north offsets of the rows, ascending
    zs: tuple[float, ...]  # heights of the layers, ascending

    @classmethod
    def regular(
        cls,
        nx: int = 11,
        ny: int = 11,
        nz: int = 5,
        spacing_xy: float = 40.0,
        spacing_z: float = 30.0,
        z0: float = 120.0,
    ) -> GridSpec:
        half_x, half_y = (nx - 1) / 2.0, (ny - 1) / 2.0
        return cls(
            tuple((i - half_x) * spacing_xy for i in range(nx)),
            tuple((j - half_y) * spacing_xy for j in range(ny)),
            tuple(z0 + k * spacing_z for k in range(nz)),
        )

    @classmethod
    def from_values(
        cls, xs: Iterable[float], ys: Iterable[float], zs: Iterable[float]
    ) -> GridSpec:
        """Grid discovered from data: the sorted unique values of each coordinate."""
        spec = cls(
            tuple(sorted(set(map(float, xs)))),
            tuple(sorted(set(map(float, ys)))),
            tuple(sorted(set(map(float, zs)))),
        )
        if not (spec.xs and spec.ys and spec.zs):
            raise ValueError('grid needs at least one value on each axis')
        return spec

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.xs), len(self.ys), len(self.zs)

    @property
    def num_views(self) -> int:
        nx, ny, nz = self.shape
        return nx * ny * nz

    def contains(self, cell: Cell) -> bool:
        nx, ny, nz = self.shape
        i, j, k = cell
        return 0 <= i < nx and 0 <= j < ny and 0 <= k < nz

    def cells(self) -> Iterator[Cell]:
        """All cells in view-index order."""
        nx, ny, nz = self.shape
        for k in range(nz):
            for j in range(ny):
                for i in range(nx):
                    yield (i, j, k)

    def view_index(self, cell: Cell) -> int:
        """Flat index of a cell: k-major, then j, then i (the order of ``cells()``)."""
        if not self.contains(cell):
            raise ValueError(f'cell {cell} outside grid of shape {self.shape}')
        nx, ny, _ = self.shape
        i, j, k = cell
        return (k * ny + j) * nx + i

    def cell_of_index(self, index: int) -> Cell:
        nx, ny, nz = self.shape
        if not 0 <= index < nx * ny * nz:
            raise ValueError(f'view index {index} outside 0..{nx * ny * nz - 1}')
        k, rem = divmod(index, nx * ny)
        j, i = divmod(rem, nx)
        return (i, j, k)

    def position(self, cell: Cell) -> tuple[float, float, float]:
        """ENU position (x east, y north, z up) of a cell, in the grid's units."""
        if not self.contains(cell):
            raise ValueError(f'cell {cell} outside grid of shape {self.shape}')
        i, j, k = cell
        return self.xs[i], self.ys[j], self.zs[k]

    def cell_at(self, x: float, y: float, z: float, tol: float = 1e-6) -> Cell:
        """The cell at exactly this position (within tol); ValueError otherwise."""
        cell = self.nearest_cell(x, y, z)
        px, py, pz = self.position(cell)
        if max(abs(px - x), abs(py - y), abs(pz - z)) > tol:
            raise ValueError(
                f'position ({x}, {y}, {z}) is not a grid node (nearest {cell} at ({px}, {py}, '
                f'{pz}))'
            )
        return cell

    def nearest_cell(self, x: float, y: float, z: float) -> Cell:
        """The grid cell nearest to a position (per axis), e.g. to snap a reported vehicle fix."""

        def nearest(values: tuple[float, ...], v: float) -> int:
            return min(range(len(values)), key=lambda n: abs(values[n] - v))

        return nearest(self.xs, x), nearest(self.ys, y), nearest(self.zs, z)

    def bounds(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """(min, max) per axis: the geofence of the environment's viewpoint volume."""
        return (self.xs[0], self.xs[-1]), (self.ys[0], self.ys[-1]), (self.zs[0], self.zs[-1])


PAPER_GRID = GridSpec.regular()


def axis_spacing(values: Sequence[float], tol: float = 1e-6) -> tuple[float | None, list[float]]:
    """(step, missing values) of one sorted grid axis.

    The step is the smallest gap when every gap is a whole multiple of it (the missing values
    are then the multiples that are absent); it is None for fewer than two values or when the
    gaps do not share a step. Nothing is invented: a step is returned only when the values
    themselves show it.
    """
    vals = [float(v) for v in values]
    if len(vals) < 2:
        return None, []
    gaps = [b - a for a, b in zip(vals, vals[1:])]
    step = min(gaps)
    if step <= tol:
        return None, []
    missing = []
    for a, gap in zip(vals, gaps):
        ratio = gap / step
        if abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio):
            return None, []
        missing.extend(a + k * step for k in range(1, int(round(ratio))))
    return step, missing


def look_at_centre(x: float, y: float, z: float) -> tuple[float, float]:
    """Camera (azimuth, pitch) in degrees that aims from (x, y, z) at the subregion centre.

    Azimuth is a compass heading of the optical axis: clockwise from north, in [0, 360).
    Pitch is the gimbal convention: 0 level, -90 straight down. Over the centre the camera
    looks straight down and the azimuth is defined as 0.
    """
    horizontal = math.hypot(x, y)
    if horizontal < 1e-9:
        return 0.0, -90.0
    azimuth = math.degrees(math.atan2(-x, -y)) % 360.0
    pitch = -math.degrees(math.atan2(z, horizontal))
    return azimuth, pitch


def camera_rotation(azimuth_deg: float, pitch_deg: float) -> np.ndarray:
    """World ENU -> camera rotation of a camera aimed at (azimuth, pitch), no roll: rows image
    right, image down, optical axis (the synthetic world's cameras and the full frame's model)."""
    import numpy as np  # here, not at the top: the grid module stays numpy-free for the parsers

    a, p = math.radians(azimuth_deg), math.radians(pitch_deg)
    fwd = np.array([math.cos(p) * math.sin(a), math.cos(p) * math.cos(a), math.sin(p)])
    right = np.array([math.cos(a), -math.sin(a), 0.0])
    return np.stack([right, np.cross(fwd, right), fwd])
