"""Single-agent Gymnasium env over the World: agent 0 learns, teammates (if any) follow a callable."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from viper_sim.errors import ConfigError
from viper_sim.pursuit.config import WorldConfig
from viper_sim.pursuit.graph import N_SLOTS, STAY_SLOT
from viper_sim.pursuit.observation import Observation
from viper_sim.pursuit.spaces import as_map_factory, default_max_nodes, observation_space, padded_observation
from viper_sim.pursuit.world import World


class ViperGymEnv(gym.Env):
    """Discrete(25) actions for agent 0; observation = agent 0's padded dict (spaces.py).

    maps: an OccupancyMap, a list of them, or a callable ``rng -> OccupancyMap``.
    config: defaults to ``WorldConfig(n_agents=1)``; with more agents, ``teammates``
    (callable ``Observation -> slot``) drives agents 1..n-1. An action without an edge
    makes agent 0 stay (``info["invalid_action"]``), so unmasked samplers work.
    ``terminated`` on success, ``truncated`` at ``max_steps`` / ``max_length``.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        maps,
        config: WorldConfig | None = None,
        seed: int | None = None,
        max_nodes: int | None = None,
        teammates: Callable[[Observation], int] | None = None,
    ):
        super().__init__()
        self.config = config if config is not None else WorldConfig(n_agents=1)
        if self.config.n_agents > 1 and teammates is None:
            raise ConfigError(f"ViperGymEnv: n_agents = {self.config.n_agents} needs a teammates callable "
                              "(Observation -> slot) for agents 1..n-1.")
        self._teammates = teammates
        self._factory = as_map_factory(maps)
        self._rng = np.random.default_rng(seed)
        first = self._factory(np.random.default_rng(seed))
        self._world = World(first, self.config, seed=seed)
        self.max_nodes = (int(max_nodes) if max_nodes is not None
                          else default_max_nodes(maps, first, self.config.node_spacing))
        self.observation_space = observation_space(self.max_nodes, self.config.n_agents, self.config.utility_scale)
        self.action_space = spaces.Discrete(N_SLOTS)

    @property
    def world(self) -> World:
        return self._world

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        occ = self._factory(self._rng)
        if occ is not self._world.map:
            self._world.set_map(occ)
        obs = self._world.reset(seed=int(self._rng.integers(2**63 - 1)))
        return padded_observation(obs[0], self.max_nodes), dict(self._world.metrics)

    def step(self, action):
        w = self._world
        prev = w.observe()
        k = int(action)
        invalid = not (0 <= k < N_SLOTS and prev[0].action_mask[k])
        acts = [STAY_SLOT if invalid else k]
        for o in prev[1:]:
            acts.append(int(self._teammates(o)))
        res = w.step(acts)
        info = dict(res.info)
        info["invalid_action"] = invalid
        return (
            padded_observation(res.observations[0], self.max_nodes),
            float(res.reward),
            bool(res.success),
            bool(res.done and not res.success),
            info,
        )

    def render(self):
        return None
