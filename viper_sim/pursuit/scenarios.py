"""Small handcrafted maps of the paper's coordination scenarios (its Fig. 9), for tests and demos.

All use 0.4 m cells, an obstacle border, and ``origin = (0, 0)`` (cell (0, 0) centred on
the world origin).
"""

from __future__ import annotations

import numpy as np

from viper_sim.maps.occupancy import OccupancyMap

CELL = 0.4


def open_room(rows: int = 40, cols: int = 40, start: tuple[int, int] | None = None) -> OccupancyMap:
    """A single empty room with a one-cell border."""
    free = np.zeros((rows, cols), dtype=bool)
    free[1:-1, 1:-1] = True
    return OccupancyMap.from_free(free, cell_size=CELL, start=start, name="open_room")


def pillar_room(size: int = 32, pillar: int = 12) -> OccupancyMap:
    """A closed square room (``size`` cells) with a square pillar (``pillar`` cells) in the
    middle: one agent cannot clear it, two can (paper Fig. 9a)."""
    free = np.zeros((size, size), dtype=bool)
    free[1:-1, 1:-1] = True
    lo = (size - pillar) // 2
    free[lo : lo + pillar, lo : lo + pillar] = False
    return OccupancyMap.from_free(free, cell_size=CELL, start=(4, 4), name="pillar_room")


def corridor_rooms(n_rooms: int = 3, room: int = 18, wall: int = 2, corridor: int = 4, door: int = 3) -> OccupancyMap:
    """A corridor along the south with ``n_rooms`` rooms north of it, one door each
    (paper Fig. 9d). Rooms are ``room`` x ``room`` cells; the corridor is ``corridor``
    cells wide. Room k spans columns ``1 + k*(room+wall) .. room + k*(room+wall)``."""
    cols = 1 + n_rooms * room + (n_rooms - 1) * wall + 1
    rows = 1 + corridor + wall + room + 1
    free = np.zeros((rows, cols), dtype=bool)
    free[1 : 1 + corridor, 1:-1] = True  # corridor
    r0 = 1 + corridor + wall
    for k in range(n_rooms):
        c0 = 1 + k * (room + wall)
        free[r0 : r0 + room, c0 : c0 + room] = True
        dc = c0 + (room - door) // 2
        free[1 + corridor : r0, dc : dc + door] = True  # door
    return OccupancyMap.from_free(free, cell_size=CELL, start=(2, 2), name="corridor_rooms")


def room_slices(occ_map: OccupancyMap, n_rooms: int = 3, room: int = 18, wall: int = 2,
                corridor: int = 4) -> list[tuple[slice, slice]]:
    """(rows, cols) slices of each room of a ``corridor_rooms`` map."""
    r0 = 1 + corridor + wall
    return [(slice(r0, r0 + room), slice(1 + k * (room + wall), 1 + k * (room + wall) + room)) for k in range(n_rooms)]
