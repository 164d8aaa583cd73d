"""World configuration (paper defaults) and agent failures."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from viper_sim.errors import ConfigError


@dataclass(frozen=True)
class AgentFailure:
    """From the first step at which any given condition holds, ``agent`` neither moves nor senses.

    at_step: decision step index (0 = the first step after reset);
    at_cleared / at_explored: team cleared / explored rate in [0, 1].
    """

    agent: int
    at_step: int | None = None
    at_cleared: float | None = None
    at_explored: float | None = None

    def triggered(self, step: int, cleared_rate: float, explored_rate: float) -> bool:
        return (
            (self.at_step is not None and step >= self.at_step)
            or (self.at_cleared is not None and cleared_rate >= self.at_cleared)
            or (self.at_explored is not None and explored_rate >= self.at_explored)
        )


@dataclass(frozen=True)
class WorldConfig:
    """See viper_sim/pursuit/README.md for the meaning of every field."""

    n_agents: int = 4
    sensor_range: float = 20.0
    utility_range: float = 16.0
    node_spacing: float = 4.0
    evader_speed: float | None = None
    known_map: bool = False
    max_steps: int = 128
    max_length: float = 1000.0
    reward_per_cell: float = 1e-3
    reward_per_metre: float = 1.0 / 30.0
    reward_success: float = 30.0
    position_scale: float = 40.0
    utility_scale: float = 30.0
    failures: tuple = field(default_factory=tuple)
    # extensions (not in the paper)
    sense_spacing: float = 2.0  # m between en-route sensing points along a move
    frontier_block: int = 3  # frontier cells are counted one point per block x block tile
    footprint_cache: int = 4096  # ground-truth footprints remembered per map (by origin cell)

    def __post_init__(self) -> None:
        def bad(name: str, value, expected: str) -> ConfigError:
            return ConfigError(f"WorldConfig.{name} = {value!r}: expected {expected}.")

        if not isinstance(self.n_agents, int) or self.n_agents < 1:
            raise bad("n_agents", self.n_agents, "an integer >= 1")
        for name in ("sensor_range", "utility_range", "node_spacing", "max_length", "position_scale", "utility_scale", "sense_spacing"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise bad(name, v, "a positive finite number")
        if self.evader_speed is not None and not (self.evader_speed > 0 and math.isfinite(self.evader_speed)):
            raise bad("evader_speed", self.evader_speed, "None (unbounded) or a positive finite speed in m per step")
        if not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise bad("max_steps", self.max_steps, "an integer >= 1")
        if not isinstance(self.frontier_block, int) or self.frontier_block < 1:
            raise bad("frontier_block", self.frontier_block, "an integer >= 1")
        if not isinstance(self.footprint_cache, int) or self.footprint_cache < 0:
            raise bad("footprint_cache", self.footprint_cache, "an integer >= 0")
        failures = tuple(self.failures)
        for f in failures:
            if not isinstance(f, AgentFailure):
                raise bad("failures", f, "AgentFailure entries")
            if not 0 <= f.agent < self.n_agents:
                raise bad("failures", f, f"an agent index in 0..{self.n_agents - 1}")
        object.__setattr__(self, "failures", failures)
