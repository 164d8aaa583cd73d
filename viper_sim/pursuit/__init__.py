"""The 2D pursuit-evasion world (the contract every higher layer codes against: README.md)."""

from viper_sim.pursuit.config import AgentFailure, WorldConfig
from viper_sim.pursuit.graph import N_SLOTS, SLOT_OFFSETS, STAY_SLOT, NodeLayout, ViewpointGraph
from viper_sim.pursuit.observation import FEATURE_NAMES, N_FEATURES, Observation
from viper_sim.pursuit.world import BELIEF_FREE, BELIEF_OCCUPIED, UNKNOWN, StepResult, World

__all__ = [
    "AgentFailure",
    "BELIEF_FREE",
    "BELIEF_OCCUPIED",
    "FEATURE_NAMES",
    "N_FEATURES",
    "N_SLOTS",
    "NodeLayout",
    "Observation",
    "STAY_SLOT",
    "SLOT_OFFSETS",
    "StepResult",
    "UNKNOWN",
    "ViewpointGraph",
    "World",
    "WorldConfig",
]
