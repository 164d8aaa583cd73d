"""Seeded dungeon maps of the ViPER family.

What the shared ViPER maps look like (every 10th of the 4000 training maps, at the
5 m tile level; see README.md here): every 25 px tile is entirely free or entirely
obstacle; the outer ring of tiles is obstacle; 34.5-50.7 % of tiles are free;
88.5 % of free tiles lie in some 2 x 2 free block (rooms 2-3 tiles across, a few
merged into L/T shapes; median 19 such room regions), the rest are 1-tile
corridors and doors; walls are at least one tile thick; no checkerboard
(diagonal-only) contacts; dead ends in only 2 of the 400; one obstacle island.

The generator works on that tile grid, then rasterises it to cells (a cell is
free only when every tile it overlaps is free: the same min-pooling the PNG loader
applies; at 5 m tiles and 0.4 m cells a tile is 12.5 cells):

1. grow a tree-shaped free region from one room by attaching rooms behind a 1-tile
   door, rooms at the end of a straight 1-tile corridor, or (rarely) rooms merged
   along a wide opening; reject any addition that encloses an obstacle island,
   makes a checkerboard contact or leaves a dead end;
2. open short corridors through walls between two parts of the region, one loop
   (one new island) at a time, until there are ``islands`` islands;
3. keep growing with the island count held, until the drawn free fraction is met.

Every random choice comes from ``numpy.random.default_rng([seed, attempt])`` and
all iteration is over arrays in index order, so a seed gives identical cells on
every machine. The constraints are checked on the final cells; a draw that misses
them is retried with the next attempt number.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from viper_sim.errors import ConfigError, MapError
from viper_sim.maps.occupancy import FREE, OCCUPIED, OccupancyMap
from viper_sim.maps.validate import (
    OBSTACLE_STRUCTURE,
    count_islands,
    free_components,
    has_obstacle_border,
    validate_map,
)

MAX_ATTEMPTS = 50
_P_MERGE = 0.02  # share of additions that merge a room into the region (L/T shapes)
_P_DOOR = 0.7  # share that put a room behind a 1-tile door; the rest use a longer corridor
_EPS = 1e-9


def generate_dungeon(
    seed: int,
    *,
    tiles: int = 20,
    tile_size: float = 5.0,
    cell_size: float = 0.4,
    islands: int = 1,
    free_range: tuple[float, float] = (0.34, 0.51),
    room_sizes: tuple[int, int] = (2, 3),
    corridor_max: int = 5,
) -> OccupancyMap:
    """A seeded dungeon map: ``tiles`` x ``tiles`` tiles of ``tile_size`` metres, obstacle border,
    one 4-connected free region, exactly ``islands`` obstacle islands, free fraction (of all
    cells) within ``free_range``, start cell at the centre of a room tile.

    room_sizes: (min, max) room edge in tiles. corridor_max: longest straight corridor in tiles.
    Raises ConfigError for impossible parameters and MapError when no attempt meets the constraints.
    """
    _check_args(seed, tiles, tile_size, cell_size, islands, free_range, room_sizes, corridor_max)

    def cell_fraction(grid: np.ndarray) -> float:
        return float(np.count_nonzero(rasterise_tiles(grid, tile_size, cell_size) == FREE)) / n_cells

    n_cells = int(round(tiles * tile_size / cell_size)) ** 2
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([int(seed), attempt])
        grid = _grow_tiles(rng, tiles, islands, free_range, room_sizes, corridor_max, cell_fraction)
        if grid is None:
            continue
        cells = rasterise_tiles(grid, tile_size, cell_size)
        start = _pick_start(rng, grid, tile_size, cell_size, cells)
        if start is None:
            continue
        occ = OccupancyMap(cells, cell_size=cell_size, origin=(cell_size / 2.0, cell_size / 2.0), start=start,
                           name=f"generated:{seed}")
        if check_dungeon(occ, islands=islands, free_range=free_range) is None:
            return validate_map(occ, require_start=True)
    raise MapError(
        f"generated:{seed}: no dungeon with {islands} island(s) and free fraction in {free_range} "
        f"found in {MAX_ATTEMPTS} attempts "
        f"on a {tiles} x {tiles} tile grid; widen free_range or change islands."
    )


def check_dungeon(occ: OccupancyMap, *, islands: int, free_range: tuple[float, float]) -> str | None:
    """None when the map meets the generator's constraints, else what it misses (one phrase)."""
    ff = occ.free_fraction
    if not (free_range[0] <= ff <= free_range[1]):
        return f"free fraction {ff:.3f} outside {free_range}"
    if not has_obstacle_border(occ):
        return "free cells on the map edge"
    _, n = free_components(occ)
    if n != 1:
        return f"{n} free components"
    k = count_islands(occ)
    if k != islands:
        return f"{k} islands instead of {islands}"
    if occ.start is None or occ.cells[occ.start] != FREE:
        return "no free start cell"
    return None


