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
