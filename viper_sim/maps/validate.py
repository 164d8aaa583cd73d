"""Map validation and topology helpers (free components, obstacle islands).

Connectivity: free space is connected through cell *edges* (4-connectivity):
an agent cannot squeeze diagonally between two obstacle cells that touch at a
corner. Obstacles are then connected through edges and corners (8-connectivity),
the dual choice that makes "islands" equal the number of holes (independent
loops) of the free space. All 4000 shared ViPER maps pass with this choice
(one 4-connected free component and one island each; see tests/test_maps_io.py).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from viper_sim.errors import MapError
from viper_sim.maps.occupancy import FREE, OccupancyMap

FREE_STRUCTURE = ndimage.generate_binary_structure(2, 1)  # 4-connectivity for free space
OBSTACLE_STRUCTURE = ndimage.generate_binary_structure(2, 2)  # 8-connectivity for obstacles


def free_components(occ_map: OccupancyMap) -> tuple[np.ndarray, int]:
    """Label the 4-connected free regions: (labels int32 (rows, cols), 0 on obstacles; count)."""
    labels, count = ndimage.label(occ_map.cells == FREE, structure=FREE_STRUCTURE)
    return labels, int(count)


def obstacle_components(occ_map: OccupancyMap) -> tuple[np.ndarray, int, np.ndarray]:
    """Label the 8-connected obstacle regions: (labels, count, touches_border bool (count,))."""
    labels, count = ndimage.label(occ_map.cells != FREE, structure=OBSTACLE_STRUCTURE)
    edge = np.concatenate([labels[0, :], labels[-1, :], labels[:, 0], labels[:, -1]])
    touches = np.zeros(count + 1, dtype=bool)
    touches[edge] = True
    return labels, int(count), touches[1:]


def count_islands(occ_map: OccupancyMap) -> int:
    """Obstacle components that do not touch the map edge (= independent loops of the free space)."""
    _, count, touches = obstacle_components(occ_map)
    return int(count - touches.sum())


def has_obstacle_border(occ_map: OccupancyMap) -> bool:
    """True when every cell on the outer edge of the map is an obstacle."""
    c = occ_map.cells
    return bool((c[0, :] != FREE).all() and (c[-1, :] != FREE).all() and (c[:, 0] != FREE).all() and (c[:, -1] != FREE).all())


def validate_map(occ_map: OccupancyMap, *, require_start: bool = False, require_connected: bool = True) -> OccupancyMap:
    """Raise MapError (one sentence naming the map) unless the map is usable; return it unchanged.

    Checks: some free space; a start cell when ``require_start``; the start in free
    space; a single connected free region when ``require_connected``.
    """
    name = occ_map.name
    n_free = int((occ_map.cells == FREE).sum())
    if n_free == 0:
        raise MapError(f"{name}: the map has no free space (every one of its {occ_map.rows} x {occ_map.cols} cells is an obstacle).")
    if occ_map.start is None:
        if require_start:
            raise MapError(f"{name}: the map has no start cell (no start marker in the file and no start given).")
    else:
        r, c = occ_map.start
        if occ_map.cells[r, c] != FREE:  # OccupancyMap checks this too; kept for maps mutated after construction
            raise MapError(f"{name}: start cell {(r, c)} is inside an obstacle.")
    if require_connected:
        labels, count = free_components(occ_map)
        if count > 1:
            sizes = np.bincount(labels.ravel())[1:]
            sizes = np.sort(sizes)[::-1]
            raise MapError(
                f"{name}: the free space falls into {count} disconnected regions (sizes {', '.join(str(int(s)) for s in sizes[:5])}"
                f"{', ...' if count > 5 else ''} cells); expected one 4-connected region."
            )
    return occ_map
