"""The policies shipped in policies/: small, loadable by the planner registry, and they play."""

from pathlib import Path

import pytest
import torch

from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.planners.registry import make_planner
from viper_sim.pursuit import World, WorldConfig

SHIPPED = sorted((Path(__file__).resolve().parents[1] / "policies").glob("*/policy.pt"))


def test_the_documented_policies_are_shipped():
    # README and policies/README.md name cpu_small and cpu_team; without them the test below would have no case.
    assert {"cpu_small", "cpu_team"} <= {p.parent.name for p in SHIPPED}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.parent.name)
def test_shipped_policy_is_small_has_a_card_and_plays_any_team_size(path):
    assert path.stat().st_size < 20 * 2**20
    assert (path.parent / "README.md").is_file()
    n_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        planner = make_planner(f"policy:{path.parent}")
        assert planner.meta["episodes"] > 0
        for n_agents in (2, 5):
            world = World(generate_dungeon(7, tiles=10), WorldConfig(n_agents=n_agents, max_steps=6), seed=0)
            obs = world.reset(seed=0)
            planner.reset(0)
            while not world.done:
                actions = planner.plan(obs)
                assert actions.shape == (n_agents,)
                assert all(o.action_mask[a] for o, a in zip(obs, actions))
                obs = world.step(actions).observations
            # The start view already clears 0.36 (n=2) / 0.48 (n=5) of this map, so "cleared > 0" holds for
            # a policy that never moves; random play reaches 0.43-0.98 in these 6 steps without success
            # (seeds 0-3, measured), the shipped policies clear the map.
            assert world.success and world.metrics["trajectory_length"] > 0
    finally:
        torch.set_num_threads(n_threads)
