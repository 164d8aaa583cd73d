"""Planners: the interface, the registry, and the Durham / greedy / random baselines."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.maps import OccupancyMap
from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.planners import BeliefView, make_planner
from viper_sim.planners.durham import DurhamPlanner, greedy_views
from viper_sim.planners.graph_paths import GraphPaths
from viper_sim.pursuit import BELIEF_FREE, AgentFailure, World, WorldConfig, scenarios
from viper_sim.pursuit.clearing import frontier_mask
from viper_sim.pursuit.graph import STAY_SLOT


def corridor(length_cells: int = 200, width_cells: int = 10) -> OccupancyMap:
    free = np.zeros((width_cells + 2, length_cells), dtype=bool)
    free[1:-1, 1:-1] = True
    return OccupancyMap.from_free(free, cell_size=0.4, start=(width_cells // 2 + 1, 4), name="corridor")


def play(occ, n, spec="durham", known=False, seed=0, max_steps=128, failures=(), check=None):
    """Run an episode; returns (world, per-step recontaminated cells). check(world_before_state, world) per step."""
    w = World(occ, WorldConfig(n_agents=n, known_map=known, max_steps=max_steps, failures=failures), seed=seed)
    obs = w.reset(seed=seed)
    p = make_planner(spec)
    p.reset(seed)
    view = BeliefView(w)
    lost = []
    actions_log = []
    while not w.done:
        a = p.plan(obs, view)
        assert a.shape == (n,) and a.dtype == np.int64
        for i, ob in enumerate(obs):
            assert ob.action_mask[a[i]], f"agent {i} chose slot {a[i]} without an edge"
        before = {"cleared": w.cleared.copy(), "frontier": w.frontier.copy(), "uncovered": w.uncovered_frontier.copy(),
                  "belief": w.belief.copy()}
        obs = w.step(a).observations
        actions_log.append(a.tolist())
        lost.append(int(w.metrics["recontaminated"]))
        if check is not None:
            check(before, w)
    return w, lost, actions_log


def test_registry_builds_each_baseline_and_rejects_bad_specs():
    assert make_planner("durham").name == "durham"
    assert make_planner("greedy").name == "greedy"
    assert make_planner("random").name == "random"
    with pytest.raises(ConfigError, match="unknown planner"):
        make_planner("astar")
    with pytest.raises(ConfigError, match="checkpoint path"):
        make_planner("policy:")
    with pytest.raises(ConfigError, match="checkpoint path"):
        make_planner("policy")
    with pytest.raises(ConfigError, match="'policy-sampled:' needs a checkpoint path"):
        make_planner("policy-sampled:")
    shipped = Path(__file__).resolve().parents[1] / "policies" / "cpu_small"
    argmax, sampled = make_planner(f"policy:{shipped}"), make_planner(f"policy-sampled:{shipped}")
    assert not argmax.sample and sampled.sample and sampled.path == argmax.path
    with pytest.raises(ConfigError, match="'durham' takes no argument"):
        make_planner("durham:3")
    from viper_sim.planners import PLANNERS

    assert {"durham", "greedy", "random", "search", "policy"} <= set(PLANNERS)


def test_durham_needs_the_belief_view():
    occ = corridor()
    w = World(occ, WorldConfig(n_agents=1), seed=0)
    obs = w.reset(seed=0)
    with pytest.raises(ConfigError, match="belief view"):
        make_planner("durham").plan(obs)


def test_belief_view_is_read_only_and_hides_the_truth():
    w = World(corridor(), WorldConfig(n_agents=1), seed=0)
    w.reset(seed=0)
    v = BeliefView(w)
    with pytest.raises(ValueError):
        v.belief[0, 0] = 1
    with pytest.raises(ValueError):
        v.cleared[0, 0] = True
    assert not hasattr(v, "map") and not np.any(v.grid.cells)  # the grid is a conversion helper, not the map


@pytest.mark.parametrize("known", [False, True])
def test_durham_clears_a_corridor_alone_without_recontamination(known):
    w, lost, _ = play(corridor(), 1, known=known)
    assert w.success
    assert sum(lost) == 0
    # 80 m corridor, 20 m sensor: it has to walk to within 20 m of the far end (about 56 m)
    assert 40.0 < w.metrics["trajectory_length"] < 80.0


def test_durham_needs_two_agents_around_a_pillar():
    """Paper Fig. 9a: one agent cannot clear a room around a pillar without recontamination; two can."""
    room = scenarios.pillar_room(size=80, pillar=30)
    one, _, _ = play(room, 1, max_steps=40)
    two, lost_two, _ = play(room, 2)
    assert not one.success
    assert two.success and sum(lost_two) == 0


def test_durham_never_exposes_a_covered_frontier_in_a_known_map():
    """Known map: every frontier cell in view before a step is still cleared after it. (Cells seen
    only in passing are cleared but unguarded, so the world may recontaminate them a step later:
    that needs an uncovered frontier before the step, never a covered one.)"""
    steps = []

    def check(before, w):
        assert not (before["frontier"] & ~before["uncovered"] & ~w.cleared).any()
        steps.append((bool(before["uncovered"].any()), int(w.metrics["recontaminated"])))

    w, lost, _ = play(generate_dungeon(3), 4, known=True, max_steps=60, check=check)
    # Durham reaches 0.61 here; random play 0.12-0.19 (seeds 0-3, measured): above what random play meets
    assert w.metrics["cleared_rate"] > 0.5
    assert all(had_uncovered for had_uncovered, rec in steps if rec > 0)


def test_durham_never_exposes_frontier_next_to_known_contamination():
    """Its own rule: a frontier cell next to free space known to be contaminated, in view before a
    step, is still cleared after it (unknown map: only the unknown beyond may recontaminate)."""
    def check(before, w):
        known_front = frontier_mask(before["cleared"], before["belief"] == BELIEF_FREE) & ~before["uncovered"]
        assert not (known_front & ~w.cleared).any()

    w, _, _ = play(generate_dungeon(5), 4, max_steps=60, check=check)
    # Durham clears this map within the 60 steps; random play reaches 0.20-0.39 (seeds 0-3, measured)
    assert w.success


def test_durham_is_deterministic_given_a_seed():
    occ = generate_dungeon(7)
    a, _, log_a = play(occ, 3, seed=11, max_steps=30)
    b, _, log_b = play(occ, 3, seed=11, max_steps=30)
    assert log_a == log_b
    assert a.metrics["trajectory_length"] == b.metrics["trajectory_length"]
    assert a.metrics["cleared_rate"] == b.metrics["cleared_rate"]


def test_failed_agents_are_left_in_place():
    occ = generate_dungeon(2)
    for spec in ("durham", "greedy", "random"):
        lengths = []
        w, _, log = play(occ, 3, spec=spec, max_steps=12, failures=(AgentFailure(1, at_step=2),),
                         check=lambda before, w: lengths.append(w.metrics["agent_lengths"].copy()))
        assert all(step[1] == STAY_SLOT for step in log[3:]), spec  # from the step after it failed
        assert all(l_[1] == lengths[1][1] for l_ in lengths[2:]), spec  # it never moved again
        assert max(l_[0] for l_ in lengths) > 0 or max(l_[2] for l_ in lengths) > 0, spec  # the others did


def test_greedy_and_random_play_valid_moves_and_random_follows_its_seed():
    occ = generate_dungeon(4)
    g, _, _ = play(occ, 4, spec="greedy", max_steps=40)
    # greedy reaches 0.50 in 40 steps; random play 0.17-0.33 (seeds 0-5, measured)
    assert g.metrics["cleared_rate"] > 0.45
    _, _, r1 = play(occ, 4, spec="random", seed=1, max_steps=15)
    _, _, r2 = play(occ, 4, spec="random", seed=1, max_steps=15)
    _, _, r3 = play(occ, 4, spec="random", seed=2, max_steps=15)
    assert r1 == r2 and r1 != r3


def test_greedy_views_is_max_coverage_greedy():
    sets = [np.array([0, 1, 2, 3]), np.array([2, 3, 4]), np.array([4, 5]), np.array([0, 1])]
    picked = greedy_views(np.arange(4), sets, 10, max_views=4)
    # 4 cells first; then {4, 5} adds 2 (set 1 adds only 1); then set 1 adds nothing new beyond... stops at zero gain
    assert picked == [0, 2]
    assert greedy_views(np.arange(4), sets, 10, max_views=1) == [0]


def test_graph_paths_next_hop_follows_the_shortest_path():
    # a path graph 0 - 1 - 2 - 3 along x, 4 m apart; slot 13 = east, 11 = west, 12 = self
    xy = np.array([[0, 0], [4, 0], [8, 0], [12, 0]], dtype=float)
    nb = -np.ones((4, 25), dtype=np.int64)
    for i in range(4):
        nb[i, 12] = i
        if i + 1 < 4:
            nb[i, 13] = i + 1
            nb[i + 1, 11] = i
    gp = GraphPaths(xy, nb, [0])
    assert gp.dist[0, 3] == pytest.approx(12.0)
    assert gp.next_hop(0, 3) == 1
    assert gp.hops_toward(0, 3) == [1]
    assert gp.hops_toward(3, 3) == []


def test_durham_info_reports_its_roles():
    occ = generate_dungeon(1)
    w = World(occ, WorldConfig(n_agents=4), seed=0)
    obs = w.reset(seed=0)
    p = DurhamPlanner()
    p.plan(obs, BeliefView(w))
    info = p.last_info
    assert set(info) >= {"views", "guards", "pinned", "held", "refusals"}
    assert len(info["views"]) >= 1 and all(v in info["views"] for v in info["guards"].values())


def test_footprint_memory_matches_fresh_footprints_as_the_belief_grows():
    from viper_sim.planners.belief_sight import BeliefSight, sight_for

    occ = generate_dungeon(6)
    w = World(occ, WorldConfig(n_agents=3), seed=2)
    obs = w.reset(seed=2)
    p = make_planner("greedy")
    p.reset(2)
    view = BeliefView(w)
    kept = BeliefSight()
    rng = np.random.default_rng(0)
    for _ in range(6):
        sight_for(view, kept)
        cells = view.node_cells(obs[0].node_ids)[rng.choice(obs[0].n_nodes, size=8, replace=False)]
        kept.certain(cells), kept.optimistic(cells)  # fill the memory
        obs = w.step(p.plan(obs, view)).observations
        sight_for(view, kept)
        fresh = sight_for(view)
        for kind in ("certain", "optimistic"):
            for a, b in zip(kept.footprints(kind, cells), fresh.footprints(kind, cells)):
                assert np.array_equal(np.sort(a), np.sort(b))
