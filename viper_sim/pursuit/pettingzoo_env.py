"""PettingZoo ParallelEnv over the World: every agent acts each step (Discrete(25), masked)."""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from viper_sim.pursuit.config import WorldConfig
from viper_sim.pursuit.graph import N_SLOTS, STAY_SLOT
from viper_sim.pursuit.spaces import as_map_factory, default_max_nodes, observation_space, padded_observation
from viper_sim.pursuit.world import World


class ViperParallelEnv(ParallelEnv):
    """Agents ``agent_0 .. agent_{n-1}``; observations are padded dicts (see spaces.py) with
    an ``action_mask``. The reward is the team reward, given to every agent. On success all
    agents terminate; at ``max_steps`` / ``max_length`` all are truncated.

    maps: an OccupancyMap, a list of them, or a callable ``rng -> OccupancyMap`` (a new
    map per episode). ``privileged=True`` also puts the ground-truth observation of each
    agent in ``infos[agent]["privileged"]`` (a padded dict), for a privileged critic.
    Actions without an edge make the agent stay (``infos[agent]["invalid_action"]``).
    """

    metadata = {"name": "viper_pursuit_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, maps, config: WorldConfig | None = None, seed: int | None = None, max_nodes: int | None = None,
                 privileged: bool = False):
        self.config = config if config is not None else WorldConfig()
        self._factory = as_map_factory(maps)
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        first = self._factory(np.random.default_rng(seed))
        self._world = World(first, self.config, seed=seed)
        self._first_map = first
        self.max_nodes = (int(max_nodes) if max_nodes is not None
                          else default_max_nodes(maps, first, self.config.node_spacing))
        self.privileged = privileged
        self.possible_agents = [f"agent_{i}" for i in range(self.config.n_agents)]
        self.agents: list[str] = []
        self._obs_space = observation_space(self.max_nodes, self.config.n_agents, self.config.utility_scale)
        self._act_space = spaces.Discrete(N_SLOTS)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    @property
    def world(self) -> World:
        return self._world

    def _pack(self, observations, invalid=None):
        obs = {a: padded_observation(o, self.max_nodes) for a, o in zip(self.possible_agents, observations)}
        infos = {a: dict(self._world.metrics) for a in self.possible_agents}
        if invalid is not None:
            for a, bad in zip(self.possible_agents, invalid):
                infos[a]["invalid_action"] = bool(bad)
        if self.privileged:
            for a, o in zip(self.possible_agents, self._world.observe_privileged()):
                infos[a]["privileged"] = padded_observation(o, self.max_nodes)
        return obs, infos

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        occ = self._factory(self._rng)
        if occ is not self._world.map:
            self._world.set_map(occ)
        observations = self._world.reset(seed=int(self._rng.integers(2**63 - 1)))
        self.agents = list(self.possible_agents)
        return self._pack(observations)

    def step(self, actions):
        w = self._world
        prev = w.observe()
        acts = np.full(self.config.n_agents, STAY_SLOT, dtype=np.int64)
        invalid = np.zeros(self.config.n_agents, dtype=bool)
        for i, a in enumerate(self.possible_agents):
            if a in actions:
                k = int(actions[a])
                if 0 <= k < N_SLOTS and prev[i].action_mask[k]:
                    acts[i] = k
                else:
                    invalid[i] = True
        res = w.step(acts)
        obs, infos = self._pack(res.observations, invalid)
        live = list(self.agents)
        rewards = {a: float(res.reward) for a in live}
        terminated = {a: bool(res.success) for a in live}
        truncated = {a: bool(res.done and not res.success) for a in live}
        if res.done:
            self.agents = []
        return ({a: obs[a] for a in live}, rewards, terminated, truncated, {a: infos[a] for a in live})

    def render(self):
        return None

    def close(self):
        pass
