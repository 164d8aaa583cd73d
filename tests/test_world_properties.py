"""Invariants of the world on random small maps (Hypothesis), determinism, feature ranges."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.pursuit import BELIEF_FREE, World, WorldConfig
from viper_sim.pursuit.scenarios import corridor_rooms


def random_map(seed: int, rows: int, cols: int) -> OccupancyMap:
    rng = np.random.default_rng(seed)
    free = np.zeros((rows, cols), dtype=bool)
    free[1:-1, 1:-1] = True
    for _ in range(int(rng.integers(2, 8))):
        h, w = rng.integers(2, max(3, rows // 3)), rng.integers(2, max(3, cols // 3))
        r, c = rng.integers(1, rows - h), rng.integers(1, cols - w)
        free[r : r + h, c : c + w] = False
    return OccupancyMap.from_free(free, cell_size=0.4, name=f"random{seed}")


def check_invariants(w: World, obs, prev_cleared=None, res=None, distinct=True):
    cfg = w.config
    free = w.free
    known_free = w.belief == BELIEF_FREE
    assert not (w.cleared & ~free).any()
    assert not (w.cleared & ~known_free).any()  # cleared cells have been seen
    assert not (w.frontier & ~w.cleared).any()
    assert not (w.uncovered_frontier & ~w.frontier).any()
    assert w.metrics["cleared_rate"] == pytest.approx(w.cleared.sum() / free.sum())
    assert w.metrics["explored_rate"] == pytest.approx(known_free.sum() / free.sum())
    assert w.success == bool(w.cleared[free].all())
    if res is not None:
        delta = int(w.cleared.sum()) - int(prev_cleared.sum())
        assert res.info["newly_cleared"] - res.info["recontaminated"] == delta
        assert res.info["newly_cleared"] == int((w.cleared & ~prev_cleared).sum())
        expected = (cfg.reward_per_cell * delta - cfg.reward_per_metre * res.info["step_length"]
                    + (cfg.reward_success if res.success else 0.0))
        assert res.reward == pytest.approx(expected, abs=1e-9)
        assert res.info["step_length"] == pytest.approx(
            max(res.info["agent_lengths"] - getattr(w, "_test_prev_lengths")))
    w._test_prev_lengths = w.metrics["agent_lengths"].copy()
    n = cfg.n_agents
    for i, o in enumerate(obs):
        f = o.features
        N = len(o.node_ids)
        assert f.shape == (N, 8) and f.dtype == np.float32
        assert o.neighbors.shape == (N, 25) and o.node_xy.shape == (N, 2)
        assert o.agent_index == i and 0 <= o.current < N and o.agent_nodes[i] == o.current
        assert np.array_equal(o.action_mask, o.neighbors[o.current] >= 0) or w.failed_agents[i]
        assert o.action_mask[12]
        rel = (o.node_xy - o.node_xy[o.current]) / cfg.position_scale
        assert np.allclose(f[:, :2], rel, atol=1e-5)
        for col in (4, 5, 6, 7):
            assert np.isin(f[:, col], (0.0, 1.0)).all()
        u, uu = f[:, 2] * cfg.utility_scale, f[:, 3] * cfg.utility_scale
        assert np.allclose(u, np.rint(u), atol=1e-4) and (u >= -1 - 1e-5).all()
        assert (uu <= u + 1e-5).all()
        contaminated_node = f[:, 5] == 0
        assert np.allclose(u[contaminated_node], -1.0) and np.allclose(uu[contaminated_node], -1.0)
        assert ((f[:, 6] <= f[:, 5])).all()
        if cfg.evader_speed is None:
            assert (f[:, 6] == 0).all()
        others = {int(x) for j, x in enumerate(o.agent_nodes) if j != i}  # may include its own node after step_to
        assert set(np.flatnonzero(f[:, 7]).tolist()) == others
        g = f[:, 4] > 0
        if (u > 0).any() and g.any():
            assert g[o.current] and (u[g] > 0).any()
        # node cleared flags agree with the grid
        cells = w.layout.cell_flat[o.node_ids]
        assert np.array_equal(f[:, 5] > 0, w.cleared.ravel()[cells])
        if distinct:  # step() resolves conflicts; step_to only snaps flown positions
            assert len(set(o.agent_nodes.tolist())) == n


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    rows=st.integers(18, 34),
    cols=st.integers(18, 34),
    n_agents=st.integers(1, 3),
    speed=st.sampled_from([None, 0.8, 2.0]),
    known=st.booleans(),
)
def test_invariants_random_maps(seed, rows, cols, n_agents, speed, known):
    occ = random_map(seed, rows, cols)
    cfg = WorldConfig(n_agents=n_agents, sensor_range=3.0 + (seed % 4), node_spacing=1.2, evader_speed=speed,
                      known_map=known, max_steps=12)
    w = World(occ, cfg, seed=seed)
    try:
        obs = w.reset()
    except Exception as e:  # tiny components can hold fewer nodes than agents
        assert "fewer than" in str(e)
        return
    check_invariants(w, obs)
    rng = np.random.default_rng(seed)
    while not w.done:
        prev = w.cleared.copy()
        if rng.random() < 0.25:  # a flown arrival: near a neighbour node, with some drift
            acts = [int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs]
            nb = w.graph.neighbors_lattice[w.agent_nodes, acts]
            res = w.step_to(w.layout.xy[nb] + rng.normal(0.0, 0.3, size=(n_agents, 2)))
            flown = True
        else:
            res = w.step([int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs])
            flown = False
        obs = res.observations
        check_invariants(w, obs, prev, res, distinct=not flown)
    priv = w.observe_privileged()
    assert set(obs[0].node_ids.tolist()) <= set(priv[0].node_ids.tolist())
    assert np.array_equal(priv[0].node_ids, w.truth_graph.node_ids)
    common, ia, ib = np.intersect1d(obs[0].node_ids, priv[0].node_ids, return_indices=True)
    assert np.array_equal(obs[0].features[ia, 5], priv[0].features[ib, 5])
    assert np.array_equal(obs[0].features[ia, :2], priv[0].features[ib, :2])


def _rollout(seed, policy_seed, speed, steps=25):
    occ = corridor_rooms()
    w = World(occ, WorldConfig(n_agents=3, sensor_range=5.0, node_spacing=2.0, evader_speed=speed), seed=seed)
    obs = w.reset()
    rng = np.random.default_rng(policy_seed)
    trace = [np.concatenate([o.features.ravel() for o in obs])]
    rewards = []
    for _ in range(steps):
        if w.done:
            break
        r = w.step([int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs])
        obs = r.observations
        trace.append(np.concatenate([o.features.ravel() for o in obs] + [o.node_ids.astype(np.float32) for o in obs]))
        rewards.append(r.reward)
    return trace, rewards, w


@pytest.mark.parametrize("speed", [None, 2.0])
def test_same_seed_same_episode(speed):
    t1, r1, w1 = _rollout(7, 1, speed)
    t2, r2, w2 = _rollout(7, 1, speed)
    assert r1 == r2 and len(t1) == len(t2)
    assert all(np.array_equal(a, b) for a, b in zip(t1, t2))
    t3, _, w3 = _rollout(8, 1, speed)
    assert not np.array_equal(w1.cleared, w3.cleared) or not all(np.array_equal(a, b) for a, b in zip(t1, t3))
    # reset(seed=...) replays as well
    obs = w1.reset(seed=7)
    assert np.array_equal(np.concatenate([o.features.ravel() for o in obs]), t1[0])


def _geodesic_to(sources, free):
    """8-connected geodesic distance (cells) from ``sources`` through ``free`` (no corner cutting)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    rows, cols = free.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, wts = [], [], []
    for dr, dc in [(0, 1), (1, 0), (1, 1), (1, -1)]:
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        ok = free[r0:r1, c0:c1] & free[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        if dr and dc:  # a diagonal step needs a free side cell
            ok &= free[r0 + dr : r1 + dr, c0:c1] | free[r0:r1, c0 + dc : c1 + dc]
        a.append(idx[r0:r1, c0:c1][ok])
        b.append(idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok])
        wts.append(np.full(int(ok.sum()), np.hypot(dr, dc)))
    a, b, wts = np.concatenate(a), np.concatenate(b), np.concatenate(wts)
    m = coo_matrix((wts, (a, b)), shape=(rows * cols,) * 2).tocsr()
    src = np.flatnonzero(sources)
    d = dijkstra(m, directed=False, indices=src, min_only=True)
    return d.reshape(rows, cols)


