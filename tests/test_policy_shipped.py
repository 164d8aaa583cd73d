"""The policies shipped in policies/: small, loadable by the planner registry, and they play."""

from pathlib import Path

import pytest
import torch

from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.planners.base import make_planner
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
            assert world.metrics["cleared_rate"] > 0
    finally:
        torch.set_num_threads(n_threads)