def _check_args(seed, tiles, tile_size, cell_size, islands, free_range, room_sizes, corridor_max) -> None:
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}.")
    if not isinstance(tiles, (int, np.integer)) or tiles < 5:
        raise ConfigError(f"tiles must be an integer >= 5, got {tiles!r}.")
    if not (tile_size > 0 and cell_size > 0):
        raise ConfigError(f"tile_size and cell_size must be positive, got {tile_size} and {cell_size}.")
    n_cells = tiles * tile_size / cell_size
    if abs(n_cells - round(n_cells)) > 1e-6:
        raise ConfigError(f"tiles * tile_size / cell_size must be a whole number of cells, got {n_cells:.4f}.")
    if tile_size < 2 * cell_size:
        raise ConfigError(f"tile_size {tile_size} m must be at least two cells ({2 * cell_size} m).")
    if not isinstance(islands, (int, np.integer)) or islands < 0:
        raise ConfigError(f"islands must be a non-negative integer, got {islands!r}.")
    lo, hi = free_range
    if not (0.0 < lo < hi < 1.0):
        raise ConfigError(f"free_range must satisfy 0 < low < high < 1, got {free_range}.")
    if hi > 0.62:
        raise ConfigError(f"free_range high {hi} is above 0.62; 1-tile walls cannot leave that much free space.")
    if not (1 <= room_sizes[0] <= room_sizes[1] <= tiles - 2):
        raise ConfigError(f"room_sizes must satisfy 1 <= min <= max <= tiles - 2, got {room_sizes}.")
    if corridor_max < 1:
        raise ConfigError(f"corridor_max must be >= 1, got {corridor_max}.")
    interior = (tiles - 2) ** 2
    if islands > interior // 12:
        raise ConfigError(f"{islands} islands do not fit a {tiles} x {tiles} tile grid (at most {interior // 12}).")


# ---------------------------------------------------------------- tile grid


def _islands_of(free: np.ndarray) -> int:
    labels, count = ndimage.label(~free, structure=OBSTACLE_STRUCTURE)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    return int(count - np.count_nonzero(edge))


