"""pursuit/graph.py by hand: lattice spacing and size, centring, node ids, world axes, the 25 slots' geometry
(slot k is lattice offset (k // 5 - 2, k % 5 - 2), 12 = stay), corner-touching walls, the fallback radius at
exactly half a spacing, growth in a partly known grid, edge lists, adjacency and nearest nodes.

The maps are a few dozen cells with every expected value worked out on paper from the module docstring's rules
(lattice point (i, j) at cell (row0 + i * step, col0 + j * step), id i * lattice_cols + j, supercover edges
where corners count, fallback to the nearest free cell within half a spacing, ties by lower row then column)
and OccupancyMap's convention (x = origin_x + col * cell, y = origin_y + row * cell).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.pursuit.graph import (
    N_SLOTS,
    SLOT_OFFSETS,
    STAY_SLOT,
    NodeLayout,
    ViewpointGraph,
    lattice_size,
    lattice_step_cells,
)


def open_map(rows=25, cols=25, cell=0.4, origin=(0.0, 0.0)):
    return OccupancyMap.from_free(np.ones((rows, cols), dtype=bool), cell_size=cell, origin=origin, name="open")


def full_graph(occ, spacing):
    lay = NodeLayout(occ, spacing)
    g = ViewpointGraph(lay)
    g.update(occ.free.ravel())
    return lay, g


# --- spacing, size, centring, ids -----------------------------------------------------------------------

@pytest.mark.parametrize("spacing, cell, step", [
    (2.0, 0.4, 5), (1.1, 0.4, 3), (0.9, 0.4, 2), (0.4, 0.4, 1), (0.1, 0.4, 1), (0.01, 0.4, 1), (3.0, 1.0, 3),
    (2.9, 1.0, 3), (3.2, 1.0, 3),
])
def test_lattice_step_is_the_rounded_ratio_and_at_least_one(spacing, cell, step):
    assert lattice_step_cells(spacing, cell) == step
    assert type(lattice_step_cells(spacing, cell)) is int


@pytest.mark.parametrize("shape, spacing, n", [
    ((11, 7), 2.0, 3 * 2),    # rows 0, 5, 10; cols 0, 5 (step 5)
    ((10, 6), 2.0, 2 * 2),    # rows 0, 5 (9 // 5 + 1 = 2); cols 0, 5
    ((1, 1), 2.0, 1),
    ((5, 5), 2.0, 1),         # 4 // 5 + 1 = 1
    ((6, 6), 2.0, 4),
    ((4, 9), 0.4, 4 * 9),     # step 1: every cell
])
def test_lattice_size_counts_points_step_cells_apart(shape, spacing, n):
    assert lattice_size(shape, spacing, 0.4) == n
    assert NodeLayout(open_map(*shape), spacing).n_lattice == n


def test_the_lattice_is_centred_and_ids_run_row_major():
    # 12 x 9 cells, step 5: rows 11 // 5 + 1 = 3 points spanning 10 cells -> row0 = (11 - 10) // 2 = 0;
    # cols 8 // 5 + 1 = 2 points spanning 5 -> col0 = (8 - 5) // 2 = 1
    lay = NodeLayout(open_map(12, 9), 2.0)
    assert (lay.lat_rows, lay.lat_cols, lay.row0, lay.col0) == (3, 2, 0, 1)
    assert lay.cell_rc.tolist() == [[0, 1], [0, 6], [5, 1], [5, 6], [10, 1], [10, 6]]
    assert lay.lat_ij.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1], [2, 0], [2, 1]]
    assert lay.cell_flat.tolist() == [r * 9 + c for r, c in lay.cell_rc.tolist()]
    # 13 x 13, step 5: 3 x 3 points spanning 10 cells of 12 -> offset 1 on both axes
    lay = NodeLayout(open_map(13, 13), 2.0)
    assert (lay.row0, lay.col0) == (1, 1)
    assert lay.cell_rc[[1, 3, 8]].tolist() == [[1, 6], [6, 1], [11, 11]]


def test_node_positions_follow_the_maps_axes_and_origin():
    # x grows with the column (east), y with the row (north), from the centre of cell (0, 0) at the origin
    occ = open_map(12, 9, cell=0.5, origin=(1.0, -2.0))
    lay = NodeLayout(occ, 2.5)  # step 5
    np.testing.assert_allclose(lay.xy[0], [1.0 + 1 * 0.5, -2.0 + 0 * 0.5])
    np.testing.assert_allclose(lay.xy[5], [1.0 + 6 * 0.5, -2.0 + 10 * 0.5])
    g = ViewpointGraph(lay)
    g.update(occ.free.ravel())
    np.testing.assert_allclose(g.node_xy([1, 2]), [[4.0, -2.0], [1.5, 0.5]])
    np.testing.assert_allclose(g.node_xy(), lay.xy)
    assert g.node_cell([5, 0]).tolist() == [[10, 6], [0, 1]]


# --- slots ----------------------------------------------------------------------------------------------

def test_slot_table_by_hand():
    assert N_SLOTS == 25 and STAY_SLOT == 12
    assert SLOT_OFFSETS[0].tolist() == [-2, -2]
    assert SLOT_OFFSETS[4].tolist() == [-2, 2]
    assert SLOT_OFFSETS[7].tolist() == [-1, 0]
    assert SLOT_OFFSETS[11].tolist() == [0, -1]
    assert SLOT_OFFSETS[12].tolist() == [0, 0]
    assert SLOT_OFFSETS[13].tolist() == [0, 1]
    assert SLOT_OFFSETS[17].tolist() == [1, 0]
    assert SLOT_OFFSETS[20].tolist() == [2, -2]
    assert SLOT_OFFSETS[24].tolist() == [2, 2]


def test_the_centre_node_of_an_open_5x5_lattice_reaches_lattice_id_k_in_slot_k():
    # 25 x 25 open cells, step 5: lattice 5 x 5 at rows/cols 2, 7, 12, 17, 22; the centre is id 12 = (2, 2), and
    # slot k's offset (k // 5 - 2, k % 5 - 2) leads to lattice point (k // 5, k % 5), id k
    occ = open_map()
    lay, g = full_graph(occ, 2.0)
    assert (lay.row0, lay.col0, lay.lat_rows, lay.lat_cols) == (2, 2, 5, 5)
    assert g.neighbors_lattice[12].tolist() == list(range(25))
    # the corner node (0, 0) only has the slots pointing into the lattice (down-right quadrant)
    expected = [-1] * 25
    for k in range(25):
        dr, dc = k // 5 - 2, k % 5 - 2
        if dr >= 0 and dc >= 0:
            expected[k] = dr * 5 + dc
    assert g.neighbors_lattice[0].tolist() == expected
    # slot 7 is one lattice row down in row index: y smaller by a spacing, x the same; slot 13 is x + spacing
    c = lay.xy[12]
    np.testing.assert_allclose(lay.xy[g.neighbors_lattice[12, 7]] - c, [0.0, -2.0])
    np.testing.assert_allclose(lay.xy[g.neighbors_lattice[12, 13]] - c, [2.0, 0.0])
    np.testing.assert_allclose(lay.xy[g.neighbors_lattice[12, 21]] - c, [-2.0, 4.0])
    # the reverse of slot k is slot 24 - k
    assert g.neighbors_lattice[13, 11] == 12 and g.neighbors_lattice[7, 17] == 12 and g.neighbors_lattice[24, 0] == 12


def test_an_open_lattice_has_every_stencil_edge_once_with_its_length():
    # pairs at lattice offset (dr, dc) on a 5 x 5 lattice: (5 - |dr|) (5 - |dc|); summed over the 24 non-zero
    # offsets of the stencil: 19 * 19 - 25 = 336 ordered pairs, 168 edges
    occ = open_map()
    lay, g = full_graph(occ, 2.0)
    a, b, w = g.edge_list()
    assert len(a) == 168
    assert len({frozenset(p) for p in zip(a.tolist(), b.tolist())}) == 168
    ids = g.node_ids
    for i, j, length in zip(a, b, w):
        di, dj = np.subtract(lay.lat_ij[ids[j]], lay.lat_ij[ids[i]])
        assert max(abs(di), abs(dj)) <= 2
        assert length == pytest.approx(2.0 * math.hypot(di, dj))
    adj = g.adjacency()
    assert adj.shape == (25, 25)
    assert (adj != adj.T).nnz == 0
    assert adj[12, 13] == pytest.approx(2.0) and adj[12, 24] == pytest.approx(4.0 * math.sqrt(2))
    assert adj[0, 24] == 0 and adj[12, 12] == 0  # out of the stencil; no self edge
    assert adj.sum() == pytest.approx(2 * w.sum())
    assert g.adjacency() is adj  # cached while nothing changes


# --- walls: blocking, corners, fallback -----------------------------------------------------------------

def test_a_wall_cell_blocks_exactly_the_edges_whose_segment_touches_it():
    free = np.ones((25, 25), dtype=bool)
    free[12, 14] = False  # on the straight row-12 segment from node 12 (12, 12) to node 13 (12, 17)
    lay, g = full_graph(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
    nb = g.neighbors_lattice
    assert nb[12, 13] == -1 and nb[13, 11] == -1
    assert nb[12, 14] == -1  # (12, 12) -> (12, 22) passes it too
    assert nb[11, 14] == -1 and nb[11, 13] == 12  # (12, 7) -> (12, 17) passes it; (12, 7) -> (12, 12) stops short
    assert nb[12, 18] == 18 and nb[12, 8] == 8 and nb[7, 18] == 13  # these diagonals miss the cell
    # (7, 12) -> (17, 17): column = 12 + (row - 7) / 2, at row 11.5 column 14.25, inside the cell (13.5-14.5)
    assert nb[7, 23] == -1 and nb[18, 1] == -1
    assert nb[7, 22] == 17  # (7, 12) -> (17, 12) runs down column 12


def test_a_wall_touching_a_diagonal_only_at_a_corner_still_blocks_it():
    # node 6 sits at (7, 7), node 12 at (12, 12): the segment runs through the shared corner (7.5, 7.5) of cells
    # (7, 8) and (8, 7); corners count, so either wall blocks the edge. (9, 7) lies off the line (its rows start
    # at 8.5 where the line is at column 8.5 > 7.5): the diagonal stays, the vertical 6 -> 11 is blocked.
    for wall, diag_kept in (((8, 7), False), ((7, 8), False), ((9, 7), True)):
        free = np.ones((25, 25), dtype=bool)
        free[wall] = False
        _, g = full_graph(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
        assert (g.neighbors_lattice[6, 18] == 12) == diag_kept, wall
        assert (g.neighbors_lattice[12, 6] == 6) == diag_kept, wall
    free = np.ones((25, 25), dtype=bool)
    free[9, 7] = False
    _, g = full_graph(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
    assert g.neighbors_lattice[6, 17] == -1  # (7, 7) -> (12, 7) runs down column 7 through (9, 7)


def test_a_node_on_a_wall_moves_to_the_nearest_free_cell_lower_row_first():
    free = np.ones((25, 25), dtype=bool)
    free[12, 12] = False
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
    assert lay.cell_rc[12].tolist() == [11, 12]  # four cells at distance 1: lower row wins
    free[11, 12] = False
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
    assert lay.cell_rc[12].tolist() == [12, 11]  # then lower column
    free[12, 11] = False
    free[12, 13] = False
    free[13, 12] = False
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
    assert lay.cell_rc[12].tolist() == [11, 11]  # distance sqrt 2, lowest row and column of the four
    np.testing.assert_allclose(lay.xy[12], [11 * 0.4, 11 * 0.4])
    assert lay.valid.all()
    others = [k for k in range(25) if k != 12]
    assert lay.cell_rc[others].tolist() == [[2 + 5 * (k // 5), 2 + 5 * (k % 5)] for k in others]


def test_the_fallback_reaches_exactly_half_a_spacing_and_no_further():
    # step 5: half a spacing is 2.5 cells; a 5 x 5 wall block centred on the point leaves only its corners
    # (distance sqrt 8 > 2.5) and cells 3 away: no node.
    free = np.ones((25, 25), dtype=bool)
    free[10:15, 10:15] = False
    free[10, 10] = True  # a corner of the block: sqrt 8 = 2.83 cells away, beyond 2.5
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
    assert not lay.valid[12] and lay.valid.sum() == 24
    g = ViewpointGraph(lay)
    g.update(free.ravel())
    assert g.n_nodes == 24 and 12 not in g.node_ids.tolist() and g.index_of[12] == -1
    assert (g.neighbors_lattice[:, :] != 12).all()
    # step 6 on 31 x 31 (lattice 6 x 6, row0 = col0 = (30 - 30) // 2 = 0; point (2, 2) at cell (12, 12)):
    # half a spacing is 3 cells, and a free cell exactly 3 away (a distance of 9 squared) is within it
    free = np.ones((31, 31), dtype=bool)
    free[9:16, 9:16] = False
    free[9, 12] = True  # (-3, 0): distance exactly 3
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.5), 3.0)
    assert lay.step == 6 and lay.lat_cols == 6
    pid = 2 * 6 + 2
    assert lay.valid[pid] and lay.cell_rc[pid].tolist() == [9, 12]
    free[9, 12] = False
    free[10, 10] = True  # (-2, -2): distance sqrt 8 < 3, nearer than any other free cell
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.5), 3.0)
    assert lay.cell_rc[pid].tolist() == [10, 10]


def test_the_fallback_stays_inside_the_map():
    # the lattice point (0, 0) of a 6 x 6 map with step 5 (row0 = col0 = 0) is a wall, and so are its in-map
    # neighbours within 2.5 cells except (2, 1): the node goes there; cells "above" row 0 do not exist
    free = np.ones((6, 6), dtype=bool)
    for r in range(3):
        for c in range(3):
            if r * r + c * c <= 6.25:
                free[r, c] = False
    free[2, 1] = True
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
    assert lay.cell_rc[0].tolist() == [2, 1]
    free[2, 1] = False
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0)
    assert not lay.valid[0] and lay.valid[1:].all()


def test_the_fallback_reaches_row_zero_and_column_zero():
    # 6 x 6, step 5, lattice point (0, 0) a wall: of the four cells at distance 1, (-1, 0) and (0, -1) are off the
    # map; (0, 1) is the first inside (row 0, lower row first)
    free = np.ones((6, 6), dtype=bool)
    free[0, 0] = False
    assert NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0).cell_rc[0].tolist() == [0, 1]
    free[0, 1] = False  # then (1, 0): column 0
    assert NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0).cell_rc[0].tolist() == [1, 0]
    # the far corner point (5, 5) of the same lattice: (4, 5) first, then (5, 4)
    free = np.ones((6, 6), dtype=bool)
    free[5, 5] = False
    assert NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0).cell_rc[3].tolist() == [4, 5]
    free[4, 5] = False
    assert NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), 2.0).cell_rc[3].tolist() == [5, 4]


def test_kept_nodes_sit_where_given_and_bad_kept_cells_are_refused():
    occ = open_map()
    lay = NodeLayout(occ, 2.0, kept=(np.array([3, 12]), np.array([[1, 1], [13, 14]])))
    assert lay.cell_rc[3].tolist() == [1, 1] and lay.cell_rc[12].tolist() == [13, 14]
    assert lay.cell_rc[4].tolist() == [2, 22]
    np.testing.assert_allclose(lay.xy[12], [14 * 0.4, 13 * 0.4])
    free = np.ones((25, 25), dtype=bool)
    free[0, 0] = False
    wall = OccupancyMap.from_free(free, cell_size=0.4)
    with pytest.raises(ValueError, match="one free cell of this map per kept lattice id"):
        NodeLayout(wall, 2.0, kept=(np.array([0]), np.array([[0, 0]])))
    with pytest.raises(ValueError, match="one free cell of this map per kept lattice id"):
        NodeLayout(occ, 2.0, kept=(np.array([0, 1]), np.array([[2, 2]])))
    # a kept id whose lattice point has no node on this map exists all the same
    free = np.ones((25, 25), dtype=bool)
    free[10:15, 10:15] = False
    blocked = OccupancyMap.from_free(free, cell_size=0.4)
    assert not NodeLayout(blocked, 2.0).valid[12]
    assert NodeLayout(blocked, 2.0, kept=(np.array([12]), np.array([[9, 12]]))).valid[12]


def test_a_one_point_lattice_has_its_node_and_no_edges():
    occ = open_map(3, 4)
    lay, g = full_graph(occ, 2.0)
    assert lay.n_lattice == 1 and lay.cell_rc.tolist() == [[1, 1]]  # (2 - 0) // 2, (3 - 0) // 2
    assert g.n_nodes == 1 and len(g.edge_list()[0]) == 0
    assert g.neighbors.tolist() == [[-1] * 12 + [0] + [-1] * 12]


# --- growth in a partly known grid -----------------------------------------------------------------------

def test_nodes_and_edges_appear_as_cells_become_known_and_never_go():
    occ = open_map()
    lay = NodeLayout(occ, 2.0)
    g = ViewpointGraph(lay)
    assert g.n_nodes == 0 and g.version == 0 and len(g.node_ids) == 0
    with pytest.raises(ValueError, match="no nodes yet"):
        g.nearest_node((0.0, 0.0))
    known = np.zeros((25, 25), dtype=bool)
    assert g.update(known.ravel()) is False and g.version == 0
    # know the cells of nodes 12 (12, 12) and 13 (12, 17), but not the cells between them: two nodes, no edge
    known[12, 12] = known[12, 17] = True
    assert g.update(known.ravel()) is True and g.version == 1
    assert g.node_ids.tolist() == [12, 13] and g.n_nodes == 2
    assert g.neighbors.tolist() == [[-1] * 12 + [0] + [-1] * 12, [-1] * 12 + [1] + [-1] * 12]
    assert g.index_of[12] == 0 and g.index_of[13] == 1 and g.index_of[0] == -1
    assert len(g.edge_list()[0]) == 0
    assert g.update(known.ravel()) is False and g.version == 1  # nothing new
    known[12, 13:16] = True  # still missing (12, 16)
    assert g.update(known.ravel()) is False and g.neighbors_lattice[12, 13] == -1
    known[12, 16] = True
    assert g.update(known.ravel()) is True and g.version == 2
    assert g.neighbors_lattice[12, 13] == 13 and g.neighbors_lattice[13, 11] == 12
    nb = g.neighbors
    assert nb[0, 13] == 1 and nb[1, 11] == 0 and nb[0, 12] == 0 and nb[1, 12] == 1
    a, b, w = g.edge_list()
    assert sorted(a.tolist() + b.tolist()) == [0, 1] and len(a) == 1 and w.tolist() == pytest.approx([2.0])
    assert g.adjacency()[0, 1] == pytest.approx(2.0) and g.adjacency()[1, 0] == pytest.approx(2.0)
    # node 7 (7, 12) appears: indices shift (ids ascending), edges follow by id
    known[7:12, 12] = True
    assert g.update(known.ravel()) is True
    assert g.node_ids.tolist() == [7, 12, 13]
    assert g.neighbors[1, 7] == 0 and g.neighbors[0, 17] == 1 and g.neighbors[2, 11] == 1
    assert g.neighbors[0, 18] == -1  # (7, 12) -> (12, 17) crosses unknown cells
    assert g.adjacency().shape == (3, 3) and g.adjacency()[0, 1] == pytest.approx(2.0)
    # forgetting cells (a smaller grid) removes nothing
    assert g.update(np.zeros(625, dtype=bool)) is False
    assert g.node_ids.tolist() == [7, 12, 13] and g.neighbors_lattice[12, 13] == 13
    # the full grid gives the full graph
    assert g.update(occ.free.ravel()) is True
    assert g.n_nodes == 25 and len(g.edge_list()[0]) == 168


def test_the_index_views_are_read_only():
    lay, g = full_graph(open_map(), 2.0)
    for arr in (g.neighbors, g.node_ids, g.index_of):
        with pytest.raises(ValueError):
            arr[0] = 0


def test_nearest_node_is_the_closest_existing_node():
    occ = open_map()
    lay = NodeLayout(occ, 2.0)
    g = ViewpointGraph(lay)
    known = np.zeros((25, 25), dtype=bool)
    known[2, 2] = known[12, 12] = known[22, 22] = True  # nodes 0, 12, 24 at (0.8, 0.8), (4.8, 4.8), (8.8, 8.8)
    g.update(known.ravel())
    assert g.nearest_node((0.0, 0.0)) == 0
    assert g.nearest_node((3.0, 2.9)) == 12  # 2.62 m from (4.8, 4.8), 3.04 m from (0.8, 0.8)
    assert g.nearest_node((2.0, 3.0)) == 0   # 2.51 m from (0.8, 0.8), 3.33 m from (4.8, 4.8)
    assert g.nearest_node(np.array([9.5, 7.0])) == 24
    assert g.nearest_node((4.8, 4.9)) == 12
    # straight-line distance, not city-block: nodes 0 (0.8, 0.8) and 11 (cell (12, 7): (2.8, 4.8)); from
    # (2.3, 2.45) node 0 is 2.23 m away (3.15 m by blocks), node 11 2.40 m (2.85 m by blocks)
    g2 = ViewpointGraph(lay)
    known = np.zeros((25, 25), dtype=bool)
    known[2, 2] = known[12, 7] = True
    g2.update(known.ravel())
    assert g2.node_ids.tolist() == [0, 11]
    assert g2.nearest_node((2.3, 2.45)) == 0


# --- fifth session (issue 27 mutation survivors) -----------------------------------------------------------

def test_a_single_kept_node_may_be_given_as_a_scalar_id_and_one_cell():
    # kept ids are flattened: a scalar id with its one (row, col) cell, or ids given as a (1, k) row, work alike
    occ = open_map()
    lay = NodeLayout(occ, 2.0, kept=(3, (1, 1)))
    assert lay.cell_rc[3].tolist() == [1, 1] and lay.valid[3]
    lay = NodeLayout(occ, 2.0, kept=([[3, 12]], [[1, 1], [13, 14]]))
    assert lay.cell_rc[3].tolist() == [1, 1] and lay.cell_rc[12].tolist() == [13, 14]


def test_nearest_node_on_a_graph_without_nodes_says_so():
    g = ViewpointGraph(NodeLayout(open_map(), 2.0))
    with pytest.raises(ValueError) as e:
        g.nearest_node((0.0, 0.0))
    assert str(e.value) == "the graph has no nodes yet"
