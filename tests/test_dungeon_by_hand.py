"""maps/dungeon.py by hand: the generator's promises checked against independent references on small maps
(tiles of 2 x 2 cells, 20 x 20 cells: milliseconds each), every parameter refusal at its boundary, the
constraint check's phrases on hand-made maps, the rasterisation's min-pooling at 12.5 cells per tile, and the
tile-level rules (checkerboard contacts, dead ends, islands, frontier tiles, loop corridors) on hand-drawn grids.

The references are written here from the module docstring: a flood fill for "one 4-connected free region",
an 8-connected obstacle flood fill for islands ("obstacle components that do not touch the map edge"),
exact interval overlaps (fractions) for "a cell is free only when every tile it overlaps is free".
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

import viper_sim.maps.dungeon as dungeon
from viper_sim.errors import ConfigError, MapError
from viper_sim.maps.dungeon import check_dungeon, generate_dungeon, rasterise_tiles
from viper_sim.maps.occupancy import FREE, OCCUPIED, OccupancyMap


def flood_components(free: np.ndarray, eight: bool = False) -> list[set]:
    steps = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    if eight:
        steps += [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    seen = np.zeros(free.shape, dtype=bool)
    comps = []
    for start in zip(*np.nonzero(free)):
        if seen[start]:
            continue
        comp, stack = set(), [start]
        seen[start] = True
        while stack:
            p = stack.pop()
            comp.add(p)
            for dr, dc in steps:
                q = (p[0] + dr, p[1] + dc)
                if 0 <= q[0] < free.shape[0] and 0 <= q[1] < free.shape[1] and free[q] and not seen[q]:
                    seen[q] = True
                    stack.append(q)
        comps.append(comp)
    return comps


def islands_by_flood(free: np.ndarray) -> int:
    rows, cols = free.shape
    return sum(1 for comp in flood_components(~free, eight=True)
               if not any(r in (0, rows - 1) or c in (0, cols - 1) for r, c in comp))


SMALL = {"tiles": 10, "tile_size": 2.0, "cell_size": 1.0}  # 10 x 10 tiles of 2 x 2 cells: 20 x 20 cells


def tile_grid(occ: OccupancyMap, per_tile: int) -> np.ndarray:
    """The tile grid of a map whose tiles are whole blocks of ``per_tile`` cells (every block uniform)."""
    f = occ.free
    t = f.shape[0] // per_tile
    blocks = f.reshape(t, per_tile, t, per_tile)
    assert (blocks.all(axis=(1, 3)) == blocks.any(axis=(1, 3))).all(), "a tile is partly free"
    return blocks.all(axis=(1, 3))


@pytest.mark.parametrize("islands", [0, 1, 2])
def test_small_dungeons_keep_every_promise(islands):
    for seed in range(12):
        m = generate_dungeon(seed, islands=islands, **SMALL)
        assert m.shape == (20, 20) and m.cell_size == 1.0 and m.origin == (0.5, 0.5)
        assert m.name == f"generated:{seed}" and m.size_m == (20.0, 20.0)
        free = m.free
        assert len(flood_components(free)) == 1  # every free cell connected (4-neighbours)
        assert islands_by_flood(free) == islands  # exactly the loops asked for
        assert 0.34 <= free.sum() / 400 <= 0.51
        t = tile_grid(m, 2)
        assert not (t[0].any() or t[-1].any() or t[:, 0].any() or t[:, -1].any())  # the outer ring of tiles
        a, b, c, d = t[:-1, :-1], t[:-1, 1:], t[1:, :-1], t[1:, 1:]
        assert not ((a == d) & (b == c) & (a != b)).any()  # no diagonal-only contact
        p = np.pad(t.astype(int), 1)
        degree = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:]
        assert not (t & (degree <= 1)).any()  # no dead end
        # the start: the centre cell (2 t + 1 at 2 cells per tile) of a free tile inside a 2 x 2 free block
        r, c = m.start
        assert r % 2 == 1 and c % 2 == 1 and free[r, c]
        tr, tc = r // 2, c // 2
        assert any(t[tr + i, tc + j] and t[tr + i + 1, tc + j] and t[tr + i, tc + j + 1] and t[tr + i + 1, tc + j + 1]
                   for i in (-1, 0) for j in (-1, 0))


def test_same_seed_same_map_and_seeds_differ():
    maps = [generate_dungeon(s, **SMALL) for s in range(10)]
    again = [generate_dungeon(s, **SMALL) for s in range(10)]
    assert all(a.cells.tobytes() == b.cells.tobytes() and a.start == b.start for a, b in zip(maps, again))
    assert len({m.cells.tobytes() for m in maps}) >= 8
    assert generate_dungeon(np.int64(3), **SMALL).cells.tobytes() == maps[3].cells.tobytes()


def test_a_viper_size_map_rasterises_its_tiles_by_min_pooling():
    m = generate_dungeon(9)  # 20 tiles of 5 m at 0.4 m: 12.5 cells per tile, 250 x 250 cells
    assert m.shape == (250, 250) and m.origin == (0.2, 0.2)
    # a tile's centre cell lies wholly inside it: the tile grid is read off those cells
    centres = [int((Fraction(2 * t + 1, 2) * Fraction(25, 2))) for t in range(20)]
    tiles = m.free[np.ix_(centres, centres)]
    # cell i spans [0.4 i, 0.4 (i + 1)] m, tile t [5 t, 5 (t + 1)] m: it overlaps the tiles whose open interval
    # meets its own
    over = [[t for t in range(20) if Fraction(2, 5) * i < 5 * (t + 1) and 5 * t < Fraction(2, 5) * (i + 1)]
            for i in range(250)]
    assert over[12] == [0, 1] and over[11] == [0] and over[25] == [2]  # cell 12 straddles tiles 0 and 1
    expected = np.array([[all(tiles[a, b] for a in over[i] for b in over[j]) for j in range(250)]
                         for i in range(250)])
    assert np.array_equal(m.free, expected)
    r, c = m.start  # the centre of a room tile: floor((t + 0.5) * 12.5)
    assert r in centres and c in centres


def test_rasterise_tiles_at_12_and_a_half_cells_per_tile():
    tiles = np.array([[True, False], [True, True]])
    cells = rasterise_tiles(tiles, 5.0, 0.4)
    assert cells.shape == (25, 25) and cells.dtype == np.uint8
    assert set(np.unique(cells).tolist()) == {FREE, OCCUPIED}
    free = cells == FREE
    assert free[:12, :12].all()  # tile (0, 0) alone
    assert not free[:13, 12:].any()  # columns 12-24 touch tile (0, 1) in rows 0-12
    assert free[13:, :].all()  # rows 13-24 lie in row-tile 1, both free
    assert free[12, :12].all() and not free[12, 12:].any()  # row 12 straddles row-tiles 0 and 1
    # 3 cells per tile at 0.3 m / 0.9 m: cell 3 spans [0.9, 1.2] m and only touches tile 0 at its edge (in floating
    # point 3 * 0.3 / 0.9 is a hair under 1): it overlaps tile 1 alone
    t = np.ones((3, 3), dtype=bool)
    t[0, 0] = False
    cells = rasterise_tiles(t, 0.9, 0.3)
    expected = np.ones((9, 9), dtype=bool)
    expected[:3, :3] = False
    assert np.array_equal(cells == FREE, expected)
    one = rasterise_tiles(np.array([[True]]), 2.0, 1.0)
    assert one.tolist() == [[FREE, FREE], [FREE, FREE]]


# --- parameters ----------------------------------------------------------------------------------------

def _accepts(monkeypatch, **kwargs):
    """The parameters pass the checks: generation starts (and, with no draw succeeding, ends in a MapError)."""
    monkeypatch.setattr(dungeon, "_grow_tiles", lambda *a: None)
    with pytest.raises(MapError, match="no dungeon with"):
        generate_dungeon(kwargs.pop("seed", 0), **kwargs)


@pytest.mark.parametrize("kwargs", [
    {"seed": 0}, {"seed": np.int64(7)}, {"tiles": 5, "islands": 0, "tile_size": 2.0, "cell_size": 1.0},
    {"tile_size": 0.8, "cell_size": 0.4},
    {"islands": 0}, {"islands": 27}, {"free_range": (0.01, 0.62)}, {"room_sizes": (1, 1)},
    {"room_sizes": (1, 18)}, {"corridor_max": 1}, {"tiles": 6, "islands": 1},
])
def test_parameters_at_their_limits_are_accepted(monkeypatch, kwargs):
    _accepts(monkeypatch, **kwargs)


@pytest.mark.parametrize("kwargs, message", [
    ({"seed": -1}, "seed must be a non-negative integer, got -1."),
    ({"seed": 1.5}, "seed must be a non-negative integer, got 1.5."),
    ({"seed": "3"}, "seed must be a non-negative integer, got '3'."),
    ({"tiles": 4}, "tiles must be an integer >= 5, got 4."),
    ({"tiles": 20.0}, "tiles must be an integer >= 5, got 20.0."),
    ({"tile_size": 0.0}, "tile_size and cell_size must be positive, got 0.0 and 0.4."),
    ({"cell_size": -0.4}, "tile_size and cell_size must be positive, got 5.0 and -0.4."),
    ({"cell_size": 0.3}, "tiles * tile_size / cell_size must be a whole number of cells, got 333.3333."),
    ({"tile_size": 0.5, "cell_size": 0.3},
     "tiles * tile_size / cell_size must be a whole number of cells, got 33.3333."),
    ({"tile_size": 0.6, "cell_size": 0.4}, "tile_size 0.6 m must be at least two cells (0.8 m)."),
    ({"tile_size": 0.4, "cell_size": 0.4}, "tile_size 0.4 m must be at least two cells (0.8 m)."),
    ({"islands": -1}, "islands must be a non-negative integer, got -1."),
    ({"islands": 1.0}, "islands must be a non-negative integer, got 1.0."),
    ({"free_range": (0.0, 0.5)}, "free_range must satisfy 0 < low < high < 1, got (0.0, 0.5)."),
    ({"free_range": (0.4, 0.4)}, "free_range must satisfy 0 < low < high < 1, got (0.4, 0.4)."),
    ({"free_range": (0.5, 1.0)}, "free_range must satisfy 0 < low < high < 1, got (0.5, 1.0)."),
    ({"free_range": (0.3, 0.63)},
     "free_range high 0.63 is above 0.62; 1-tile walls cannot leave that much free space."),
    ({"room_sizes": (0, 3)}, "room_sizes must satisfy 1 <= min <= max <= tiles - 2, got (0, 3)."),
    ({"room_sizes": (3, 2)}, "room_sizes must satisfy 1 <= min <= max <= tiles - 2, got (3, 2)."),
    ({"room_sizes": (2, 19)}, "room_sizes must satisfy 1 <= min <= max <= tiles - 2, got (2, 19)."),
    ({"corridor_max": 0}, "corridor_max must be >= 1, got 0."),
    ({"islands": 28}, "28 islands do not fit a 20 x 20 tile grid (at most 27)."),
    ({"tiles": 5, "islands": 1, "tile_size": 2.0, "cell_size": 1.0},
     "1 islands do not fit a 5 x 5 tile grid (at most 0)."),
])
def test_impossible_parameters_are_refused_in_one_sentence(kwargs, message):
    kwargs = dict(kwargs)  # a copy: popping from the parameter's own dict would change it for a second run
    seed = kwargs.pop("seed", 0)
    with pytest.raises(ConfigError) as e:
        generate_dungeon(seed, **kwargs)
    assert str(e.value) == message


def test_no_draw_that_meets_the_constraints_is_one_map_error_naming_the_seed(monkeypatch):
    calls = []

    def never(rng, *args):
        calls.append(rng)
        return None

    monkeypatch.setattr(dungeon, "_grow_tiles", never)
    with pytest.raises(MapError) as e:
        generate_dungeon(12, tiles=10, islands=2, free_range=(0.3, 0.4))
    assert str(e.value) == ("generated:12: no dungeon with 2 island(s) and free fraction in (0.3, 0.4) found in 50 "
                            "attempts on a 10 x 10 tile grid; widen free_range or change islands.")
    assert len(calls) == dungeon.MAX_ATTEMPTS == 50
    # attempt k draws from default_rng([seed, k])
    for k in (0, 1, 49):
        assert calls[k].random() == np.random.default_rng([12, k]).random()


# --- check_dungeon on hand-made maps ---------------------------------------------------------------------

def _map(free, start=(2, 2)):
    return OccupancyMap.from_free(free, cell_size=1.0, start=start)


def _ring(n=10, hole=True):
    """n x n with an obstacle border, free inside, and (hole) a 2 x 2 island in the middle."""
    free = np.zeros((n, n), dtype=bool)
    free[1:-1, 1:-1] = True
    if hole:
        free[4:6, 4:6] = False
    return free


def test_check_dungeon_names_what_a_map_misses():
    free = _ring()  # 64 - 4 = 60 free of 100
    assert check_dungeon(_map(free), islands=1, free_range=(0.6, 0.7)) is None  # 0.6 at the low end
    assert check_dungeon(_map(free), islands=1, free_range=(0.5, 0.6)) is None  # and at the high end
    assert check_dungeon(_map(free), islands=1, free_range=(0.3, 0.5)) == "free fraction 0.600 outside (0.3, 0.5)"
    assert check_dungeon(_map(free), islands=1, free_range=(0.61, 0.7)) == "free fraction 0.600 outside (0.61, 0.7)"
    assert check_dungeon(_map(free), islands=0, free_range=(0.5, 0.7)) == "1 islands instead of 0"
    assert check_dungeon(_map(_ring(hole=False)), islands=1, free_range=(0.5, 0.7)) == "0 islands instead of 1"
    edge = free.copy()
    edge[0, 5] = True
    assert check_dungeon(_map(edge), islands=1, free_range=(0.5, 0.7)) == "free cells on the map edge"
    split = free.copy()
    split[:, 3] = False  # a wall from border to border: two free regions (and the island joins the border)
    assert check_dungeon(_map(split), islands=0, free_range=(0.4, 0.7)) == "2 free components"
    assert check_dungeon(_map(free, start=None), islands=1, free_range=(0.5, 0.7)) == "no free start cell"
    diag = free.copy()
    diag[4:6, 4:6] = True
    diag[3, 3] = diag[6, 6] = False  # two single-cell islands
    assert check_dungeon(_map(diag), islands=2, free_range=(0.5, 0.7)) is None
    diag[4, 4] = diag[5, 5] = False  # a diagonal chain (3, 3)-(4, 4)-(5, 5)-(6, 6): one 8-connected island
    assert check_dungeon(_map(diag), islands=2, free_range=(0.5, 0.7)) == "1 islands instead of 2"


# --- tile-level rules on hand-drawn grids ----------------------------------------------------------------

def test_checkerboard_contacts_are_found_in_the_padded_window():
    g = np.zeros((6, 6), dtype=bool)
    g[2, 2] = g[3, 3] = True  # free diagonal pair: a checkerboard window at rows/cols 2-3
    assert dungeon._has_checkerboard(g, 2, 2, 2, 2)
    assert dungeon._has_checkerboard(g, 3, 3, 3, 3)  # padded by 1: rows/cols 2-4 hold the window
    assert not dungeon._has_checkerboard(g, 1, 1, 1, 1)  # rows/cols 0-2: the window's row 3 is outside
    assert not dungeon._has_checkerboard(g, 4, 4, 4, 4)  # rows/cols 3-5
    g[2, 3] = True  # an L: no longer diagonal-only
    assert not dungeon._has_checkerboard(g, 0, 5, 0, 5)
    h = np.ones((6, 6), dtype=bool)
    h[2, 3] = h[3, 2] = False  # obstacle diagonal pair counts too
    assert dungeon._has_checkerboard(h, 3, 3, 3, 3)
    assert not dungeon._has_checkerboard(np.ones((4, 4), dtype=bool), 0, 3, 0, 3)


def test_dead_ends_islands_frontier_and_contacts():
    g = np.zeros((7, 7), dtype=bool)
    g[1:4, 1:4] = True  # a 3 x 3 room
    assert dungeon._dead_ends(g) == 0
    g[2, 4] = g[2, 5] = True  # a corridor east from the room: its last tile has one free neighbour
    assert dungeon._dead_ends(g) == 1
    single = np.zeros((5, 5), dtype=bool)
    single[2, 2] = True
    assert dungeon._dead_ends(single) == 1  # degree 0
    ring = np.zeros((7, 7), dtype=bool)
    ring[1:6, 1:6] = True
    assert dungeon._islands_of(ring) == 0
    ring[3, 3] = False
    assert dungeon._islands_of(ring) == 1
    ring[2, 2] = False  # touches (3, 3) by a corner: still one island
    assert dungeon._islands_of(ring) == 1
    ring[2, 4] = False  # touches (3, 3) by a corner as well: one island of three tiles
    assert dungeon._islands_of(ring) == 1
    ring[5, 1] = False  # an obstacle tile at the region's edge, next to the border: part of the border's obstacle
    assert dungeon._islands_of(ring) == 1
    ring[1, 1] = False  # touches (2, 2) by a corner and the border by an edge: the island reaches the edge
    assert dungeon._islands_of(ring) == 0
    gap = np.zeros((7, 7), dtype=bool)
    gap[1:6, 1:6] = True
    gap[3, 3] = False
    gap[0, 3] = True  # a free tile on the edge: the border's obstacle is still one component, the island another
    assert dungeon._islands_of(gap) == 1 == islands_by_flood(gap)
    f = np.zeros((6, 6), dtype=bool)
    f[2, 2] = True
    assert dungeon._frontier_tiles(f).tolist() == [[1, 2], [2, 1], [2, 3], [3, 2]]  # index order
    f[1, 1] = True  # its other neighbours (0, 1) and (1, 0) are border tiles: never frontier
    assert dungeon._frontier_tiles(f).tolist() == [[1, 2], [2, 1], [2, 3], [3, 2]]
    base = np.zeros((6, 6), dtype=bool)
    base[1:3, 1:3] = True
    new = base.copy()
    new[1:3, 3] = True  # two new tiles, both touching the region by an edge
    new[4, 4] = True  # not touching
    assert dungeon._contacts(base, new) == 2


def test_try_add_refuses_what_the_rules_forbid():
    free = np.zeros((9, 9), dtype=bool)
    free[1:3, 1:3] = True  # a 2 x 2 room at the top left
    # a door (1 tile) then a 2 x 2 room south of it: one contact, no checkerboard, no island, no dead end
    ok = dungeon._try_add(free, [(3, 3, 1, 1), (4, 5, 1, 2)], 0, 1)
    assert ok is not None and ok[3, 1] and ok[4:6, 1:3].all() and ok.sum() == 4 + 1 + 4
    assert dungeon._try_add(free, [(1, 2, 1, 2)], 0, 1) is None  # adds nothing
    assert dungeon._try_add(free, [(3, 3, 1, 2)], 0, 1) is None  # two tiles touch the room: over the allowance
    assert dungeon._try_add(free, [(3, 3, 1, 2)], 0, None) is not None  # without an allowance contacts are free
    assert dungeon._try_add(free, [(3, 3, 2, 2), (4, 5, 2, 3)], 0, 1) is not None
    assert dungeon._try_add(free, [(3, 3, 3, 3)], 0, 1) is None  # only a diagonal contact with (2, 2): checkerboard
    assert dungeon._try_add(free, [(3, 3, 1, 1)], 0, 1) is None  # a 1-tile stub: a dead end
    # a door into the room's own tiles (overlap) with allowance 1 is refused: it must be cut into rock
    assert dungeon._try_add(free, [(2, 2, 2, 2), (3, 4, 2, 3)], 0, 1) is None
    # closing a loop makes an island: refused when no island is wanted, accepted when one is
    loop = np.zeros((9, 9), dtype=bool)
    loop[1:3, 1:7] = True
    loop[3:6, 1:3] = True
    loop[3:6, 5:7] = True
    bridge = [(6, 7, 1, 6)]
    assert dungeon._try_add(loop, bridge, 0, None) is None
    closed = dungeon._try_add(loop, bridge, 1, None)
    assert closed is not None and dungeon._islands_of(closed) == 1


def test_loop_corridors_are_straight_obstacle_runs_between_free_tiles():
    g = np.zeros((8, 8), dtype=bool)
    g[1:3, 1:3] = True
    g[1:3, 4:6] = True  # one obstacle column (3) between two rooms, rows 1-2
    runs = dungeon._loop_corridors(g, corridor_max=5)
    assert runs == [(1, 1, 3, 3), (2, 2, 3, 3)]  # (r0, r1, c0, c1), in index order
    g2 = np.zeros((9, 9), dtype=bool)
    g2[1, 1] = g2[1, 5] = True
    assert dungeon._loop_corridors(g2, corridor_max=3) == [(1, 1, 2, 4)]  # a 3-tile run
    assert dungeon._loop_corridors(g2, corridor_max=2) == []  # longer than allowed
    g3 = np.zeros((9, 9), dtype=bool)
    g3[1, 1] = g3[4, 1] = True
    assert dungeon._loop_corridors(g3, corridor_max=2) == [(2, 3, 1, 1)]  # vertical run, rows 2-3


def test_the_start_is_the_centre_cell_of_a_room_tile():
    t = np.zeros((6, 6), dtype=bool)
    t[2:4, 3:5] = True  # the only 2 x 2 block
    t[1, 1] = True  # a lone free tile is no room tile
    cells = rasterise_tiles(t, 5.0, 0.4)
    starts = {dungeon._pick_start(np.random.default_rng(s), t, 5.0, 0.4, cells) for s in range(40)}
    # tile (2, 3) -> floor(2.5 * 12.5) = 31, floor(3.5 * 12.5) = 43; tile 4 -> floor(4.5 * 12.5) = 56
    assert starts == {(31, 43), (31, 56), (43, 43), (43, 56)}
    lone = np.zeros((6, 6), dtype=bool)
    lone[2, 3] = True  # no 2 x 2 block: any free tile
    assert dungeon._pick_start(np.random.default_rng(0), lone, 5.0, 0.4, rasterise_tiles(lone, 5.0, 0.4)) == (31, 43)
    assert dungeon._pick_start(np.random.default_rng(0), np.zeros((6, 6), bool), 5.0, 0.4,
                               rasterise_tiles(np.zeros((6, 6), bool), 5.0, 0.4)) is None


# --- fifth session (issue 27 mutation survivors): the rules at the grid's own edges -----------------------------

def test_a_zero_cell_size_is_refused_in_its_sentence():
    with pytest.raises(ConfigError) as e:
        generate_dungeon(0, cell_size=0.0)
    assert str(e.value) == "tile_size and cell_size must be positive, got 5.0 and 0.0."


def test_obstacles_touching_any_one_edge_are_no_islands():
    for r, c in ((0, 3), (3, 0), (6, 3), (3, 6)):  # on the top, left, bottom, right edge only
        g = np.ones((7, 7), dtype=bool)
        g[r, c] = False
        assert dungeon._islands_of(g) == 0 == islands_by_flood(g), (r, c)
    g = np.ones((7, 7), dtype=bool)
    g[3, 3] = False
    assert dungeon._islands_of(g) == 1


def test_checkerboards_in_the_first_column_and_the_last_row_are_found():
    g = np.zeros((6, 6), dtype=bool)
    g[2, 0] = g[3, 1] = True  # a diagonal pair in columns 0-1
    assert dungeon._has_checkerboard(g, 2, 2, 0, 0)
    h = np.zeros((6, 6), dtype=bool)
    h[4, 2] = h[5, 3] = True  # a diagonal pair in the last two rows
    assert dungeon._has_checkerboard(h, 5, 5, 2, 2)


def test_loop_corridors_start_in_the_last_inner_row_too():
    g = np.zeros((8, 8), dtype=bool)
    g[6, 1] = g[6, 3] = True  # row 6 = T - 2, the last row inside the border
    assert dungeon._loop_corridors(g, corridor_max=3) == [(6, 6, 2, 2)]
