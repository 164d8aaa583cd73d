"""World behaviour on the paper's handcrafted scenarios, and the step mechanics."""

import numpy as np
import pytest

from viper_sim.errors import ViperError
from viper_sim.pursuit import AgentFailure, World, WorldConfig
from viper_sim.pursuit.scenarios import corridor_rooms, open_room, pillar_room, room_slices


def _node_at(w, rc):
    return w.truth_graph.nearest_node(w.map.cell_to_world(rc))


def _xy(w, rc):
    return w.map.cell_to_world(rc)


# ---------------------------------------------------------------- pillar room (Fig. 9a)

def test_pillar_room_one_agent_never_succeeds():
    occ = pillar_room()
    cfg = WorldConfig(n_agents=1, node_spacing=2.0, sensor_range=20.0, max_steps=150, max_length=1e9)
    w = World(occ, cfg, seed=0)
    best = 0.0
    # random walks from several starts ...
    for seed in range(3):
        obs = w.reset(seed=seed)
        rng = np.random.default_rng(seed)
        while not w.done:
            a = [int(rng.choice(np.flatnonzero(obs[0].action_mask)))]
            r = w.step(a)
            obs = r.observations
            assert not r.success
            best = max(best, r.info["cleared_rate"])
    # ... and a systematic tour visiting every node in turn, twice round
    w.reset(start_nodes=[_node_at(w, (4, 4))])
    ids = w.truth_graph.node_ids
    ang = np.arctan2(*(w.layout.xy[ids] - w.layout.xy[ids].mean(axis=0)).T[::-1])
    tour = ids[np.argsort(ang)]
    for node in np.concatenate([tour, tour]):
        r = w.step_to(w.layout.xy[node][None, :])
        assert not r.success and not w.success
        best = max(best, r.info["cleared_rate"])
    assert 0.5 < best < 1.0


def test_pillar_room_two_agents_clear_it():
    occ = pillar_room()
    w = World(occ, WorldConfig(n_agents=2, node_spacing=2.0, sensor_range=20.0), seed=0)
    w.reset(start_nodes=[_node_at(w, (4, 4)), _node_at(w, (4, 9))])
    assert not w.success and w.frontier.any()
    # agent 0 guards the south-west corner; agent 1 walks round the pillar's south and east sides
    r = w.step_to(np.array([_xy(w, (4, 4)), _xy(w, (4, 27))]))
    assert not r.success
    before = r.info["cleared_rate"]
    r = w.step_to(np.array([_xy(w, (4, 4)), _xy(w, (27, 27))]))
    assert r.success and r.done and w.metrics["cleared_rate"] == 1.0
    assert not w.frontier.any() and not w.uncovered_frontier.any()
    assert r.info["recontaminated"] == 0
    newly = r.info["newly_cleared"]
    assert newly == round((1.0 - before) * w.free_cells)
    assert r.reward == pytest.approx(1e-3 * newly - r.info["step_length"] / 30.0 + 30.0)


def test_pillar_room_failed_guard_breaks_the_two_agent_plan():
    occ = pillar_room()
    cfg = WorldConfig(n_agents=2, node_spacing=2.0, sensor_range=20.0, failures=(AgentFailure(0, at_step=0),))
    w = World(occ, cfg, seed=0)
    w.reset(start_nodes=[_node_at(w, (4, 4)), _node_at(w, (4, 9))])
    node0, xy0 = int(w.agent_nodes[0]), w.agent_xy[0].copy()
    # the same plan as with two working agents, but agent 0 has failed: it neither moves nor senses
    r1 = w.step_to(np.array([_xy(w, (4, 4)), _xy(w, (4, 27))]))
    r2 = w.step_to(np.array([_xy(w, (27, 4)), _xy(w, (27, 27))]))
    assert w.failed_agents.tolist() == [True, False]
    assert int(w.agent_nodes[0]) == node0 and np.allclose(w.agent_xy[0], xy0)
    assert r2.info["agent_lengths"][0] == 0.0
    assert not r1.success and not r2.success  # the west side was left unwatched and got recontaminated
    assert r1.info["recontaminated"] > 0
    assert not w.cleared[12:19, 1:10].any()  # the middle of the west side
    assert r2.observations[0].action_mask.tolist() == [k == 12 for k in range(25)]
    # step(): a failed agent's action is ignored, whatever it is
    w.step([3, 12])
    assert int(w.agent_nodes[0]) == node0


