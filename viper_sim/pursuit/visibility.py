"""Line of sight on the grid: sensor footprints (ray fan) and segment tests.

Two kinds of lines are used, both in cell units (a cell is a unit square centred on
its integer (row, col)):

- ``supercover_offsets``: every cell the straight segment touches (corners included).
  Used for graph edges, so an edge never grazes an obstacle corner.
- Bresenham lines: one cell per step of the major axis (8-connected). Used for
  the sensor footprint, on a transparency grid whose diagonal gaps have been sealed
  (``seal_diagonal_gaps``), so that rays cannot slip between two obstacle cells that
  touch only at a corner: on such a grid every wall is 4-connected and no 8-connected
  ray can cross it.

``VisibilityFan`` precomputes, for one sensor radius, a fan of Bresenham rays from the
origin to every rim cell of the disc (plus a ray to each cell those miss), as index
arrays. A footprint is then: gather the disc's transparency, a cumulative AND along
every ray, and an OR over the rays through each cell: a cell is seen when some
straight line from the origin reaches it unobstructed (the first opaque cell on a line
is seen too: that is how obstacles get revealed). Up to 64 origins are done at once,
one bit each in uint64 words.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def bresenham_offsets(dr: int, dc: int) -> np.ndarray:
    """Cells (k, 2) of the 8-connected line from (0, 0) to (dr, dc), both ends included."""
    n = max(abs(dr), abs(dc))
    if n == 0:
        return np.zeros((1, 2), dtype=np.int64)
    t = np.arange(n + 1) / n
    # floor(x + 0.5) rounds halves consistently upward, so the line is deterministic
    r = np.floor(t * dr + 0.5).astype(np.int64)
    c = np.floor(t * dc + 0.5).astype(np.int64)
    return np.stack([r, c], axis=1)


@lru_cache(maxsize=4096)
def _supercover_cached(dr: int, dc: int) -> np.ndarray:
    cells = [(0, 0)]
    ystep = 1 if dr > 0 else -1
    xstep = 1 if dc > 0 else -1
    dy, dx = abs(dr), abs(dc)
    ddy, ddx = 2 * dy, 2 * dx
    y = x = 0
    # Dedu's supercover: like Bresenham, but also emits the cells the segment clips
    # between two major-axis steps, and both cells when it passes through a corner.
    if ddx >= ddy:
        errorprev = error = dx
        for _ in range(dx):
            x += xstep
            error += ddy
            if error > ddx:
                y += ystep
                error -= ddx
                if error + errorprev < ddx:
                    cells.append((y - ystep, x))
                elif error + errorprev > ddx:
                    cells.append((y, x - xstep))
                else:
                    cells.append((y - ystep, x))
                    cells.append((y, x - xstep))
            cells.append((y, x))
            errorprev = error
    else:
        errorprev = error = dy
        for _ in range(dy):
            y += ystep
            error += ddx
            if error > ddy:
                x += xstep
                error -= ddy
                if error + errorprev < ddy:
                    cells.append((y, x - xstep))
                elif error + errorprev > ddy:
                    cells.append((y - ystep, x))
                else:
                    cells.append((y, x - xstep))
                    cells.append((y - ystep, x))
            cells.append((y, x))
            errorprev = error
    out = np.array(cells, dtype=np.int64)
    out.setflags(write=False)
    return out


def supercover_offsets(dr: int, dc: int) -> np.ndarray:
    """Cells (k, 2) touched by the segment from (0, 0) to (dr, dc) (corners count), ends included.

    Symmetric: the cells for (-dr, -dc) are the negation of these (as a set).
    """
    dr, dc = int(dr), int(dc)
    # Walk from the canonical end so that a->b and b->a give the same set of cells.
    if (dr, dc) < (0, 0):
        return -_supercover_cached(-dr, -dc)
    return _supercover_cached(dr, dc)


def seal_diagonal_gaps(transparent: np.ndarray) -> np.ndarray:
    """Copy of a transparency grid where every diagonal gap between two opaque cells is closed.

    In a 2x2 block with opaque cells on one diagonal and transparent ones on the other,
    one transparent cell (deterministically, the one in the upper row) is made opaque,
    repeated until no such block remains. The sealed cells stay free space; they only
    stop sight, so sight never passes where a 4-connected evader could not.
    """
    t = np.array(transparent, dtype=bool, copy=True)
    for _ in range(t.size):
        a = t[:-1, :-1]
        b = t[:-1, 1:]
        c = t[1:, :-1]
        d = t[1:, 1:]
        # pattern 1: a, d opaque; b, c transparent -> seal b (row r, col c+1)
        p1 = ~a & ~d & b & c
        # pattern 2: b, c opaque; a, d transparent -> seal a
        p2 = ~b & ~c & a & d
        if not (p1.any() or p2.any()):
            break
        t[:-1, 1:][p1] = False
        t[:-1, :-1][p2 & ~p1] = False
    return t


@lru_cache(maxsize=16)
def _visibility_rays(radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The disc of ``radius`` cells and a fan of Bresenham rays covering it.

    Returns (dr, dc, rays, order, starts, R): the disc cells (origin first); rays
    (L, n_rays) as indices into those cells, from the origin to every rim cell, plus a
    ray to each cell the rim rays miss (padded by repeating the last cell); and
    ``order`` / ``starts``, which group the ray elements by cell for a reduce.
    """
    R = int(np.floor(radius))
    rr, cc = np.mgrid[-R : R + 1, -R : R + 1]
    inside = rr * rr + cc * cc <= radius * radius + 1e-9
    d2 = (rr * rr + cc * cc)[inside]
    order0 = np.argsort(d2, kind="stable")
    dr = rr[inside][order0]
    dc = cc[inside][order0]
    index = -np.ones((2 * R + 1, 2 * R + 1), dtype=np.int64)
    index[dr + R, dc + R] = np.arange(len(dr))
    pad = np.zeros((2 * R + 3, 2 * R + 3), dtype=bool)
    pad[1:-1, 1:-1] = inside
    rim = inside & ~(pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:])
    rays: list[np.ndarray] = []
    covered = np.zeros(len(dr), dtype=bool)

    def add(r: int, c: int) -> None:
        cells = bresenham_offsets(r, c)
        idx = index[cells[:, 0] + R, cells[:, 1] + R]
        if (idx < 0).any():  # cut the ray at its first cell outside the disc
            idx = idx[: int(np.argmax(idx < 0))]
        rays.append(idx)
        covered[idx] = True

    for r, c in zip(rr[rim].tolist(), cc[rim].tolist()):
        add(r, c)
    for k in np.flatnonzero(~covered):  # rim rays can miss a few cells between them
        if not covered[k]:
            add(int(dr[k]), int(dc[k]))
    L = max(len(x) for x in rays)
    ray_arr = np.empty((L, len(rays)), dtype=np.int64)
    for j, x in enumerate(rays):
        ray_arr[: len(x), j] = x
        ray_arr[len(x) :, j] = x[-1]
    flat = ray_arr.ravel()
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(len(dr)))
    assert np.array_equal(np.unique(flat), np.arange(len(dr)))
    return dr, dc, ray_arr, order, starts, R