def test_bounded_counterfactual_marks_nodes_near_contamination():
    occ = corridor_rooms()
    w = World(occ, WorldConfig(n_agents=1, sensor_range=6.0, node_spacing=2.0, evader_speed=4.0), seed=0)
    obs = w.reset(start_nodes=[w.truth_graph.nearest_node(occ.cell_to_world((15, 10)))])
    f = obs[0].features
    cleared = f[:, 5] > 0
    cf = f[:, 6] > 0
    assert cleared.any() and cf.any() and (cleared & ~cf).any()
    d = _geodesic_to(w.free & ~w.cleared, w.free).ravel()[w.layout.cell_flat[obs[0].node_ids]] * 0.4
    # counterfactually cleared nodes are out of the evader's reach, the others within it
    # (8-connected geodesic distance, which is within 8 % of the Euclidean one)
    assert (d[cf] > 4.0 * 0.9).all()
    assert (d[cleared & ~cf] <= 4.0 * 1.2).all()
    # unbounded: always 0
    w = World(occ, WorldConfig(n_agents=1, sensor_range=6.0, node_spacing=2.0), seed=0)
    assert (w.reset()[0].features[:, 6] == 0).all()


def test_utility_counts_visible_frontier_points():
    from viper_sim.pursuit.clearing import frontier_points
    from viper_sim.pursuit.visibility import segments_clear

    occ = corridor_rooms()
    w = World(occ, WorldConfig(n_agents=2, sensor_range=6.0, node_spacing=2.0), seed=0)
    w.reset()
    pts, unc = frontier_points(w.frontier, w.uncovered_frontier, 3)
    assert len(pts) > 0
    ids, util, uutil = w.node_utility()
    free_flat = w.belief.ravel() == BELIEF_FREE
    rng = np.random.default_rng(0)
    for i in rng.choice(len(ids), size=min(15, len(ids)), replace=False):
        rc = w.layout.cell_rc[ids[i]]
        if not w.cleared[rc[0], rc[1]]:
            assert util[i] == -1 and uutil[i] == -1
            continue
        d = np.linalg.norm(pts - rc, axis=1) * 0.4
        near = d < 16.0
        vis = segments_clear(free_flat, occ.cols, np.repeat(rc[None], near.sum(), 0), pts[near])
        assert util[i] == vis.sum() and uutil[i] == (vis & unc[near]).sum()


@pytest.mark.parametrize("speed", [None, 2.0])
def test_preview_predicts_step_exactly(speed):
    occ = corridor_rooms()
    w = World(occ, WorldConfig(n_agents=3, sensor_range=5.0, node_spacing=2.0, evader_speed=speed), seed=4)
    obs = w.reset()
    rng = np.random.default_rng(4)
    for _ in range(15):
        acts = [int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs]
        before = (w.cleared.copy(), w.belief.copy(), w.agent_xy.copy(), w.step_count)
        targets = w.resolve_actions(acts)
        p = w.preview(targets)
        assert np.array_equal(w.cleared, before[0]) and np.array_equal(w.belief, before[1])
        assert np.array_equal(w.agent_xy, before[2]) and w.step_count == before[3]
        r = w.step(acts)
        assert np.array_equal(w.agent_nodes, targets)
        assert p["newly_cleared"] == r.info["newly_cleared"] and p["recontaminated"] == r.info["recontaminated"]
        assert p["reward"] == pytest.approx(r.reward) and p["success"] == r.success
        assert p["cleared_rate"] == pytest.approx(r.info["cleared_rate"])
        obs = r.observations
        if w.done:
            break
