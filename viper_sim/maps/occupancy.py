"""The occupancy map: the one place that defines map cells and their coordinates.

Convention (used everywhere in viper-sim): ``cells[row, col]``; the *centre* of cell
(row, col) lies at world ENU coordinates

    x = origin_x + col * cell_size      (east)
    y = origin_y + row * cell_size      (north)

so row 0 is the southern edge of the map. Use :meth:`OccupancyMap.cell_to_world`
and :meth:`OccupancyMap.world_to_cell` rather than repeating the formula.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from viper_sim.errors import MapError

FREE = np.uint8(0)
OCCUPIED = np.uint8(1)


@dataclass
class OccupancyMap:
    """A 2D grid of free/occupied cells.

    cells: ``uint8`` array (rows, cols), ``FREE`` (0) or ``OCCUPIED`` (1).
    cell_size: metres per cell edge.
    origin: world (x, y) of the centre of cell (0, 0).
    start: (row, col) of the start cell, or None when the map has no marker.
    name: where the map came from (a file name, or ``generated:SEED``), used in errors.
    """

    cells: np.ndarray
    cell_size: float = 0.4
    origin: tuple[float, float] = (0.0, 0.0)
    start: tuple[int, int] | None = None
    name: str = "<array>"
    sensor_range: float | None = field(default=None)  # a map may prescribe one (Gregorin maps: 7.98 m)

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 2:
            raise MapError(f"{self.name}: cells must be a 2D array, got shape {cells.shape}.")
        if cells.dtype == bool:
            raise MapError(f"{self.name}: cells must be uint8 FREE(0)/OCCUPIED(1), got a bool array; "
                           "use OccupancyMap.from_free().")
        if not np.isin(cells, (FREE, OCCUPIED)).all():
            raise MapError(f"{self.name}: cells must hold only 0 (free) and 1 (occupied).")
        self.cells = np.ascontiguousarray(cells, dtype=np.uint8)
        if not self.cell_size > 0:
            raise MapError(f"{self.name}: cell_size must be positive, got {self.cell_size}.")
        self.origin = (float(self.origin[0]), float(self.origin[1]))
        if self.start is not None:
            r, c = int(self.start[0]), int(self.start[1])
            if not (0 <= r < self.rows and 0 <= c < self.cols):
                raise MapError(f"{self.name}: start cell {(r, c)} lies outside the {self.rows} x {self.cols} map.")
            if self.cells[r, c] != FREE:
                raise MapError(f"{self.name}: start cell {(r, c)} is inside an obstacle.")
            self.start = (r, c)

    @classmethod
    def from_free(cls, free: np.ndarray, **kwargs) -> "OccupancyMap":
        """Build from a boolean array, True where free."""
        return cls(np.where(np.asarray(free, dtype=bool), FREE, OCCUPIED).astype(np.uint8), **kwargs)

    @property
    def rows(self) -> int:
        return int(self.cells.shape[0])

    @property
    def cols(self) -> int:
        return int(self.cells.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def free(self) -> np.ndarray:
        """Boolean (rows, cols), True where free."""
        return self.cells == FREE

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent (width east, height north) in metres."""
        return (self.cols * self.cell_size, self.rows * self.cell_size)

    @property
    def free_fraction(self) -> float:
        return float(self.free.mean())

    def cell_to_world(self, rc) -> np.ndarray:
        """(row, col) or an (N, 2) array of them -> world (x, y) of the cell centres."""
        rc = np.asarray(rc, dtype=float)
        x = self.origin[0] + rc[..., 1] * self.cell_size
        y = self.origin[1] + rc[..., 0] * self.cell_size
        return np.stack([x, y], axis=-1)

    def world_to_cell(self, xy) -> np.ndarray:
        """World (x, y) or an (N, 2) array -> integer (row, col) of the containing cell (may lie outside)."""
        xy = np.asarray(xy, dtype=float)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.cell_size + 0.5)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.cell_size + 0.5)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def in_bounds(self, rc) -> np.ndarray:
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.rows) & (rc[..., 1] >= 0) & (rc[..., 1] < self.cols)

    def is_free_world(self, xy) -> np.ndarray:
        """True where world point(s) fall in a free cell inside the map."""
        rc = self.world_to_cell(xy)
        ok = self.in_bounds(rc)
        out = np.zeros(ok.shape, dtype=bool)
        r = np.clip(rc[..., 0], 0, self.rows - 1)
        c = np.clip(rc[..., 1], 0, self.cols - 1)
        out[...] = ok & (self.cells[r, c] == FREE)
        return out

    @property
    def start_xy(self) -> np.ndarray | None:
        return None if self.start is None else self.cell_to_world(self.start)

    def copy(self) -> "OccupancyMap":
        return OccupancyMap(self.cells.copy(), self.cell_size, self.origin, self.start, self.name, self.sensor_range)
