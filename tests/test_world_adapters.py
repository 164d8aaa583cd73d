"""The PettingZoo and Gymnasium adapters pass their libraries' API checks."""

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.pursuit import WorldConfig
from viper_sim.pursuit.gym_env import ViperGymEnv
from viper_sim.pursuit.pettingzoo_env import ViperParallelEnv
from viper_sim.pursuit.scenarios import corridor_rooms, pillar_room


def test_pettingzoo_parallel_api():
    from pettingzoo.test import parallel_api_test

    env = ViperParallelEnv([corridor_rooms(), pillar_room()],
                           WorldConfig(n_agents=3, sensor_range=4.0, node_spacing=2.0, max_steps=30), seed=0)
    parallel_api_test(env, num_cycles=40)


def test_pettingzoo_episode_and_privileged_info():
    env = ViperParallelEnv(corridor_rooms(), WorldConfig(n_agents=2, sensor_range=4.0, node_spacing=2.0, max_steps=6),
                           seed=1, privileged=True)
    obs, infos = env.reset(seed=3)
    space = env.observation_space("agent_0")
    assert all(space.contains(o) for o in obs.values())
    assert space.contains(infos["agent_0"]["privileged"])
    assert infos["agent_0"]["privileged"]["node_mask"].sum() >= obs["agent_0"]["node_mask"].sum()
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        acts = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        steps += 1
        assert len(set(rew.values())) == 1  # shared team reward
    assert steps == 6 and all(trunc.values()) and not any(term.values())
    # an invalid action is reported and turns into "stay"
    obs, _ = env.reset(seed=3)
    bad = int(np.flatnonzero(obs["agent_0"]["action_mask"] == 0)[0])
    node = env.world.agent_nodes[0]
    _, _, _, _, infos = env.step({"agent_0": bad, "agent_1": 12})
    assert infos["agent_0"]["invalid_action"] and env.world.agent_nodes[0] == node


def test_gymnasium_check_env_single_agent():
    from gymnasium.utils.env_checker import check_env

    env = ViperGymEnv(corridor_rooms(), WorldConfig(n_agents=1, sensor_range=4.0, node_spacing=2.0, max_steps=20),
                      seed=0)
    check_env(env, skip_render_check=True)


def test_gymnasium_with_teammates_and_seeded_replay():
    cfg = WorldConfig(n_agents=2, sensor_range=4.0, node_spacing=2.0, max_steps=15)
    with pytest.raises(ConfigError, match="teammates"):
        ViperGymEnv(corridor_rooms(), cfg)

    def stay(o):
        return 12

    runs = []
    for _ in range(2):
        env = ViperGymEnv(corridor_rooms(), cfg, seed=5, teammates=stay)
        obs, _ = env.reset(seed=11)
        env.action_space.seed(2)
        total, done = 0.0, False
        trace = [obs["features"].copy()]
        mate_node = int(env.world.agent_nodes[1])
        while not done:
            a = env.action_space.sample(mask=obs["action_mask"])
            obs, r, term, trunc, info = env.step(a)
            total += r
            done = term or trunc
            trace.append(obs["features"].copy())
            assert int(env.world.agent_nodes[1]) == mate_node  # the teammate callable (always 'stay') drives agent 1
        runs.append((total, trace))
        assert env.observation_space.contains(obs)
    assert runs[0][0] == runs[1][0]
    assert all(np.array_equal(a, b) for a, b in zip(runs[0][1], runs[1][1]))