def _has_checkerboard(free: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> bool:
    """Any 2 x 2 window with only a diagonal pair free (or obstacle) in rows r0..r1, cols c0..c1
    (inclusive, padded by 1)."""
    r0, c0 = max(r0 - 1, 0), max(c0 - 1, 0)
    r1, c1 = min(r1 + 1, free.shape[0] - 1), min(c1 + 1, free.shape[1] - 1)
    w = free[r0 : r1 + 1, c0 : c1 + 1]
    a, b, c, d = w[:-1, :-1], w[:-1, 1:], w[1:, :-1], w[1:, 1:]
    return bool(np.any((a == d) & (b == c) & (a != b)))


def _dead_ends(free: np.ndarray) -> int:
    f = np.pad(free.astype(np.int8), 1)
    deg = f[:-2, 1:-1] + f[2:, 1:-1] + f[1:-1, :-2] + f[1:-1, 2:]
    return int(np.count_nonzero(free & (deg <= 1)))


def _frontier_tiles(free: np.ndarray) -> np.ndarray:
    """Obstacle tiles inside the border that touch a free tile by an edge, as (k, 2) in index order."""
    f = free
    touch = np.zeros_like(f)
    touch[1:, :] |= f[:-1, :]
    touch[:-1, :] |= f[1:, :]
    touch[:, 1:] |= f[:, :-1]
    touch[:, :-1] |= f[:, 1:]
    touch &= ~f
    touch[0, :] = touch[-1, :] = touch[:, 0] = touch[:, -1] = False
    return np.argwhere(touch)


def _propose(rng: np.random.Generator, free: np.ndarray, room_sizes: tuple[int, int], corridor_max: int,
             cand: np.ndarray):
    """A candidate addition at a random wall tile touching the region: (rects, contact allowance) or None.

    Three kinds, as seen in the ViPER maps: a room behind a 1-tile door; a straight
    1-tile corridor ending in a room; a room merged into the region along a wider
    opening (this makes the L and T shaped rooms).
    """
    T = free.shape[0]
    if len(cand) == 0:  # cand: _frontier_tiles(free), computed once per region state
        return None
    r, c = (int(v) for v in cand[rng.integers(len(cand))])
    dirs = ((1, 0), (-1, 0), (0, 1), (0, -1))
    away = [d for d in dirs if free[r - d[0], c - d[1]]]
    dr, dc = away[rng.integers(len(away))]
    rects = []
    kind = rng.random()
    if kind < _P_MERGE:
        anchor_r, anchor_c = r, c  # the room itself touches the region
        allowance = 1 + int(rng.integers(1, room_sizes[1] + 1))
    else:
        length = 1 if kind < _P_MERGE + _P_DOOR else int(rng.integers(2, corridor_max + 1))
        er, ec = r + dr * (length - 1), c + dc * (length - 1)
        rects.append((min(r, er), max(r, er), min(c, ec), max(c, ec)))
        anchor_r, anchor_c = er + dr, ec + dc
        allowance = 1  # only the door / corridor mouth touches the region
    h = int(rng.integers(room_sizes[0], room_sizes[1] + 1))
    w = int(rng.integers(room_sizes[0], room_sizes[1] + 1))
    if dr != 0:  # the room contains the anchor and extends away from the region
        rr0 = anchor_r if dr > 0 else anchor_r - h + 1
        cc0 = anchor_c - int(rng.integers(w))
    else:
        cc0 = anchor_c if dc > 0 else anchor_c - w + 1
        rr0 = anchor_r - int(rng.integers(h))
    rects.append((rr0, rr0 + h - 1, cc0, cc0 + w - 1))
    for a0, a1, b0, b1 in rects:
        if a0 < 1 or b0 < 1 or a1 > T - 2 or b1 > T - 2:
            return None
    return rects, allowance


def _contacts(free: np.ndarray, new: np.ndarray) -> int:
    """Newly freed tiles that share an edge with a tile that was already free."""
    added = new & ~free
    touch = np.zeros_like(free)
    touch[1:, :] |= free[:-1, :]
    touch[:-1, :] |= free[1:, :]
    touch[:, 1:] |= free[:, :-1]
    touch[:, :-1] |= free[:, 1:]
    return int(np.count_nonzero(added & touch))


def _try_add(free: np.ndarray, rects, want_islands: int, allowance: int | None = None) -> np.ndarray | None:
    new = free.copy()
    for a0, a1, b0, b1 in rects:
        new[a0 : a1 + 1, b0 : b1 + 1] = True
    if np.array_equal(new, free):
        return None
    if allowance is not None and _contacts(free, new) > allowance:
        return None
    if allowance == 1 and int(new.sum() - free.sum()) != sum((a1 - a0 + 1) * (b1 - b0 + 1) for a0, a1, b0, b1 in rects):
        return None  # a door or corridor room must be cut into solid rock, not overlap the region
    r0 = min(r[0] for r in rects)
    r1 = max(r[1] for r in rects)
    c0 = min(r[2] for r in rects)
    c1 = max(r[3] for r in rects)
    if _has_checkerboard(new, r0, r1, c0, c1):
        return None
    if _islands_of(new) != want_islands:
        return None
    if _dead_ends(new):
        return None
    return new


def _loop_corridors(free: np.ndarray, corridor_max: int) -> list[tuple[int, int, int, int]]:
    """Straight obstacle runs (1..corridor_max tiles) with free tiles at both ends, as rects, in index order."""
    T = free.shape[0]
    out = []
    for r in range(1, T - 1):
        for c in range(1, T - 1):
            if not free[r, c]:
                continue
            for dr, dc in ((0, 1), (1, 0)):
                for length in range(1, corridor_max + 1):
                    er, ec = r + dr * (length + 1), c + dc * (length + 1)
                    if er > T - 2 or ec > T - 2:
                        break
                    run_r, run_c = r + dr * np.arange(1, length + 1), c + dc * np.arange(1, length + 1)
                    if free[run_r, run_c].any():
                        break
                    if free[er, ec]:
                        out.append((r + dr, r + dr * length, c + dc, c + dc * length))
                        break
    return out


def _grow_tiles(rng, T, islands, free_range, room_sizes, corridor_max, cell_fraction) -> np.ndarray | None:
    """The tile grid (True free) of one draw, or None when this draw cannot meet the constraints.

    cell_fraction(grid) is the free fraction after rasterising to cells (5 m tiles are
    12.5 cells, so cells lose about 2.5 % of the free area at tile edges).
    """
    free = np.zeros((T, T), dtype=bool)
    h = int(rng.integers(room_sizes[0], room_sizes[1] + 1))
    w = int(rng.integers(room_sizes[0], room_sizes[1] + 1))
    r0 = int(rng.integers(1, T - 1 - h + 1))
    c0 = int(rng.integers(1, T - 1 - w + 1))
    free[r0 : r0 + h, c0 : c0 + w] = True
    lo, hi = free_range
    target = lo + (hi - lo) * (0.1 + 0.8 * rng.random())  # drawn inside the range, away from its edges
    phase1 = target * (0.55 + 0.25 * rng.random()) if islands else target  # room left for the loops
    budget = 60 * T * T

    def grow(until: float, want: int) -> bool:
        nonlocal free, budget
        fails = 0
        fraction = cell_fraction(free)
        cand = _frontier_tiles(free)
        while fraction < until and budget > 0 and fails < 40 * T:
            budget -= 1
            proposal = _propose(rng, free, room_sizes, corridor_max, cand)
            new = None if proposal is None else _try_add(free, proposal[0], want, proposal[1])
            new_fraction = None if new is None else cell_fraction(new)
            if new is None or new_fraction > hi:
                fails += 1
                continue
            fails = 0
            free, fraction = new, new_fraction
            cand = _frontier_tiles(free)
        return fraction >= until

    grow(phase1, 0)
    have = 0
    while have < islands:
        options = _loop_corridors(free, corridor_max)
        order = rng.permutation(len(options))
        for k in order:
            new = _try_add(free, [options[k]], have + 1)
            if new is not None and cell_fraction(new) <= hi:
                free, have = new, have + 1
                break
        else:
            return None
    if not grow(min(target, hi), islands) and cell_fraction(free) < lo:
        return None
    if _islands_of(free) != islands:
        return None
    return free


# ---------------------------------------------------------------- tiles -> cells


def rasterise_tiles(tile_free: np.ndarray, tile_size: float, cell_size: float) -> np.ndarray:
    """Tile grid (True free) -> cells uint8; a cell is free only when every tile it overlaps is free."""
    T_r, T_c = tile_free.shape
    n_r = int(round(T_r * tile_size / cell_size))
    n_c = int(round(T_c * tile_size / cell_size))

    def spans(n: int, n_tiles: int) -> tuple[np.ndarray, np.ndarray]:
        i = np.arange(n)
        first = np.floor(i * cell_size / tile_size + _EPS).astype(int)
        last = np.ceil((i + 1) * cell_size / tile_size - _EPS).astype(int) - 1
        return np.clip(first, 0, n_tiles - 1), np.clip(last, 0, n_tiles - 1)

    rf, rl = spans(n_r, T_r)
    cf, cl = spans(n_c, T_c)
    # a cell overlaps at most 2 x 2 tiles when tile_size >= cell_size: AND the four corners
    free = tile_free[rf][:, cf] & tile_free[rf][:, cl] & tile_free[rl][:, cf] & tile_free[rl][:, cl]
    return np.where(free, FREE, OCCUPIED).astype(np.uint8)


def _pick_start(rng, tile_free: np.ndarray, tile_size: float, cell_size: float,
                cells: np.ndarray) -> tuple[int, int] | None:
    """The cell at the centre of a random room tile (a free tile inside some 2 x 2 free block)."""
    f = tile_free
    blk = f[:-1, :-1] & f[1:, :-1] & f[:-1, 1:] & f[1:, 1:]
    room = np.zeros_like(f)
    room[:-1, :-1] |= blk
    room[1:, :-1] |= blk
    room[:-1, 1:] |= blk
    room[1:, 1:] |= blk
    tiles = np.argwhere(room)
    if len(tiles) == 0:
        tiles = np.argwhere(f)
    if len(tiles) == 0:
        return None
    tr, tc = tiles[rng.integers(len(tiles))]
    r = int(np.floor((tr + 0.5) * tile_size / cell_size))
    c = int(np.floor((tc + 0.5) * tile_size / cell_size))
    if cells[r, c] != FREE:
        return None
    return (r, c)
