"""The policy planner's loop breaker: at an observation it has already decided on, one agent's
move changes to the likeliest alternative not tried there; first visits and failed agents are left
alone. The commonest loop, a team staying put, is the test case."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.planners.policy_net import MASKED_LOGIT, PolicyNetConfig, gather_nodes
from viper_sim.planners.policy_planner import PolicyPlanner
from viper_sim.pursuit import World, WorldConfig
from viper_sim.pursuit.config import AgentFailure
from viper_sim.pursuit.graph import STAY_SLOT


class StayingNet(nn.Module):
    """Always prefers staying (logit 5); among the moves, higher slots a little more (0.01 per slot)."""

    cfg = PolicyNetConfig(embed_dim=8, n_layers=0, n_heads=1, ff_dim=8)

    def forward(self, features, neighbors, node_mask, current, form=None, graph_of=None):
        slots = gather_nodes(neighbors, current.view(-1, 1)).squeeze(1)
        logits = 0.01 * torch.arange(25, dtype=torch.float32).expand(len(current), 25).clone()
        logits[:, STAY_SLOT] = 5.0
        return logits.masked_fill(slots < 0, MASKED_LOGIT)


def team_of_three(planner: PolicyPlanner, failures=()) -> tuple[World, list]:
    """A fresh world on a small generated map, its first observations, and the planner reset."""
    world = World(generate_dungeon(3, tiles=10), WorldConfig(n_agents=3, max_steps=50, failures=tuple(failures)),
                  seed=1)
    planner.reset(0)
    return world, world.reset(seed=1)


def play(planner: PolicyPlanner, steps: int, failures=()) -> tuple[list[np.ndarray], World]:
    world, obs = team_of_three(planner, failures)
    decisions = []
    for _ in range(steps):
        slots = planner.plan(obs)
        decisions.append(slots)
        obs = world.step(slots).observations
    return decisions, world


def test_without_the_breaker_the_staying_team_never_moves():
    decisions, world = play(PolicyPlanner(policy=StayingNet(), break_loops=False), 6)
    assert all((d == STAY_SLOT).all() for d in decisions)
    assert world.metrics["trajectory_length"] == 0.0


def test_the_second_all_stay_on_an_unchanged_world_moves_the_agent_with_the_likeliest_move():
    planner = PolicyPlanner(policy=StayingNet())
    world, obs = team_of_three(planner)
    first = planner.plan(obs)
    assert (first == STAY_SLOT).all()  # waiting once is allowed
    obs = world.step(first).observations
    probs = planner.action_probabilities(obs)
    second = planner.plan(obs)
    moved = np.flatnonzero(second != STAY_SLOT)
    assert len(moved) == 1 and planner.loops_broken == 1
    movable = probs.copy()
    movable[:, STAY_SLOT] = 0.0
    agent = int(moved[0])
    assert movable[agent].max() == movable.max()  # the likeliest move of the whole team
    assert second[agent] == int(np.argmax(movable[agent])) and obs[agent].action_mask[second[agent]]
    # and it keeps the team going: over a longer run it travels and clears something
    decisions, world = play(PolicyPlanner(policy=StayingNet()), 12)
    assert world.metrics["trajectory_length"] > 0.0 and world.metrics["cleared_rate"] > 0.0
    assert sum(int((d != STAY_SLOT).any()) for d in decisions) >= 3


def test_a_failed_agent_is_never_the_one_moved():
    planner = PolicyPlanner(policy=StayingNet())
    decisions, _ = play(planner, 10, failures=[AgentFailure(agent=0, at_step=0), AgentFailure(agent=2, at_step=0)])
    assert planner.loops_broken >= 3
    assert all(d[0] == STAY_SLOT and d[2] == STAY_SLOT for d in decisions)
    assert any(d[1] != STAY_SLOT for d in decisions)


def test_as_a_teacher_the_policy_scores_its_moves_by_log_probability():
    planner = PolicyPlanner(policy=StayingNet())
    world, obs = team_of_three(planner)
    probs = planner.action_probabilities(obs)
    slots, scores = planner.plan_with_scores(obs)
    assert (slots == STAY_SLOT).all()
    valid = probs > 0
    assert np.all(np.isneginf(scores[~valid]))
    np.testing.assert_allclose(np.exp(scores[valid]), probs[valid], rtol=1e-6)


def test_each_revisit_of_an_observation_tries_the_next_likeliest_alternative():
    planner = PolicyPlanner(policy=StayingNet())
    world, obs = team_of_three(planner)
    probs = planner.action_probabilities(obs)
    ranked = sorted(((-probs[i, k], i, k) for i in range(3) for k in np.flatnonzero(obs[i].action_mask)
                     if k != STAY_SLOT))
    assert (planner.plan(obs) == STAY_SLOT).all()  # first visit: the policy's own choice
    for _, agent, slot in ranked[:4]:  # the same observation again and again (the world not stepped)
        d = planner.plan(obs)
        assert np.flatnonzero(d != STAY_SLOT).tolist() == [agent] and d[agent] == slot
    planner.reset(0)  # a new episode forgets what was tried
    assert (planner.plan(obs) == STAY_SLOT).all() and planner.loops_broken == 0


def test_training_validation_episodes_decide_as_the_planner_does():
    """The trainer chooses checkpoints by greedy rollouts: they must use the loop breaker too, or a
    checkpoint is chosen under a rule the shipped planner does not play by."""
    from viper_sim.learning.rollout import EpisodeSpec, run_episode

    spec = EpisodeSpec(episode=0, map_spec="generated:3:10", n_agents=3, seed=1, greedy=True, privileged=False,
                       record=False)
    stats = run_episode(spec, StayingNet(), {"max_steps": 30})["stats"]
    assert stats["length"] > 0  # without the breaker the staying team would never move
    planner = PolicyPlanner(policy=StayingNet())
    from viper_sim.learning.rollout import load_training_map

    world = World(load_training_map("generated:3:10", None), WorldConfig(n_agents=3, max_steps=30), seed=1)
    obs = world.reset(seed=1)
    planner.reset(None)
    while not world.done:
        obs = world.step(planner.plan(obs)).observations
    assert world.metrics["trajectory_length"] == stats["length"]
    assert world.metrics["steps"] == stats["steps"]
