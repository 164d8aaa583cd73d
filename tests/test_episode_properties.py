"""The believed world against the true one, on random maps and random decisions (Hypothesis).

The episode runner steps the planner's world on the believed arrival positions and a truth world on
the true ones (episode/runner.py). When the positions are exact (noise off: believed = true, wherever
the drone ended up near its node), the two worlds must be the same world after every step: the same
cleared cells, belief, frontier, agents and metrics, and so no cell believed cleared that truly is not.
And flying exactly to the chosen nodes must give the same world as teleporting there
(``World.step``), which training and evaluation use.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_world_properties import random_map

from viper_sim.episode.runner import Arrival, EpisodeRunner, IdealMover, truth_config
from viper_sim.errors import ViperError
from viper_sim.pursuit import World, WorldConfig


class ExactMover:
    """Flies to each target and lands within ``jitter`` m of it (inside a free cell); reports that point as
    both the true and the believed position, as a noise-free estimator would."""

    name = "exact"
    teleports = False

    def __init__(self, occ, jitter: float, seed: int) -> None:
        self.occ, self.jitter, self.rng = occ, jitter, np.random.default_rng(seed)
        self.timings: dict[str, float] = {}
        self.here = None

    def start(self, start_xy):
        self.here = np.asarray(start_xy, float).copy()
        return Arrival(self.here.copy(), self.here.copy())

    def move(self, targets_xy, hold):
        xy = np.asarray(targets_xy, float).copy()
        off = self.rng.uniform(-self.jitter, self.jitter, size=xy.shape)
        moved = xy + off
        ok = self.occ.is_free_world(moved)
        xy[ok] = moved[ok]
        xy[hold] = self.here[hold]
        self.here = xy
        return Arrival(xy.copy(), xy.copy(), flight_s=1.0)

    def close(self):
        pass


def random_decider(seed: int):
    rng = np.random.default_rng(seed)
    return lambda obs: [int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs]


def same_world(a: World, b: World) -> None:
    assert np.array_equal(a.cleared, b.cleared)
    assert np.array_equal(a.belief, b.belief)
    assert np.array_equal(a.frontier, b.frontier)
    assert np.array_equal(a.uncovered_frontier, b.uncovered_frontier)
    assert np.array_equal(a.agent_nodes, b.agent_nodes)
    assert np.allclose(a.agent_xy, b.agent_xy)
    for key in ("cleared_rate", "explored_rate", "trajectory_length"):
        assert a.metrics[key] == b.metrics[key], key


world_cases = st.fixed_dictionaries({
    "seed": st.integers(0, 10_000),
    "rows": st.integers(18, 30),
    "cols": st.integers(18, 30),
    "n_agents": st.integers(1, 3),
    "speed": st.sampled_from([None, 0.8, 2.0]),
    "known": st.booleans(),
    "sensor_range": st.sampled_from([2.5, 4.0, 6.0]),
})


def make_world(case, max_steps: int = 10) -> tuple:
    occ = random_map(case["seed"], case["rows"], case["cols"])
    cfg = WorldConfig(n_agents=case["n_agents"], sensor_range=case["sensor_range"], node_spacing=1.2,
                      evader_speed=case["speed"], known_map=case["known"], max_steps=max_steps)
    return occ, cfg


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=world_cases, jitter=st.sampled_from([0.0, 0.15, 0.35]))
def test_with_exact_positions_the_believed_world_is_the_true_world(case, jitter):
    occ, cfg = make_world(case)
    world, truth = World(occ, cfg, seed=case["seed"]), World(occ, truth_config(cfg), seed=case["seed"])
    runner = EpisodeRunner(world, random_decider(case["seed"]), ExactMover(occ, jitter, case["seed"]), truth)
    try:
        runner.reset()
    except ViperError as e:  # tiny components can hold fewer nodes than agents
        assert "fewer than" in str(e)
        return
    same_world(world, truth)
    while not runner.done:
        out = runner.step()
        assert out.false_clear_cells == 0
        assert not out.false_clear_mask.any()
        same_world(world, truth)
        assert out.true_metrics["cleared_rate"] == out.result.info["cleared_rate"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=world_cases)
def test_flying_exactly_to_the_nodes_gives_the_world_teleporting_gives(case):
    occ, cfg = make_world(case)
    flown, teleported = World(occ, cfg, seed=case["seed"]), World(occ, cfg, seed=case["seed"])
    fly = EpisodeRunner(flown, random_decider(case["seed"]), ExactMover(occ, 0.0, 0))
    jump = EpisodeRunner(teleported, random_decider(case["seed"]), IdealMover())
    try:
        fly.reset()
    except ViperError as e:
        assert "fewer than" in str(e)
        return
    jump.reset()
    same_world(flown, teleported)
    while not (fly.done or jump.done):
        a, b = fly.step(), jump.step()
        assert np.array_equal(a.actions, b.actions)
        same_world(flown, teleported)
        assert a.result.reward == b.result.reward
    assert fly.done and jump.done and fly.end == jump.end
