"""Cleared vs contaminated space: frontiers, recontamination, frontier points.

All grids are bool (rows, cols) over the ground truth. ``free`` is the ground-truth free
space: contamination lives in free cells that are not cleared, known or not (an unknown
free cell may hide an evader).

Recontamination (paper, eq. 1): with S = (union of the team's footprints at t) AND
(union at t+1), contamination spreads from contaminated cells through free cells not in
S: without limit for an unbounded evader (every connected region of free & ~S holding
contamination), at most ``v_e`` metres per step for a bounded one. Spread moves
4-connected for the unbounded flood (``scipy.ndimage.label``) and on an octagonal
metric for the bounded one (cross and square steps alternate; a diagonal step needs one
of its two side cells passable, so the spread never cuts an obstacle corner). The
octagonal reach is within 6 % of the Euclidean distance (longer along diagonals).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from viper_sim.errors import ViperError

_CROSS = ndimage.generate_binary_structure(2, 1)


def frontier_mask(cleared: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Cleared cells with a 4-neighbour that is free and not cleared (the boundary of the
    cleared area, obstacles excluded)."""
    cont = free & ~cleared
    near = np.zeros_like(cont)
    near[1:, :] |= cont[:-1, :]
    near[:-1, :] |= cont[1:, :]
    near[:, 1:] |= cont[:, :-1]
    near[:, :-1] |= cont[:, 1:]
    return cleared & near


def spread_unbounded(contaminated: np.ndarray, passable: np.ndarray) -> np.ndarray:
    """Contaminated cells after an arbitrarily fast evader moved: every 4-connected region
    of ``passable`` that touches contamination is contaminated (the input stays so)."""
    labels, n = ndimage.label(passable, structure=_CROSS)
    if n == 0:
        return contaminated.copy()
    # a region is reached when it holds a contaminated cell or is 4-adjacent to one
    reach = contaminated.copy()
    reach[1:, :] |= contaminated[:-1, :]
    reach[:-1, :] |= contaminated[1:, :]
    reach[:, 1:] |= contaminated[:, :-1]
    reach[:, :-1] |= contaminated[:, 1:]
    hit = np.zeros(n + 1, dtype=bool)
    hit[labels[reach & passable]] = True
    hit[0] = False
    return contaminated | hit[labels]


_CROSS_OFFS = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)], dtype=np.int64)
_DIAG_OFFS = np.array([(-1, -1), (-1, 1), (1, -1), (1, 1)], dtype=np.int64)


def spread_steps(distance_m: float, cell_size: float) -> int:
    """Number of one-cell spread steps that a bounded evader makes in one decision step."""
    return int(math.ceil(distance_m / cell_size - 1e-9))


_ORDER = np.arange(1 << 14)  # shared 0..n-1 for the de-duplication below (grown on demand)


def spread_bounded(contaminated: np.ndarray, passable: np.ndarray, steps: int) -> np.ndarray:
    """Contaminated cells after contamination moved at most ``steps`` cells (octagonal
    metric, see module doc) through ``passable`` cells. Works on the moving front only,
    so the cost follows the cells that actually change."""
    rows, cols = contaminated.shape
    W = cols + 2
    pas = np.zeros((rows + 2, cols + 2), dtype=bool)
    pas[1:-1, 1:-1] = passable
    con = np.zeros_like(pas)
    con[1:-1, 1:-1] = contaminated
    clean = pas & ~con  # cells contamination may still enter
    pas_f = pas.ravel()
    clean_f = clean.ravel()
    cross = _CROSS_OFFS[:, 0] * W + _CROSS_OFFS[:, 1]
    diag = _DIAG_OFFS[:, 0] * W + _DIAG_OFFS[:, 1]
    side1 = _DIAG_OFFS[:, 0] * W  # the row-neighbour of a diagonal step
    side2 = _DIAG_OFFS[:, 1]  # the column-neighbour
    # Start from contaminated cells 4-adjacent to clean ones. (A cell only diagonally
    # adjacent needs a passable side cell to step: that side is clean, so the cell is
    # 4-adjacent to it, or contaminated, so the side reaches the target by a cross step.)
    near = np.zeros_like(clean)
    near[1:, :] |= clean[:-1, :]
    near[:-1, :] |= clean[1:, :]
    near[:, 1:] |= clean[:, :-1]
    near[:, :-1] |= clean[:, 1:]
    front = np.flatnonzero(con & near)
    prev = front[:0]
    stamp = np.empty(pas_f.size, dtype=np.int64)  # for de-duplication without sorting
    global _ORDER
    for it in range(steps):
        if len(front) == 0 and len(prev) == 0:
            break
        cand = (front[:, None] + cross[None, :]).ravel()
        if it % 2 == 1:  # square step: cells added in the last two steps may also move diagonally
            src = np.concatenate([front, prev])
            dg = src[:, None] + diag[None, :]
            corner_ok = pas_f[src[:, None] + side1[None, :]] | pas_f[src[:, None] + side2[None, :]]
            cand = np.concatenate([cand, dg[corner_ok]])
        cand = cand[clean_f[cand]]
        # keep one copy of each cell: the position written last wins
        if len(cand) > len(_ORDER):
            _ORDER = np.arange(2 * len(cand))
        order = _ORDER[: len(cand)]
        stamp[cand] = order
        cand = cand[stamp[cand] == order]
        clean_f[cand] = False
        prev, front = front, cand
    return contaminated | (passable & ~clean[1:-1, 1:-1])


