"""The plane a mission is flown in: the plane tangent to the Earth (a sphere of its mean radius)
at the area's south-west corner, x east and y north in cells of `cell_m` metres from that
corner, so the world's x runs along columns and y along rows (row 0 is the southern edge).

Points go onto the plane orthographically; a distance d from the corner shrinks by a fraction
(d / R)^2 / 6, 3e-6 at 30 km (tested against great-circle distances), and the sphere's own
error against the ellipsoid, a few tenths of a percent, is a fraction of a cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

EARTH_RADIUS_M = 6_371_008.8  # the mean radius (IUGG)


@dataclass(frozen=True)
class LocalPlane:
    """A grid of rows x cols cells of cell_m metres on the plane tangent at `origin`."""

    origin: tuple[float, float]
    """(latitude, longitude) of the south-west corner, degrees."""
    cell_m: float
    """A cell's side in metres."""
    rows: int
    """Cells south to north (the world's height)."""
    cols: int
    """Cells west to east (the world's width)."""

    def _basis(self) -> np.ndarray:
        """[3, 3]: the unit vectors east, north and up at the origin (rows)."""
        lat, lon = np.radians(self.origin)
        return np.array([[-math.sin(lon), math.cos(lon), 0.0],
                         [-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon),
                          math.cos(lat)],
                         [math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon),
                          math.sin(lat)]])

    def to_cells(self, lat: Any, lon: Any) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) in cells of latitudes and longitudes (degrees; arrays or numbers)."""
        lat, lon = np.radians(np.asarray(lat, np.float64)), np.radians(np.asarray(lon,
                                                                                  np.float64))
        p = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], -1)
        east, north, _ = np.moveaxis(p @ self._basis().T, -1, 0)
        scale = EARTH_RADIUS_M / self.cell_m
        return east * scale, north * scale

    def to_lat_lon(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """(latitude, longitude) in degrees of points (x, y) in cells: `to_cells` inverted."""
        scale = self.cell_m / EARTH_RADIUS_M
        e, n = np.asarray(x, np.float64) * scale, np.asarray(y, np.float64) * scale
        up = np.sqrt(np.clip(1.0 - e * e - n * n, 0.0, None))
        p = np.stack([e, n, up], -1) @ self._basis()
        lat = np.degrees(np.arcsin(np.clip(p[..., 2], -1.0, 1.0)))
        return lat, np.degrees(np.arctan2(p[..., 1], p[..., 0]))

    def inside(self, x: Any, y: Any, slack: float = 0.0) -> np.ndarray:
        """Whether points (x, y) in cells (numbers or arrays) lie in the area, its edges
        widened by `slack` cells."""
        x, y = np.asarray(x), np.asarray(y)
        return ((x >= -slack) & (x <= self.cols + slack)
                & (y >= -slack) & (y <= self.rows + slack))
