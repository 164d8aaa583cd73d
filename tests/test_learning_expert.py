"""The privileged lookahead expert: its simulated clearing matches the world's, and it clears maps."""

import numpy as np

from viper_sim.learning.expert import LookaheadExpert
from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.pursuit import World, WorldConfig


def test_simulated_clearing_matches_world_step_and_world_is_untouched():
    world = World(generate_dungeon(11, tiles=10), WorldConfig(n_agents=3), seed=2)
    obs = world.reset(seed=2)
    expert = LookaheadExpert(world)
    expert.reset(0)
    rng = np.random.default_rng(0)
    for step in range(8):
        # alternate expert moves and random ones, so losses (recontamination) get checked too
        if step % 2:
            slots = np.array([rng.choice(np.flatnonzero(o.action_mask)) for o in obs])
        else:
            slots = expert.plan(obs)
        targets = np.array([o.node_ids[o.neighbors[o.current, k]] for o, k in zip(obs, slots)])
        if len(np.unique(targets)) < len(targets):
            continue  # the world would re-route one agent; the expert never proposes that
        cleared_before = world.cleared.copy()
        newly, lost, longest = expert.simulate(targets)
        np.testing.assert_array_equal(world.cleared, cleared_before)  # simulation is read-only
        res = world.step(slots)
        assert (newly, lost) == (res.info["newly_cleared"], res.info["recontaminated"])
        assert abs(longest - res.info["step_length"]) < 1e-9
        obs = res.observations
        if res.done:
            break


def test_expert_clears_a_small_map():
    world = World(generate_dungeon(5, tiles=10), WorldConfig(n_agents=3), seed=1)
    obs = world.reset(seed=1)
    expert = LookaheadExpert(world)
    expert.reset(1)
    while not world.done:
        obs = world.step(expert.plan(obs)).observations
    assert world.success, world.metrics