class VisibilityFan:
    """Sensor footprints within ``radius`` cells on a map of ``shape`` (rows, cols).

    A cell is seen when some ray of the fan (straight Bresenham lines from the origin)
    reaches it with every earlier cell transparent. Use ``padded(transparent)`` once per
    transparency grid, then ``footprints(padded_flat, origins_rc)``; up to 64 origins are
    processed at once, bit-parallel.
    """

    def __init__(self, radius_cells: float, shape: tuple[int, int]):
        # No cell of the map lies farther than its diagonal from an origin in it: a longer range sees
        # nothing more, and its fan (memory ~ radius squared) would not fit (1000 m at 0.4 m cells: 26 GiB).
        self.radius_cells = min(float(radius_cells), float(np.hypot(shape[0], shape[1])) + 1.0)
        dr, dc, rays, order, starts, R = _visibility_rays(self.radius_cells)
        self.R = R
        self.rows, self.cols = int(shape[0]), int(shape[1])
        self.pad = R + 1
        self.pwidth = self.cols + 2 * self.pad
        self._dr, self._dc = dr, dc
        self._rays = rays
        self._order = order
        self._starts = starts
        self._off_pad = (dr * self.pwidth + dc).astype(np.int64)
        self._window = 2 * R + 1
        self._local = (dr + R) * self._window + (dc + R)  # disc cell -> index in its window
        self.n_cells = len(dr)
        self.n_rays = rays.shape[1]
        # padded flat index -> map flat index (-1 in the margin)
        p = self.pad
        to_map = -np.ones((self.rows + 2 * p, self.cols + 2 * p), dtype=np.int64)
        to_map[p:-p, p:-p] = np.arange(self.rows * self.cols).reshape(self.rows, self.cols)
        self._to_map = to_map.ravel()

    def padded(self, transparent: np.ndarray) -> np.ndarray:
        """Flat bool copy of ``transparent`` with an opaque margin wide enough for the disc."""
        p = self.pad
        out = np.zeros((self.rows + 2 * p, self.cols + 2 * p), dtype=bool)
        out[p:-p, p:-p] = transparent
        return out.ravel()

    def footprints(self, padded_flat: np.ndarray, origins_rc: np.ndarray) -> list[np.ndarray]:
        """For each origin (row, col), the flat map indices (int64, ascending within each
        Chebyshev ring) of the cells it sees. The first opaque cell along a line is seen.
        Sight always leaves the origin cell, even an opaque one.
        """
        origins_rc = np.asarray(origins_rc, dtype=np.int64).reshape(-1, 2)
        k = len(origins_rc)
        if k == 0:
            return []
        p = self.pad
        o_pad = (origins_rc[:, 0] + p) * self.pwidth + (origins_rc[:, 1] + p)
        out: list[np.ndarray] = []
        for s0 in range(0, k, 64):
            out.extend(self._batch(padded_flat, origins_rc[s0 : s0 + 64], o_pad[s0 : s0 + 64]))
        return out

    def _batch(self, padded_flat: np.ndarray, origins_rc: np.ndarray, o_pad: np.ndarray) -> list[np.ndarray]:
        k = len(o_pad)
        n = self.n_cells
        # the (2R+1)^2 window around each origin (contiguous row copies), then its disc cells
        w = self._window
        grid = padded_flat.view(np.uint8).reshape(-1, self.pwidth)
        views = np.lib.stride_tricks.sliding_window_view(grid, (w, w))
        p = self.pad - self.R
        trans = views[origins_rc[:, 0] + p, origins_rc[:, 1] + p].reshape(k, w * w)[:, self._local]  # (k, n_cells)
        # Bit-parallel over origins: bit i of each uint64 word is origin i, so every ray
        # operation below is one vector operation whatever the number of origins.
        tw = _BIT_WEIGHTS[:k] @ trans.astype(np.uint64)
        tw[0] = ~np.uint64(0)  # sight always leaves the origin (an agent on a sealed cell still sees)
        # along each ray: open through cell j = AND of transparency up to j; j is seen
        # when everything before it is open
        ray_open = np.bitwise_and.accumulate(tw[self._rays], axis=0)
        ray_seen = np.empty_like(ray_open)
        ray_seen[0] = ~np.uint64(0)
        ray_seen[1:] = ray_open[:-1]
        # a cell is seen when any ray sees it
        seen_w = np.bitwise_or.reduceat(ray_seen.ravel()[self._order], self._starts)
        seen = np.unpackbits(seen_w.view(np.uint8).reshape(n, 8), axis=1, bitorder="little", count=k)
        idx = np.flatnonzero(seen.T)
        oi = idx // n
        cell = self._to_map[o_pad[oi] + self._off_pad[idx - oi * n]]
        ok = cell >= 0
        bounds = np.searchsorted(oi[ok], np.arange(k + 1))
        flat = cell[ok]
        return [flat[bounds[i] : bounds[i + 1]] for i in range(k)]


