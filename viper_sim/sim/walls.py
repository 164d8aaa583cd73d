"""Occupied map cells merged into few axis-aligned boxes (a rectangle decomposition).

Greedy maximal rectangles: take the first uncovered occupied cell in row-major order,
grow it east as far as the run of uncovered occupied cells goes, then grow it north
while every cell of the next row's span is occupied and uncovered. Every occupied cell
ends up in exactly one rectangle, so the walls are exact and do not overlap.
"""

from __future__ import annotations

import numpy as np


def wall_rectangles(occupied: np.ndarray) -> np.ndarray:
    """Boolean (rows, cols) -> int array (K, 4) of [row0, col0, row1, col1] (inclusive) cell rectangles."""
    occ = np.asarray(occupied, dtype=bool)
    todo = occ.copy()
    rows, cols = todo.shape
    rects: list[tuple[int, int, int, int]] = []
    for r in range(rows):
        row = todo[r]
        while True:
            idx = np.flatnonzero(row)
            if idx.size == 0:
                break
            c0 = int(idx[0])
            # run east
            stop = np.flatnonzero(~row[c0:])
            c1 = c0 + (int(stop[0]) if stop.size else cols - c0) - 1
            # grow north while the whole span is still uncovered and occupied
            r1 = r
            while r1 + 1 < rows and todo[r1 + 1, c0 : c1 + 1].all():
                r1 += 1
            todo[r : r1 + 1, c0 : c1 + 1] = False
            rects.append((r, c0, r1, c1))
    return np.asarray(rects, dtype=np.int64).reshape(-1, 4)
