"""maps/validate.py on maps drawn by hand: components, islands, borders, messages, lattice nodes.

Counts are read off the drawings: free space joins through cell edges only (4-connected), obstacles
through edges and corners (8-connected), and an island is an obstacle region that does not touch the
map's edge. The lattice count is the number of node_spacing x node_spacing blocks (from the map's
corner) holding a cell of the largest free region.
"""

from __future__ import annotations

import numpy as np
import pytest

from viper_sim.errors import MapError
from viper_sim.maps import OccupancyMap
from viper_sim.maps.validate import (
    count_islands,
    evaluation_problem,
    free_components,
    has_obstacle_border,
    lattice_nodes,
    obstacle_components,
    validate_map,
)


def draw(rows: list[str], **kw) -> OccupancyMap:
    """'#' obstacle, '.' free."""
    cells = np.array([[ch == "#" for ch in r] for r in rows], dtype=np.uint8)
    return OccupancyMap(cells, cell_size=kw.pop("cell_size", 1.0), name=kw.pop("name", "drawn"), **kw)


DIAGONAL = [
    "#####",
    "#.#.#",
    "##.##",
    "#.#.#",
    "#####",
]


def test_free_space_joins_through_edges_only_obstacles_through_corners():
    m = draw(DIAGONAL)
    labels, count = free_components(m)
    assert count == 5                        # five free cells touching only at corners
    assert labels.dtype.kind == "i" and set(np.unique(labels[m.cells != 0])) == {0}
    _, n_obstacles, touches = obstacle_components(m)
    assert n_obstacles == 1 and touches.tolist() == [True]
    assert count_islands(m) == 0 and has_obstacle_border(m)


def test_islands_are_the_obstacle_regions_off_the_edge():
    m = draw([
        "########",
        "#......#",
        "#.#....#",
        "#....#.#",
        "#...#..#",           # (3, 5) and (4, 4) touch at a corner: one island
        "#......#",
        "########",
    ])
    _, n, touches = obstacle_components(m)
    assert n == 3 and sorted(touches.tolist()) == [False, False, True]
    assert count_islands(m) == 2
    assert free_components(m)[1] == 1
    assert touches.dtype == bool                          # flags, as documented
    right = draw([".....", "....#", ".....", "....#", "....."])   # in the last column only: on the edge
    assert count_islands(right) == 0 and obstacle_components(right)[2].tolist() == [True, True]
    bottom_right = draw([".....", ".....", "...##"])
    assert count_islands(bottom_right) == 0
    open_edge = draw(["....", ".#..", "...."])
    assert not has_obstacle_border(open_edge) and count_islands(open_edge) == 1
    for side in range(4):                   # one free cell on any side breaks the border
        cells = np.ones((4, 5), np.uint8)
        cells[1:3, 1:4] = 0
        [lambda c: c.__setitem__((0, 2), 0), lambda c: c.__setitem__((3, 2), 0),
         lambda c: c.__setitem__((2, 0), 0), lambda c: c.__setitem__((2, 4), 0)][side](cells)
        assert not has_obstacle_border(OccupancyMap(cells, cell_size=1.0))


def test_validate_map_messages():
    with pytest.raises(MapError) as e:
        validate_map(draw(["###", "###"], name="solid"))
    assert str(e.value) == "solid: the map has no free space (every one of its 2 x 3 cells is an obstacle)."
    m = draw(DIAGONAL, name="diag")
    with pytest.raises(MapError) as e:
        validate_map(m)
    assert str(e.value) == ("diag: the free space falls into 5 disconnected regions (sizes 1, 1, 1, 1, 1 cells); "
                            "expected one 4-connected region.")
    assert validate_map(m, require_connected=False) is m
    six = draw(["#.#.#.#.#.#.#"] * 1 + ["#############"], name="six")
    with pytest.raises(MapError, match=r"falls into 6 disconnected regions \(sizes 1, 1, 1, 1, 1, \.\.\. cells\)"):
        validate_map(six)
    two = draw(["#...#.#"], name="two")
    with pytest.raises(MapError, match=r"into 2 disconnected regions \(sizes 3, 1 cells\)"):
        validate_map(two)                     # sizes largest first
    ok = draw(["#...#", "#...#"], name="ok")
    assert validate_map(ok) is ok
    with pytest.raises(MapError, match="ok: the map has no start cell"):
        validate_map(ok, require_start=True)
    started = draw(["#...#", "#...#"], name="s", start=(1, 2))
    assert validate_map(started, require_start=True) is started
    started.cells[1, 2] = 1                 # mutated after construction
    with pytest.raises(MapError, match=r"s: start cell \(1, 2\) is inside an obstacle"):
        validate_map(started)


def test_lattice_nodes_count_blocks_of_the_largest_region():
    free = np.zeros((10, 10), bool)
    free[0:10, 0] = True                    # a 10-cell column (the largest region)
    free[5, 5:8] = True                     # a 3-cell bar elsewhere: not counted
    m = OccupancyMap.from_free(free, cell_size=1.0, name="col")
    assert lattice_nodes(m, 4.0) == 3       # rows 0-3, 4-7, 8-9 of column block 0
    assert lattice_nodes(m, 1.0) == 10
    assert lattice_nodes(m, 0.2) == 10      # at least one cell per block
    assert lattice_nodes(m, 2.6) == 4       # round(2.6) = 3 cells: 0-2, 3-5, 6-8, 9
    assert lattice_nodes(draw(["###"]), 1.0) == 0
    # the largest region need not be the first one found: a 2-cell bar in row 0, a 6-cell column after it
    m = draw(["##..##", "#.####", "#.####", "#.####", "#.####", "#.####", "#.####"])
    assert free_components(m)[1] == 2 and lattice_nodes(m, 2.0) == 4     # column rows 1-6: row blocks 0-1 .. 6
    # cells of 0.5 m: 2 m is 4 cells
    half = OccupancyMap.from_free(np.ones((1, 10), bool), cell_size=0.5, name="half")
    assert lattice_nodes(half, 2.0) == 3                  # cols 0-3, 4-7, 8-9


def test_evaluation_problem_for_too_small_and_too_crowded_maps():
    tiny = draw(["#...#"], name="tiny")      # 5 m x 1 m; blocks of 4 cells: cells 1-3 in block 0 -> 1 node
    assert evaluation_problem(tiny, 1, 4.0) == ("tiny: the map (5.0 m x 1.0 m) is too small for the 4 m viewpoint "
                                                "lattice: its free space holds 1 node(s), and a run needs at least 2.")
    assert evaluation_problem(tiny, 2, 2.0) is None   # blocks 0-1, 2-3: two nodes, two agents
    assert evaluation_problem(tiny, 3, 1.0) is None
    five = draw(["....."], name="five")                  # the defaults: one agent, 4 m: cols 0-3 and 4 -> 2 nodes
    assert evaluation_problem(five) is None
    assert evaluation_problem(tiny, 4, 1.0) == ("tiny: the free space holds at most 3 viewpoint nodes 1 m apart, "
                                                "fewer than the 4 agents.")
