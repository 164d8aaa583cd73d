"""The privileged lookahead expert: its simulated clearing matches the world's, and it clears maps."""

import numpy as np
import pytest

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


def test_slot_scores_rate_every_move_with_the_others_held_and_keep_the_same_choice():
    world = World(generate_dungeon(11, tiles=10), WorldConfig(n_agents=3), seed=2)
    obs = world.reset(seed=2)
    plain, scored = LookaheadExpert(world), LookaheadExpert(world)
    for step in range(6):
        plain.reset(step)
        scored.reset(step)
        cleared_before = world.cleared.copy()
        slots = plain.plan(obs)
        slots2, table = scored.plan_with_scores(obs)
        np.testing.assert_array_equal(world.cleared, cleared_before)  # scoring is read-only too
        np.testing.assert_array_equal(slots, slots2)  # asking for scores does not change the label
        assert table.shape == (3, 25)
        chosen = [o.node_ids[o.neighbors[o.current, k]] for o, k in zip(obs, slots)]
        for i, o in enumerate(obs):
            valid = o.neighbors[o.current] >= 0
            assert np.all(np.isneginf(table[i][~valid]))
            # the chosen joint move's own score sits in every agent's row at its chosen slot
            assert table[i, slots[i]] == table[0, slots[0]]
            for k in np.flatnonzero(valid)[:4]:
                t = np.array(chosen)
                t[i] = o.node_ids[o.neighbors[o.current, k]]
                if len(np.unique(t)) < 3:
                    assert np.isneginf(table[i, k])  # two agents on one node is not a move
                    continue
                newly, lost, longest = scored.simulate(t)
                d = scored._distance_to_contamination()[t]
                pull = -scored.pull * float(np.mean(d[np.isfinite(d)])) if np.isfinite(d).any() else 0.0
                by_hand = scored.per_cell * (newly - lost) - scored.per_metre * longest + pull
                assert table[i, k] == pytest.approx(by_hand, abs=1e-9)
        obs = world.step(slots).observations
        if world.done:
            break
