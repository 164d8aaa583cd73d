"""Replay buffer of per-agent transitions, and their collation into padded tensor batches.

One transition (a dict of numpy arrays and scalars) is what agent i saw and did in one
team step:

- ``obs_features`` (N, 8), ``obs_neighbors`` (N, 25), ``obs_current``: its observation
- ``next_obs_*``: the same after the step
- ``action`` (slot 0..24), ``expert_action`` (the expert's slot for imitation, -1 if none)
- ``reward`` (the team's shared reward), ``done``
- ``priv_features`` / ``priv_neighbors`` / ``priv_current``: the privileged
  ground-truth graph for the critic, ``priv_others_current`` / ``priv_others_next``
  (M,): the other agents' nodes now and after their actions (privileged indices);
  ``next_priv_*`` the same at the next step (the other agents' actions then are the
  ones they actually took: a cheap stand-in for sampling them from the current policy)

Graphs are stored with int16 neighbour lists, and arrays that do not change between
steps (the ground-truth graph, the graph while nothing new is discovered) are shared
objects, so a buffer of thousands of transitions stays small.

The buffer is a ring; sampling takes a ``numpy.random.Generator`` so a resumed run
draws exactly the same batches. ``state_dict`` / ``load_state_dict`` make it part of the
training checkpoint.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from viper_sim.planners.policy_net import encoder_groups, encoder_input_key, pad_graphs
from viper_sim.pursuit.graph import N_SLOTS

GRAPH_PREFIXES = ("obs", "next_obs", "priv", "next_priv")


class ReplayBuffer:
    def __init__(self, capacity: int):
        if capacity <= 0:
            raise ValueError(f"replay capacity must be positive, got {capacity}.")
        self.capacity = int(capacity)
        self.items: list[dict] = []
        self.next_slot = 0  # ring position once full
        self.total_added = 0

    def __len__(self) -> int:
        return len(self.items)

    def add(self, transition: dict) -> None:
        if len(self.items) < self.capacity:
            self.items.append(transition)
        else:
            self.items[self.next_slot] = transition
        self.next_slot = (self.next_slot + 1) % self.capacity
        self.total_added += 1

    def extend(self, transitions: Sequence[dict]) -> None:
        for t in transitions:
            self.add(t)

    def sample_indices(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        return rng.integers(0, len(self.items), size=int(batch_size))

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        return collate_transitions([self.items[i] for i in self.sample_indices(batch_size, rng)])

    def state_dict(self) -> dict:
        return {"capacity": self.capacity, "items": self.items, "next_slot": self.next_slot,
                "total_added": self.total_added}

    def load_state_dict(self, state: dict) -> None:
        self.capacity = int(state["capacity"])
        self.items = list(state["items"])
        self.next_slot = int(state["next_slot"])
        self.total_added = int(state["total_added"])


def _graph_tensors(transitions: Sequence[dict], prefix: str) -> dict[str, torch.Tensor]:
    graphs = [(t[f"{prefix}_features"], t[f"{prefix}_neighbors"].astype(np.int64)) for t in transitions]
    feats, nbrs, mask = pad_graphs(graphs)
    out = {
        f"{prefix}_features": torch.from_numpy(feats),
        f"{prefix}_neighbors": torch.from_numpy(nbrs),
        f"{prefix}_node_mask": torch.from_numpy(mask),
        f"{prefix}_current": torch.tensor([int(t[f"{prefix}_current"]) for t in transitions], dtype=torch.int64),
    }
    if not prefix.endswith("priv"):
        # Rows of one team step share a team-shared encoder's pass (PolicyNet graph_of).
        out[f"{prefix}_graph_of"] = torch.from_numpy(encoder_groups(graphs))
    else:
        m = max(len(t[f"{prefix}_others_current"]) for t in transitions)
        cur = np.zeros((len(transitions), m), np.int64)
        nxt = np.zeros((len(transitions), m), np.int64)
        ok = np.zeros((len(transitions), m), bool)
        for b, t in enumerate(transitions):
            k = len(t[f"{prefix}_others_current"])
            cur[b, :k] = t[f"{prefix}_others_current"]
            nxt[b, :k] = t[f"{prefix}_others_next"]
            ok[b, :k] = True
        out[f"{prefix}_others_current"] = torch.from_numpy(cur)
        out[f"{prefix}_others_next"] = torch.from_numpy(nxt)
        out[f"{prefix}_others_mask"] = torch.from_numpy(ok)
    return out


def collate_transitions(transitions: Sequence[dict],
                        prefixes: Sequence[str] = GRAPH_PREFIXES) -> dict[str, torch.Tensor]:
    """Transitions -> one padded batch: ``{prefix}_{features,neighbors,node_mask,current}`` + scalars."""
    batch: dict[str, torch.Tensor] = {}
    for prefix in prefixes:
        batch.update(_graph_tensors(transitions, prefix))
    batch["action"] = torch.tensor([int(t["action"]) for t in transitions], dtype=torch.int64)
    batch["expert_action"] = torch.tensor([int(t.get("expert_action", -1)) for t in transitions], dtype=torch.int64)
    if any("expert_scores" in t for t in transitions):
        # The expert's per-slot scores (soft imitation targets); rows without them are all -inf.
        none = np.full(N_SLOTS, -np.inf, np.float32)
        batch["expert_scores"] = torch.from_numpy(np.stack([np.asarray(t.get("expert_scores", none), np.float32)
                                                            for t in transitions]))
    batch["reward"] = torch.tensor([float(t["reward"]) for t in transitions], dtype=torch.float32)
    batch["done"] = torch.tensor([float(t["done"]) for t in transitions], dtype=torch.float32)
    return batch


def policy_inputs(batch: dict[str, torch.Tensor], prefix: str = "obs") -> tuple[torch.Tensor, ...]:
    return tuple(batch[f"{prefix}_{k}"] for k in ("features", "neighbors", "node_mask", "current"))


def policy_kwargs(batch: dict[str, torch.Tensor], prefix: str = "obs") -> dict:
    """The policy's keyword inputs of a batch: which rows share an encoder pass."""
    return {"graph_of": batch.get(f"{prefix}_graph_of")}


def team_step_groups(items: Sequence[dict], max_size: int = 5) -> list[np.ndarray]:
    """Indices of the buffer's items, grouped into runs of consecutive items that share one
    encoder input (the agents of one team step are stored one after another): sampling
    whole groups lets a team-shared encoder run once per team step in a batch. Runs longer
    than ``max_size`` (a team standing still for several steps) are cut, so no group
    outweighs a team step."""
    groups: list[list[int]] = []
    prev = None
    for i, t in enumerate(items):
        key = encoder_input_key(t["obs_features"], t["obs_neighbors"])
        if key == prev and len(groups[-1]) < max_size:
            groups[-1].append(i)
        else:
            groups.append([i])
        prev = key
    return [np.asarray(g, np.int64) for g in groups]
