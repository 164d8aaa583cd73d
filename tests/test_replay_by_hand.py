"""The replay buffer and its batches (learning/replay.py), by hand: the ring's order, seeded sampling,
the state round trip, and every field of a collated batch of two hand-made transitions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from viper_sim.learning.replay import (
    GRAPH_PREFIXES,
    ReplayBuffer,
    collate_transitions,
    policy_inputs,
    policy_kwargs,
    team_step_groups,
)


@pytest.mark.parametrize("capacity", [0, -3])
def test_a_capacity_below_one_is_refused_in_one_sentence(capacity):
    with pytest.raises(ValueError, match=f"replay capacity must be positive, got {capacity}\\."):
        ReplayBuffer(capacity)


def test_the_ring_fills_then_overwrites_the_oldest_in_place():
    """Capacity 3, items 0..6: after 0, 1, 2 the ring is full; 3 replaces 0 (slot 0), 4 replaces 1, 5
    replaces 2, 6 replaces 3 (slot 0 again)."""
    buf = ReplayBuffer(3)
    seen = []
    for i in range(7):
        buf.add({"i": i})
        seen.append(([t["i"] for t in buf.items], buf.next_slot, buf.total_added, len(buf)))
    assert seen == [([0], 1, 1, 1), ([0, 1], 2, 2, 2), ([0, 1, 2], 0, 3, 3), ([3, 1, 2], 1, 4, 3),
                    ([3, 4, 2], 2, 5, 3), ([3, 4, 5], 0, 6, 3), ([6, 4, 5], 1, 7, 3)]
    one = ReplayBuffer(1)
    one.extend([{"i": 0}, {"i": 1}])
    assert [t["i"] for t in one.items] == [1] and one.next_slot == 0 and one.total_added == 2


def test_extend_is_add_in_order():
    a, b = ReplayBuffer(4), ReplayBuffer(4)
    items = [{"i": i} for i in range(6)]
    a.extend(items)
    for t in items:
        b.add(t)
    assert [t["i"] for t in a.items] == [t["i"] for t in b.items] == [4, 5, 2, 3]


def test_sampling_draws_only_stored_items_and_repeats_with_its_generator():
    buf = ReplayBuffer(100)
    buf.extend([{"i": i} for i in range(3)])  # 3 stored of 100: never an index past them
    idx = buf.sample_indices(600, np.random.default_rng(5))
    assert idx.shape == (600,) and set(idx.tolist()) == {0, 1, 2}
    again = buf.sample_indices(600, np.random.default_rng(5))
    assert np.array_equal(idx, again)
    assert not np.array_equal(idx, buf.sample_indices(600, np.random.default_rng(6)))
    # one generator draws a fresh batch each call; its state decides the next
    rng = np.random.default_rng(7)
    first, second = buf.sample_indices(50, rng), buf.sample_indices(50, rng)
    assert not np.array_equal(first, second)
    assert buf.sample_indices(0, rng).shape == (0,)


def test_state_round_trip_continues_the_ring_where_it_was():
    buf = ReplayBuffer(3)
    buf.extend([{"i": i} for i in range(4)])  # [3, 1, 2], next slot 1
    st = buf.state_dict()
    assert st["capacity"] == 3 and st["next_slot"] == 1 and st["total_added"] == 4
    other = ReplayBuffer(10)
    other.load_state_dict(st)
    assert other.capacity == 3 and len(other) == 3
    other.add({"i": 4})
    buf.add({"i": 4})
    assert [t["i"] for t in other.items] == [t["i"] for t in buf.items] == [3, 4, 2]
    assert other.total_added == 5
    other.add({"i": 5})
    assert [t["i"] for t in other.items] == [3, 4, 5]  # the capacity came from the state, not 10


def _graph(n: int, first: float):
    f = np.arange(n * 8, dtype=np.float32).reshape(n, 8) + first
    nb = -np.ones((n, 25), np.int16)
    nb[:, 12] = np.arange(n)
    if n > 1:
        nb[0, 13], nb[1, 11] = 1, 0
    return f, nb


def _transition(n_obs, n_priv, others, action, **extra):
    f, nb = _graph(n_obs, 0.0)
    fp, nbp = _graph(n_priv, 100.0)
    t = {"obs_features": f, "obs_neighbors": nb, "obs_current": n_obs - 1,
         "next_obs_features": f + 1, "next_obs_neighbors": nb, "next_obs_current": 0,
         "priv_features": fp, "priv_neighbors": nbp, "priv_current": 1,
         "priv_others_current": np.asarray(others, np.int64), "priv_others_next": np.asarray(others, np.int64) + 1,
         "next_priv_features": fp, "next_priv_neighbors": nbp, "next_priv_current": 0,
         "next_priv_others_current": np.asarray(others, np.int64) + 1,
         "next_priv_others_next": np.asarray(others, np.int64) + 2,
         "action": action, "reward": 0.25 * action, "done": action == 13}
    t.update(extra)
    return t


def test_a_batch_of_two_transitions_by_hand():
    """Row 0: a 2-node observation, 3-node privileged graph, two other agents at 0 and 2, action 13,
    done, with the expert's action and scores. Row 1: 3 nodes, 2 privileged, one other agent at 1,
    action 12, no expert at all."""
    scores = np.linspace(-1.0, 1.0, 25).astype(np.float32)
    t0 = _transition(2, 3, [0, 2], 13, expert_action=14, expert_scores=scores)
    t1 = _transition(3, 2, [1], 12)
    b = collate_transitions([t0, t1])
    # graphs padded to the larger one, node masks, current nodes
    assert b["obs_features"].shape == (2, 3, 8) and b["priv_features"].shape == (2, 3, 8)
    assert b["obs_node_mask"].tolist() == [[True, True, False], [True, True, True]]
    assert b["priv_node_mask"].tolist() == [[True, True, True], [True, True, False]]
    assert torch.equal(b["obs_features"][0, :2], torch.from_numpy(t0["obs_features"]))
    assert not b["obs_features"][0, 2].any()
    assert torch.equal(b["next_obs_features"][1], torch.from_numpy(t1["next_obs_features"]))
    assert b["obs_neighbors"].dtype == torch.int64 and b["obs_neighbors"][0, 0, 13] == 1
    assert b["obs_neighbors"][0, 2, 12] == 2  # padding node: its own stay slot
    assert b["obs_current"].tolist() == [1, 2] and b["next_obs_current"].tolist() == [0, 0]
    assert b["priv_current"].tolist() == [1, 1] and b["next_priv_current"].tolist() == [0, 0]
    # the other agents, padded to the larger team with a mask
    assert b["priv_others_current"].tolist() == [[0, 2], [1, 0]]
    assert b["priv_others_next"].tolist() == [[1, 3], [2, 0]]
    assert b["priv_others_mask"].tolist() == [[True, True], [True, False]]
    assert b["next_priv_others_current"].tolist() == [[1, 3], [2, 0]]
    assert b["next_priv_others_next"].tolist() == [[2, 4], [3, 0]]
    # encoder sharing only for the agent's own graphs; different graphs: each row its own
    assert b["obs_graph_of"].tolist() == [0, 1] and "next_obs_graph_of" in b
    assert "priv_graph_of" not in b and "next_priv_graph_of" not in b
    assert "obs_others_current" not in b
    # scalars
    assert b["action"].dtype == torch.int64 and b["action"].tolist() == [13, 12]
    assert b["expert_action"].tolist() == [14, -1]
    assert b["expert_scores"].shape == (2, 25) and b["expert_scores"].dtype == torch.float32
    assert torch.equal(b["expert_scores"][0], torch.from_numpy(scores))
    assert torch.all(torch.isneginf(b["expert_scores"][1]))
    assert b["reward"].dtype == torch.float32 and b["reward"].tolist() == [3.25, 3.0]
    assert b["done"].dtype == torch.float32 and b["done"].tolist() == [1.0, 0.0]


def test_rows_of_one_team_step_share_an_encoder_pass_and_no_expert_scores_means_no_key():
    t0 = _transition(3, 2, [1], 12)
    t1 = _transition(3, 2, [0], 13)  # the same observation graph, another agent
    t1["obs_features"] = t0["obs_features"].copy()
    t1["obs_features"][:, 0] += 5.0  # an agent column (dx) differs, the team columns do not
    b = collate_transitions([t0, t1, _transition(2, 2, [0], 11)])
    assert b["obs_graph_of"].tolist() == [0, 0, 2]
    assert "expert_scores" not in b


def test_collating_only_some_graphs():
    b = collate_transitions([_transition(2, 3, [0], 12)], ("obs",))
    assert {k for k in b if k.startswith(GRAPH_PREFIXES[1:])} == set()
    assert set(b) == {"obs_features", "obs_neighbors", "obs_node_mask", "obs_current", "obs_graph_of", "action",
                      "expert_action", "reward", "done"}
    assert GRAPH_PREFIXES == ("obs", "next_obs", "priv", "next_priv")


def test_policy_inputs_and_kwargs_read_the_named_graph():
    b = collate_transitions([_transition(2, 3, [0], 12), _transition(3, 2, [1], 13)])
    for prefix in ("obs", "next_obs"):
        got = policy_inputs(b, prefix)
        assert all(x is b[f"{prefix}_{k}"] for x, k in zip(got, ("features", "neighbors", "node_mask", "current")))
        assert policy_kwargs(b, prefix)["graph_of"] is b[f"{prefix}_graph_of"]
    assert policy_inputs(b)[0] is b["obs_features"]
    assert policy_kwargs(b, "priv") == {"graph_of": None}


def test_team_step_groups_are_runs_of_equal_encoder_input_cut_at_max_size():
    """Items with keys A A A B B A A A A A A C (the encoder input of each): runs A3, B2, A6, C1; with
    max_size 5 the run of six As is cut into 5 + 1."""
    graphs = {k: _graph(2 + i, 10.0 * i) for i, k in enumerate("ABC")}
    keys = "AAABBAAAAAAC"
    items = [{"obs_features": graphs[k][0], "obs_neighbors": graphs[k][1]} for k in keys]
    groups = team_step_groups(items)
    assert [g.tolist() for g in groups] == [[0, 1, 2], [3, 4], [5, 6, 7, 8, 9], [10], [11]]
    assert all(g.dtype == np.int64 for g in groups)
    assert [g.tolist() for g in team_step_groups(items, max_size=2)] == [[0, 1], [2], [3, 4], [5, 6], [7, 8],
                                                                          [9, 10], [11]]
    assert [len(g) for g in team_step_groups(items, max_size=100)] == [3, 2, 6, 1]
    assert team_step_groups([]) == []


def test_sampling_is_uniform_over_the_stored_items():
    """30 items stored of 100, 30000 seeded draws: each item 1000 times expected, standard deviation
    sqrt(30000 * (1/30) * (29/30)) = 31.1; every count within 150 (about 5 of them) of 1000."""
    buf = ReplayBuffer(100)
    buf.extend([{"i": i} for i in range(30)])
    counts = np.bincount(buf.sample_indices(30000, np.random.default_rng(11)), minlength=30)
    assert len(counts) == 30 and np.all(np.abs(counts - 1000) < 150), counts


def test_policy_kwargs_reads_the_observation_by_default():
    # fourth session: a survivor of the mutation run (the default prefix)
    b = collate_transitions([_transition(2, 3, [0], 12), _transition(3, 2, [1], 13)])
    assert policy_kwargs(b)["graph_of"] is b["obs_graph_of"]