def frontier_points(frontier: np.ndarray, uncovered: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """Subsample frontier cells: one point per ``block`` x ``block`` tile that holds frontier.

    Returns (cells (P, 2) int64, uncovered (P,) bool). The point of a tile is its first
    uncovered frontier cell in row-major order if it has one, else its first frontier
    cell, so a tile with any uncovered frontier yields an uncovered point.
    """
    rows, cols = frontier.shape
    flat = np.flatnonzero(frontier)
    if len(flat) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=bool)
    r, c = np.divmod(flat, cols)
    tile = (r // block) * ((cols + block - 1) // block) + (c // block)
    unc = uncovered.ravel()[flat]
    order = np.lexsort((flat, ~unc, tile))  # by tile, uncovered first, then row-major
    tile_sorted = tile[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = tile_sorted[1:] != tile_sorted[:-1]
    pick = order[first]
    return np.stack([r[pick], c[pick]], axis=1), unc[pick]


# ----------------------------------------------------------------------------- conservative clearing


def sense_cells(occ_map, nearest_free: np.ndarray, points_xy: np.ndarray) -> np.ndarray:
    """The flat cell each world point senses from: its cell, clipped to the map; a point in a
    wall (a drifted position) senses from the nearest free cell (``nearest_free``, flat)."""
    rc = occ_map.world_to_cell(np.asarray(points_xy, float).reshape(-1, 2))
    rc[:, 0] = np.clip(rc[:, 0], 0, occ_map.rows - 1)
    rc[:, 1] = np.clip(rc[:, 1], 0, occ_map.cols - 1)
    return nearest_free[rc[:, 0] * occ_map.cols + rc[:, 1]]


def disk_cells(occ_map, centre_xy, radius_m: float, nearest_free: np.ndarray | None = None) -> np.ndarray:
    """Flat indices of the free cells an agent truly within ``radius_m`` of ``centre_xy`` may sense
    from. Walls inside the disk do not narrow it: the centre is only an estimate, so the true position
    may lie on the far side of a wall from it (and drones flying over mock-up walls do cross them).

    The world senses from the nearest free cell of a point that lies in a wall (``sense_cells``).
    With ``nearest_free`` (the world's flat map of it) that is exact: the sense cells of every cell
    overlapping the disk, free or not, however thick a wall under it is. Without it, every free cell
    overlapping the disk, widened by one cell (walls of one cell; not for a radius of 0)."""
    cell = occ_map.cell_size
    c = np.asarray(centre_xy, float).reshape(2)
    if nearest_free is not None:
        reach = radius_m + cell * math.sqrt(0.5)  # a cell overlaps the disk when its centre is this close
        r0, c0 = occ_map.world_to_cell(c - reach)
        r1, c1 = occ_map.world_to_cell(c + reach)
        r0, c0 = max(int(r0), 0), max(int(c0), 0)
        r1, c1 = min(int(r1), occ_map.rows - 1), min(int(c1), occ_map.cols - 1)
        if r1 < r0 or c1 < c0:  # the disk lies off the map: a point there senses from its clipped cell
            rc = np.clip(occ_map.world_to_cell(c[None, :])[0], 0, [occ_map.rows - 1, occ_map.cols - 1])
            return np.unique(nearest_free[[rc[0] * occ_map.cols + rc[1]]]).astype(np.int64)
        rr, cc = np.mgrid[r0:r1 + 1, c0:c1 + 1]
        xy = occ_map.cell_to_world(np.stack([rr, cc], axis=-1))
        near = np.linalg.norm(xy - c, axis=-1) <= reach
        near[np.unravel_index(np.argmin(np.linalg.norm(xy - c, axis=-1)), near.shape)] = True  # the centre's own cell
        return np.unique(nearest_free[(rr[near] * occ_map.cols + cc[near]).ravel()]).astype(np.int64)
    # overlapping the disk (half a diagonal), + one cell for a point in a wall (none for an exact position)
    reach = radius_m + cell * (math.sqrt(0.5) + (1.0 if radius_m > 0 else 0.0))
    r0, c0 = occ_map.world_to_cell(c - reach)
    r1, c1 = occ_map.world_to_cell(c + reach)
    r0, c0 = max(int(r0), 0), max(int(c0), 0)
    r1, c1 = min(int(r1), occ_map.rows - 1), min(int(c1), occ_map.cols - 1)
    if r1 < r0 or c1 < c0:
        return np.zeros(0, dtype=np.int64)
    rr, cc = np.mgrid[r0:r1 + 1, c0:c1 + 1]
    xy = occ_map.cell_to_world(np.stack([rr, cc], axis=-1))
    inside = (np.linalg.norm(xy - c, axis=-1) <= reach) & occ_map.free[r0:r1 + 1, c0:c1 + 1]
    rows, cols = np.nonzero(inside)
    return (rows + r0) * occ_map.cols + (cols + c0)


def guaranteed_footprints(points_xy: np.ndarray, margins_m: np.ndarray, footprints_of_cells, occ_map,
                          sensor_range: float, nominal: list | None = None,
                          nearest_free: np.ndarray | None = None) -> list[np.ndarray]:
    """For each sensing point, the cells seen from *every* position within its margin (metres).

    The conservative clearing mode (``sensing.clearing: conservative``): an agent that
    believes it is at p but may be anywhere within m of it can only vouch for the cells
    seen from all of that disk. The world senses from cells, so these are the cells in the
    footprint of every free cell the agent could sense from (``disk_cells``: overlapping the
    disk, on either side of any wall in it, and with ``nearest_free`` the cell a point in a
    wall senses from) and within ``sensor_range - m - one cell`` of p (a position and its
    cell's centre differ by up to half a cell diagonal).

    ``footprints_of_cells(flat cells) -> list of flat index arrays`` gives the nominal
    footprints; ``nominal`` (optional) those of ``points_xy`` already computed, kept as
    they are where the margin is 0. Returns flat index arrays (int64).
    """
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    margins = np.broadcast_to(np.asarray(margins_m, float), (len(pts),))
    if (margins < 0).any() or not np.isfinite(margins).all():
        raise ViperError(f"guaranteed_footprints: margins must be finite and >= 0, got {margins.tolist()}.")
    out: list[np.ndarray] = []
    cell = occ_map.cell_size
    for k, (p, m) in enumerate(zip(pts, margins)):
        if m <= 0 and nominal is not None:
            out.append(np.asarray(nominal[k], dtype=np.int64))
            continue
        cells = disk_cells(occ_map, p, float(m), nearest_free)
        if m >= sensor_range - cell or not len(cells):
            out.append(np.zeros(0, dtype=np.int64))
            continue
        fps = footprints_of_cells(cells)
        # seen from every cell: counted once per footprint (a footprint lists a cell once)
        counts = np.bincount(np.concatenate(fps), minlength=occ_map.rows * occ_map.cols)
        common = np.flatnonzero(counts == len(fps))
        if len(common) and m > 0:
            rc = np.stack(np.divmod(common, occ_map.cols), axis=1)
            d = np.linalg.norm(occ_map.cell_to_world(rc) - p[None, :], axis=1)
            common = common[d <= sensor_range - m - cell]
        out.append(common)
    return out
