"""Random planner: every working agent takes a uniformly random valid action (stay included)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from viper_sim.planners.base import BeliefView, Planner
from viper_sim.pursuit.graph import STAY_SLOT


class RandomPlanner(Planner):
    name = "random"
    needs_belief = False

    def __init__(self, seed: int | None = None) -> None:
        self.reset(seed)

    def plan(self, observations: Sequence, belief: BeliefView | None = None) -> np.ndarray:
        failed = belief.failed_agents if belief is not None else frozenset()
        out = np.full(len(observations), STAY_SLOT, dtype=np.int64)
        for i, ob in enumerate(observations):
            if i in failed:
                continue
            valid = np.flatnonzero(np.asarray(ob.action_mask, dtype=bool))
            if len(valid):
                out[i] = int(self.rng.choice(valid))
        return out