_BIT_WEIGHTS = np.uint64(1) << np.arange(64, dtype=np.uint64)


def segments_clear(free_flat: np.ndarray, cols: int, a_rc: np.ndarray, b_rc: np.ndarray) -> np.ndarray:
    """Vectorised 8-connected line test: True where every cell from a to b is free.

    a_rc, b_rc: (m, 2) integer cells inside the map. Used for utility (frontier point
    to node), where a Bresenham line is accurate enough and fast for thousands of pairs.
    """
    a_rc = np.asarray(a_rc, dtype=np.int64)
    b_rc = np.asarray(b_rc, dtype=np.int64)
    m = len(a_rc)
    if m == 0:
        return np.zeros(0, dtype=bool)
    d = b_rc - a_rc
    n = np.maximum(np.abs(d).max(axis=1), 1)
    L = int(n.max()) + 1
    t = np.minimum(np.arange(L)[None, :] / n[:, None], 1.0)  # (m, L); samples past the end repeat b
    r = a_rc[:, 0:1] + np.floor(t * d[:, 0:1] + 0.5).astype(np.int64)
    c = a_rc[:, 1:2] + np.floor(t * d[:, 1:2] + 0.5).astype(np.int64)
    return free_flat[r * cols + c].all(axis=1)


@lru_cache(maxsize=8)
def _line_table(reach: int, cols: int) -> tuple[np.ndarray, int]:
    """Flat cell offsets of the 8-connected line to every offset within ``reach`` cells
    (Chebyshev), padded by repeating the end: ((2*reach+1)**2, reach+1) int64."""
    w = 2 * reach + 1
    dr, dc = np.divmod(np.arange(w * w), w)
    dr = dr - reach
    dc = dc - reach
    n = np.maximum(np.maximum(np.abs(dr), np.abs(dc)), 1)
    t = np.minimum(np.arange(reach + 1)[None, :] / n[:, None], 1.0)
    r = np.floor(t * dr[:, None] + 0.5).astype(np.int64)
    c = np.floor(t * dc[:, None] + 0.5).astype(np.int64)
    table = r * cols + c
    table.setflags(write=False)
    return table, w


class LineTable:
    """8-connected line tests from many cell pairs at once, within ``reach`` cells.

    The same lines as ``segments_clear`` (so results agree exactly), with each offset's
    cells precomputed for a map ``cols`` wide.
    """

    def __init__(self, reach: int, cols: int):
        self.reach = int(reach)
        self.cols = int(cols)
        self._table, self._w = _line_table(self.reach, self.cols)

    def clear(self, free_flat: np.ndarray, a_rc: np.ndarray, b_rc: np.ndarray) -> np.ndarray:
        """True where every cell of the line from a to b (|b - a| <= reach per axis) is free."""
        a_rc = np.asarray(a_rc, dtype=np.int64)
        b_rc = np.asarray(b_rc, dtype=np.int64)
        if len(a_rc) == 0:
            return np.zeros(0, dtype=bool)
        d = b_rc - a_rc
        key = (d[:, 0] + self.reach) * self._w + (d[:, 1] + self.reach)
        cells = (a_rc[:, 0] * self.cols + a_rc[:, 1])[:, None] + self._table[key]
        return free_flat[cells].all(axis=1)