def test_failure_on_cleared_rate():
    occ = corridor_rooms()
    cfg = WorldConfig(n_agents=2, sensor_range=5.0, node_spacing=2.0, failures=(AgentFailure(1, at_cleared=0.3),))
    w = World(occ, cfg, seed=1)
    obs = w.reset()
    rng = np.random.default_rng(1)
    failed_at = None
    for k in range(30):
        rate = w.metrics["cleared_rate"]
        obs = w.step([int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs]).observations
        if w.failed_agents[1] and failed_at is None:
            failed_at = k
            assert rate >= 0.3
            frozen = int(w.agent_nodes[1])
        if failed_at is not None:
            assert int(w.agent_nodes[1]) == frozen
        if w.done:
            break
    assert failed_at is not None and not w.failed_agents[0]


# ---------------------------------------------------------------- corridor with rooms (Fig. 9d)

def _corridor_walk(evader_speed):
    occ = corridor_rooms()
    rooms = room_slices(occ)
    cfg = WorldConfig(n_agents=1, sensor_range=6.0, node_spacing=2.0, evader_speed=evader_speed)
    w = World(occ, cfg, seed=0)
    w.reset(start_nodes=[_node_at(w, (15, 10))])
    assert w.cleared[rooms[0]].all()  # the start room is seen whole
    for rc in [(6, 10), (2, 10), (2, 30), (6, 30), (15, 30)]:
        w.step_to(_xy(w, rc)[None, :])
    assert w.cleared[rooms[0]].all() and w.cleared[rooms[1]].all()
    contaminated_before = w.free & ~w.cleared
    lost = 0
    # leave the corridor unguarded: hide in room B's far corner for three steps
    for _ in range(3):
        r = w.step_to(_xy(w, (24, 38))[None, :])
        lost += r.info["recontaminated"]
    return w, rooms, contaminated_before, lost


def test_corridor_unguarded_unbounded_evader_recontaminates_cleared_room():
    w, rooms, _, lost = _corridor_walk(None)
    assert not w.cleared[rooms[0]].any()  # the whole first room is lost
    assert lost >= w.free[rooms[0]].sum()


def test_corridor_unguarded_bounded_evader_recontaminates_only_near_frontier():
    from scipy import ndimage

    w, rooms, cont_before, lost = _corridor_walk(0.8)  # 2 cells per step
    assert w.cleared[rooms[0]].all()  # far from the frontier: untouched
    assert lost > 0
    newly_lost = (w.free & ~w.cleared) & ~cont_before
    # every lost cell lies within 3 steps x 2 cells (x 1.12 octagonal slack) of the old contamination
    dist = ndimage.distance_transform_edt(~cont_before)
    assert newly_lost.any() and dist[newly_lost].max() <= 3 * 2 * 1.12 + 1e-9


# ---------------------------------------------------------------- mechanics

def test_conflict_lower_index_keeps_target_other_takes_nearest_free_neighbour():
    occ = open_room(30, 30)
    occ = open_room(40, 40)
    w = World(occ, WorldConfig(n_agents=3, node_spacing=2.0, sensor_range=3.0), seed=0)
    a, b, c = _node_at(w, (10, 10)), _node_at(w, (10, 15)), _node_at(w, (20, 20))
    w.reset(start_nodes=[a, b, c])
    nb = w.graph.neighbors_lattice
    east = 13  # slot (0, +1)
    assert nb[a, east] == b
    # agents 0 and 1 both want node b (agent 1 stays), agent 2 stays
    r = w.step([east, 12, 12])
    assert int(w.agent_nodes[0]) == b
    assert int(w.agent_nodes[1]) != b
    d = np.linalg.norm(w.layout.xy[w.agent_nodes[1]] - w.layout.xy[b])
    options = [x for x in nb[b] if x >= 0 and x not in (b, c)]
    assert d == pytest.approx(min(np.linalg.norm(w.layout.xy[options] - w.layout.xy[b], axis=1)))
    assert len(set(w.agent_nodes.tolist())) == 3
    assert r.observations[0].features[r.observations[0].agent_nodes[1], 7] == 1.0
    no_edge = int(np.flatnonzero(~r.observations[0].action_mask)[0]) if not r.observations[0].action_mask.all() else 25
    with pytest.raises(ViperError, match="no edge"):
        w.step([no_edge, 12, 12])


