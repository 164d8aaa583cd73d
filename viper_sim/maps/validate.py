"""Map validation and topology helpers (free components, obstacle islands).

Connectivity: free space is connected through cell *edges* (4-connectivity):
an agent cannot squeeze diagonally between two obstacle cells that touch at a
corner. Obstacles are then connected through edges and corners (8-connectivity),
the dual choice that makes "islands" equal the number of holes (independent
loops) of the free space. All 4000 shared ViPER maps pass with this choice
(one 4-connected free component and one island each; see tests/test_maps_io.py).

A map can be valid and still too small to evaluate a team on: the pursuit world puts
its viewpoint nodes on a lattice ``node_spacing`` metres apart, and a run needs at
least two nodes (one edge to move along) and one node per agent in the free region
around the start. :func:`evaluation_problem` says why a map is not usable (``None``
when it is); ``eval`` and ``render-episode`` refuse such maps before writing anything,
and ``maps show`` reports the reason while still drawing the map.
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
    return bool(
        (c[0, :] != FREE).all() and (c[-1, :] != FREE).all() and (c[:, 0] != FREE).all() and (c[:, -1] != FREE).all()
    )


def validate_map(occ_map: OccupancyMap, *, require_start: bool = False, require_connected: bool = True) -> OccupancyMap:
    """Raise MapError (one sentence naming the map) unless the map is usable; return it unchanged.

    Checks: some free space; a start cell when ``require_start``; the start in free
    space; a single connected free region when ``require_connected``.
    """
    name = occ_map.name
    n_free = int((occ_map.cells == FREE).sum())
    if n_free == 0:
        raise MapError(
            f"{name}: the map has no free space "
            f"(every one of its {occ_map.rows} x {occ_map.cols} cells is an obstacle)."
        )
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
                f"{name}: the free space falls into {count} disconnected regions "
                f"(sizes {', '.join(str(int(s)) for s in sizes[:5])}"
                f"{', ...' if count > 5 else ''} cells); expected one 4-connected region."
            )
    return occ_map


def lattice_nodes(occ_map: OccupancyMap, node_spacing: float) -> int:
    """Viewpoint-lattice blocks (``node_spacing`` edge) holding free cells of the largest free region.

    An upper bound, cheap to compute, on the nodes the pursuit world can place there.
    """
    labels, count = free_components(occ_map)
    if count == 0:
        return 0
    main = labels == 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    k = max(1, int(round(node_spacing / occ_map.cell_size)))
    rows, cols = -(-occ_map.rows // k) * k, -(-occ_map.cols // k) * k
    padded = np.zeros((rows, cols), dtype=bool)
    padded[: occ_map.rows, : occ_map.cols] = main
    return int(padded.reshape(rows // k, k, cols // k, k).any(axis=(1, 3)).sum())


def evaluation_problem(occ_map: OccupancyMap, n_agents: int = 1, node_spacing: float = 4.0) -> str | None:
    """Why ``occ_map`` cannot host an evaluation run of ``n_agents`` (one sentence), or None when it can."""
    nodes = lattice_nodes(occ_map, node_spacing)
    w, h = occ_map.size_m
    if nodes < 2:
        return (
            f"{occ_map.name}: the map ({w:.1f} m x {h:.1f} m) is too small for the {node_spacing:g} m viewpoint "
            f"lattice: its free space holds {nodes} node(s), and a run needs at least 2."
        )
    if nodes < n_agents:
        return (
            f"{occ_map.name}: the free space holds at most {nodes} viewpoint nodes {node_spacing:g} m apart, "
            f"fewer than the {n_agents} agents."
        )
    return None
