"""World configuration (paper defaults) and agent failures."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from viper_sim.errors import ConfigError
from viper_sim.typed_config import Checked, bounds, from_dict


@dataclass(frozen=True)
class AgentFailure(Checked):
    """From the first step at which any given condition holds, ``agent`` neither moves nor senses.

    at_step: decision step index (0 = the first step after reset);
    at_cleared / at_explored: team cleared / explored rate in [0, 1].
    """

    WHAT = "agent failure"

    agent: int = field(metadata=bounds(0, 63))
    at_step: int | None = field(default=None, metadata=bounds(0, 100_000))
    at_cleared: float | None = field(default=None, metadata=bounds(0, 1))
    at_explored: float | None = field(default=None, metadata=bounds(0, 1))

    def triggered(self, step: int, cleared_rate: float, explored_rate: float) -> bool:
        return (
            (self.at_step is not None and step >= self.at_step)
            or (self.at_cleared is not None and cleared_rate >= self.at_cleared)
            or (self.at_explored is not None and explored_rate >= self.at_explored)
        )


@dataclass(frozen=True)
class WorldConfig:
    """See viper_sim/pursuit/README.md for the meaning of every field.

    Not a :class:`~viper_sim.typed_config.Checked` config: the bounds below are for values read from files,
    and code builds worlds past them on purpose (``episode.runner.truth_config``: no step or length limit).
    """

    n_agents: int = field(default=4, metadata=bounds(1, 64))
    sensor_range: float = field(default=20.0, metadata=bounds(0, 1000, lo_open=True))
    utility_range: float = field(default=16.0, metadata=bounds(0, 1000, lo_open=True))
    node_spacing: float = field(default=4.0, metadata=bounds(0, 100, lo_open=True))
    evader_speed: float | None = field(default=None, metadata=bounds(0, 1e6, lo_open=True))  # None: unbounded
    known_map: bool = False
    max_steps: int = field(default=128, metadata=bounds(1, 100_000))
    max_length: float = field(default=1000.0, metadata=bounds(0, 1e7, lo_open=True))
    reward_per_cell: float = field(default=1e-3, metadata=bounds(-1e6, 1e6))
    reward_per_metre: float = field(default=1.0 / 30.0, metadata=bounds(-1e6, 1e6))
    reward_success: float = field(default=30.0, metadata=bounds(-1e6, 1e6))
    position_scale: float = field(default=40.0, metadata=bounds(0, 1e6, lo_open=True))
    utility_scale: float = field(default=30.0, metadata=bounds(0, 1e6, lo_open=True))
    failures: tuple[AgentFailure, ...] = field(default_factory=tuple)
    # extensions (not in the paper)
    # sense_spacing: m between en-route sensing points
    sense_spacing: float = field(default=2.0, metadata=bounds(0, 100, lo_open=True))
    frontier_block: int = field(default=3, metadata=bounds(1, 64))  # frontier cells: one point per block x block tile
    footprint_cache: int = field(default=4096, metadata=bounds(0, 1_000_000))  # ground-truth footprints kept per map

    @classmethod
    def from_dict(cls, mapping: dict | None, where: str = "world") -> "WorldConfig":
        """Through :func:`viper_sim.typed_config.from_dict`: every problem names ``where.field``."""
        return from_dict(cls, mapping, where)

    def __post_init__(self) -> None:
        def bad(name: str, value, expected: str) -> ConfigError:
            return ConfigError(f"WorldConfig.{name} = {value!r}: expected {expected}.")

        if not isinstance(self.n_agents, int) or self.n_agents < 1:
            raise bad("n_agents", self.n_agents, "an integer >= 1")
        for name in ("sensor_range", "utility_range", "node_spacing", "max_length", "position_scale", "utility_scale",
                     "sense_spacing"):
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


LARGE_MAP_EXTENT = 100.0  # m: maps wider or taller than this get the 3000 m length limit
DEFAULT_MAX_LENGTH = 1000.0
LARGE_MAX_LENGTH = 3000.0


def default_max_length(occ) -> float:
    """The failure limit on team trajectory length for a map (an ``OccupancyMap``): 1000 m for maps up to
    100 m x 100 m, 3000 m for larger ones (as in the paper); evaluation and missions both use it."""
    w, h = occ.size_m
    return LARGE_MAX_LENGTH if max(w, h) > LARGE_MAP_EXTENT + 1e-6 else DEFAULT_MAX_LENGTH