def test_step_to_snaps_to_nearest_node_and_keeps_arrival_point():
    occ = open_room(30, 30)
    w = World(occ, WorldConfig(n_agents=1, node_spacing=2.0, sensor_range=3.0), seed=0)
    w.reset(start_nodes=[_node_at(w, (5, 5))])
    target = _xy(w, (13.3, 16.6))
    r = w.step_to(target[None, :])
    assert np.allclose(w.agent_xy[0], target)
    ids = w.graph.node_ids
    d = np.linalg.norm(w.layout.xy[ids] - target, axis=1)
    assert int(w.agent_nodes[0]) == int(ids[np.argmin(d)])
    assert r.info["step_length"] == pytest.approx(
        np.linalg.norm(target - _xy(w, w.layout.cell_rc[_node_at(w, (5, 5))])))
    # a point inside a wall still senses (from the nearest free cell)
    r = w.step_to(np.array([[-1.0, -1.0]]))
    assert np.isfinite(r.reward) and len(w.agent_footprints[0]) > 0


def test_episode_limits():
    occ = corridor_rooms()
    w = World(occ, WorldConfig(n_agents=1, sensor_range=3.0, node_spacing=2.0, max_steps=5), seed=0)
    w.reset()
    for k in range(5):
        r = w.step([12])
    assert r.done and not r.success and r.info["truncated"] and w.step_count == 5
    with pytest.raises(ViperError):
        w.step([12])
    w = World(occ, WorldConfig(n_agents=1, sensor_range=8.0, node_spacing=2.0, max_length=5.0), seed=0)
    w.reset(start_nodes=[_node_at(w, (2, 2))])
    east2 = 14  # slot (0, +2): 4 m
    r = w.step([east2])
    assert not r.done and r.info["trajectory_length"] == pytest.approx(4.0)
    r = w.step([east2])
    assert r.done and not r.success and r.info["trajectory_length"] == pytest.approx(8.0)


def test_bad_inputs_raise_clear_errors():
    occ = open_room(20, 20)
    w = World(occ, WorldConfig(n_agents=2, node_spacing=2.0), seed=0)
    with pytest.raises(ViperError, match="reset"):
        w.step([12, 12])
    with pytest.raises(ViperError, match="distinct"):
        w.reset(start_nodes=[_node_at(w, (5, 5))] * 2)
    with pytest.raises(ViperError, match="expected 2"):
        w.reset(start_nodes=[_node_at(w, (5, 5))])
    w.reset()
    with pytest.raises(ViperError, match="expected 2"):
        w.step([12])
    with pytest.raises(ViperError, match="step_to"):
        w.step_to(np.zeros((3, 2)))
    from viper_sim.errors import ConfigError

    with pytest.raises(ConfigError, match="n_agents"):
        WorldConfig(n_agents=0)
    with pytest.raises(ConfigError, match="evader_speed"):
        WorldConfig(evader_speed=-1.0)
    with pytest.raises(ConfigError, match="failures"):
        WorldConfig(n_agents=2, failures=(AgentFailure(5, at_step=1),))


def test_agent_footprints_union_is_team_footprint():
    occ = corridor_rooms()
    cfg = WorldConfig(n_agents=2, sensor_range=5.0, node_spacing=2.0, failures=(AgentFailure(1, at_step=3),))
    w = World(occ, cfg, seed=2)
    obs = w.reset()
    rng = np.random.default_rng(2)
    for k in range(6):
        fps = w.agent_footprints
        assert len(fps) == 2 and all(f.dtype == np.int64 for f in fps)
        team = np.zeros(occ.rows * occ.cols, dtype=bool)
        for f in fps:
            team[f] = True
        team = team.reshape(occ.shape)
        # uncovered frontier = frontier outside the union; each agent sees its own cell
        assert np.array_equal(w.uncovered_frontier, w.frontier & ~team)
        for i, f in enumerate(fps):
            if not w.failed_agents[i]:
                assert w.layout.cell_flat[w.agent_nodes[i]] in set(f.tolist())
            else:
                assert len(f) == 0
        obs = w.step([int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs]).observations
    assert w.failed_agents[1]
    # belief footprints: on the ground truth they equal the real sensor's
    truth = w.belief_footprints(w.layout.cell_rc[w.agent_nodes[:1]], transparent=w.free)
    assert np.array_equal(np.sort(truth[0]), np.sort(w.agent_footprints[0]))
    # on the belief, unknown cells block: never more than on the truth
    bel = w.belief_footprints(w.layout.cell_rc[w.agent_nodes[:1]])
    assert set(bel[0].tolist()) <= set(truth[0].tolist())
    with pytest.raises(ViperError, match="outside"):
        w.belief_footprints([[-1, 0]])
