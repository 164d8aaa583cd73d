"""The viewpoint graph: lattice ids, edges never crossing walls, growth in unknown maps."""

import numpy as np

from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.pursuit import SLOT_OFFSETS, NodeLayout, ViewpointGraph, World, WorldConfig
from viper_sim.pursuit.scenarios import corridor_rooms, pillar_room


def _maze(seed=0, shape=(45, 55)):
    rng = np.random.default_rng(seed)
    free = np.zeros(shape, dtype=bool)
    free[1:-1, 1:-1] = True
    for _ in range(12):  # random wall segments
        r, c = rng.integers(2, shape[0] - 2), rng.integers(2, shape[1] - 2)
        if rng.random() < 0.5:
            free[r, max(1, c - 8) : c + 8] = False
        else:
            free[max(1, r - 8) : r + 8, c] = False
    return OccupancyMap.from_free(free, cell_size=0.4, name=f"maze{seed}")


def _edges_never_touch_obstacles(occ, graph):
    lay = graph.layout
    a, b, _ = graph.edge_list()
    ids = graph.node_ids
    pa = lay.cell_rc[ids[a]].astype(float)
    pb = lay.cell_rc[ids[b]].astype(float)
    t = np.linspace(0.0, 1.0, 400)
    pts = pa[:, None, :] + t[None, :, None] * (pb - pa)[:, None, :]
    q = np.floor(pts + 0.5).astype(int)  # the cell holding each dense sample of the segment
    assert occ.free[q[..., 0], q[..., 1]].all()
    return len(a)


def test_no_edge_crosses_a_wall():
    for seed in range(4):
        occ = _maze(seed)
        lay = NodeLayout(occ, node_spacing=2.0)
        g = ViewpointGraph(lay)
        g.update(occ.free.ravel())
        assert _edges_never_touch_obstacles(occ, g) > 50
        # every supercover cell of every edge is free
        done = ~g._pending
        assert occ.free.ravel()[lay.edge_cells[done]].all()


def test_slots_match_lattice_offsets_and_edges_are_symmetric():
    occ = _maze(1)
    lay = NodeLayout(occ, node_spacing=2.0)
    g = ViewpointGraph(lay)
    g.update(occ.free.ravel())
    nb = g.neighbors_lattice
    for a in np.flatnonzero(g.exists):
        for k in range(25):
            b = nb[a, k]
            if b < 0:
                continue
            assert np.array_equal(lay.lat_ij[b] - lay.lat_ij[a], SLOT_OFFSETS[k])
            assert nb[b, 24 - k] == a
        assert nb[a, 12] == a
    # index view agrees with the lattice view
    idx = g.neighbors
    ids = g.node_ids
    for i in range(0, len(ids), 7):
        for k in range(25):
            j = idx[i, k]
            assert (j < 0) == (nb[ids[i], k] < 0)
            if j >= 0:
                assert ids[j] == nb[ids[i], k]


def test_lattice_geometry_and_fallback_nodes():
    occ = pillar_room()
    lay = NodeLayout(occ, node_spacing=4.0)
    assert lay.step == 10
    assert lay.lat_rows == 4 and lay.lat_cols == 4
    # every node sits on a free cell within half a spacing of its lattice point
    base = np.stack([lay.row0 + lay.lat_ij[:, 0] * 10, lay.col0 + lay.lat_ij[:, 1] * 10], axis=1)
    v = lay.valid
    assert occ.free[lay.cell_rc[v, 0], lay.cell_rc[v, 1]].all()
    assert (np.linalg.norm(lay.cell_rc[v] - base[v], axis=1) <= 5.0).all()
    # lattice point (10, 10) sits on the pillar's corner: its node moved to a free cell nearby
    k = 1 * lay.lat_cols + 1
    assert not occ.free[10, 10] and v[k] and tuple(lay.cell_rc[k]) != (10, 10)
    # world positions follow the map's cell convention
    assert np.allclose(lay.xy, occ.cell_to_world(lay.cell_rc))


def test_no_node_deep_inside_an_obstacle():
    free = np.zeros((40, 40), dtype=bool)
    free[1:-1, 1:-1] = True
    free[8:32, 8:32] = False  # lattice points (14|24, 14|24) are 7 cells from free space
    lay = NodeLayout(OccupancyMap.from_free(free, cell_size=0.4), node_spacing=4.0)
    assert lay.row0 == 4 and lay.col0 == 4
    inner = np.isin(lay.lat_ij[:, 0], [1, 2]) & np.isin(lay.lat_ij[:, 1], [1, 2])
    assert not lay.valid[inner].any() and lay.valid[~inner].all()


def test_node_ids_stable_and_growing_in_unknown_map():
    occ = corridor_rooms()
    cfg = WorldConfig(n_agents=2, sensor_range=5.0, node_spacing=2.0, max_steps=40)
    w = World(occ, cfg, seed=3)
    obs = w.reset()
    rng = np.random.default_rng(3)
    prev_ids = set(obs[0].node_ids.tolist())
    pos = {int(i): tuple(w.layout.xy[i]) for i in prev_ids}
    grew = False
    while not w.done:
        acts = [int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs]
        obs = w.step(acts).observations
        ids = obs[0].node_ids
        assert prev_ids <= set(ids.tolist())  # nodes never disappear
        grew |= len(ids) > len(prev_ids)
        for i, xy in zip(ids.tolist(), obs[0].node_xy):
            if i in pos:
                assert np.allclose(pos[i], xy, atol=1e-5)  # an id keeps its position
            pos[i] = tuple(xy)
        # every node of the belief graph is known free, and a node of the truth graph
        assert (w.belief.ravel()[w.layout.cell_flat[ids]] == 1).all()
        assert w.truth_graph.exists[ids].all()
        prev_ids = set(ids.tolist())
    assert grew
    assert len(prev_ids) <= w.truth_graph.n_nodes


def test_known_map_graph_equals_truth_graph():
    occ = corridor_rooms()
    w = World(occ, WorldConfig(n_agents=1, known_map=True, node_spacing=2.0), seed=0)
    obs = w.reset()
    assert np.array_equal(obs[0].node_ids, w.truth_graph.node_ids)
    assert np.array_equal(obs[0].neighbors, w.truth_graph.neighbors)
