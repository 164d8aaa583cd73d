"""Run a trained graph-attention policy as a planner (no training code needed).

``PolicyPlanner("policies/NAME")`` (or the path of a ``policy.pt`` file) loads the
policy network and, at each decision, batches the team's observations (one graph per
agent, any team size: the network is shared and decentralised) and picks each
agent's slot: the most probable one (default) or a sample drawn from the planner's
seeded generator (``sample=True``).

Policy file format (``policy.pt``, written by :func:`save_policy_file`)::

    {"format": "viper-sim-policy/1", "network": PolicyNetConfig fields,
     "state_dict": policy weights, "meta": {free-form facts about its training}}
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from viper_sim.errors import CheckpointError
from viper_sim.io_atomic import atomic_path
from viper_sim.planners.base import Planner
from viper_sim.planners.policy_net import PolicyNet, PolicyNetConfig, collate_observations, same_team_graph

POLICY_FORMAT = "viper-sim-policy/1"
POLICY_FILE = "policy.pt"


def save_policy_file(path: str | os.PathLike, policy: PolicyNet, meta: dict | None = None) -> Path:
    path = Path(path)
    payload = {
        "format": POLICY_FORMAT,
        "network": policy.cfg.to_dict(),
        "state_dict": {k: v.detach().clone() for k, v in policy.state_dict().items()},
        "meta": dict(meta or {}),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def resolve_policy_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.is_dir():
        p = p / POLICY_FILE
    if not p.is_file():
        raise CheckpointError(f"{path}: no policy file there (expected a {POLICY_FILE} or a folder holding one).")
    return p


def load_policy_file(path: str | os.PathLike) -> tuple[PolicyNet, dict]:
    """Return (policy in eval mode, meta)."""
    p = resolve_policy_path(path)
    try:
        payload = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise CheckpointError(f"{p}: cannot read the policy file ({type(exc).__name__}: {exc}).") from None
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise CheckpointError(f"{p}: not a viper-sim policy file (expected format {POLICY_FORMAT!r}).")
    net = PolicyNet(PolicyNetConfig.from_dict(payload["network"]))
    try:
        net.load_state_dict(payload["state_dict"])
    except RuntimeError as exc:
        raise CheckpointError(f"{p}: the weights do not match the network config it declares ({str(exc).splitlines()[0]}).") from None
    net.eval()
    return net, dict(payload.get("meta", {}))


class PolicyPlanner(Planner):
    """The learned planner: one shared network, each agent decides from its own observation."""

    name = "policy"
    needs_belief = False

    def __init__(self, path: str | os.PathLike | None = None, *, policy: PolicyNet | None = None, sample: bool = False, seed: int | None = None, attention: str | None = None, threads: int | None = 1, **_ignored):
        if policy is None:
            if path is None:
                raise CheckpointError("PolicyPlanner needs a policy path (policies/NAME) or a policy network.")
            policy, self.meta = load_policy_file(path)
        else:
            self.meta = {}
        self.policy = policy.eval()
        self.sample = bool(sample)
        if threads:
            # One team decision is a few small graphs: one thread is as fast on a quiet CPU and
            # avoids OpenMP spin contention (10x slowdowns seen) on a busy or shared one.
            torch.set_num_threads(int(threads))
        self.attention = attention  # None: the network's own form (gather | dense | auto give the same probabilities)
        self.path = None if path is None else str(path)
        self.reset(seed)

    def action_probabilities(self, observations: Sequence) -> np.ndarray:
        """(n, 25) probabilities per agent; exactly 0 on slots without an edge."""
        b = collate_observations(observations)
        # A team-shared encoder runs once for the whole team when all agents see one graph.
        graph_of = torch.zeros(len(observations), dtype=torch.int64) if self.policy.cfg.team_encoder and same_team_graph(observations) else None
        with torch.inference_mode():
            logits = self.policy(b["features"], b["neighbors"], b["node_mask"], b["current"], form=self.attention, graph_of=graph_of)
            return torch.softmax(logits, dim=-1).numpy()

    def plan(self, observations: Sequence, belief=None) -> np.ndarray:
        probs = self.action_probabilities(observations)
        if not self.sample:
            return probs.argmax(axis=1).astype(np.int64)
        # Inverse-CDF sampling from the seeded generator: padding slots (p = 0) are never drawn.
        u = self.rng.random(len(probs))
        cdf = np.cumsum(probs, axis=1)
        picks = (cdf < u[:, None] * cdf[:, -1:]).sum(axis=1)
        valid = probs > 0
        return np.array([p if valid[i, p] else int(np.flatnonzero(valid[i])[-1]) for i, p in enumerate(np.minimum(picks, 24))], np.int64)


def load_policy_planner(path: str | os.PathLike, **kw) -> PolicyPlanner:
    return PolicyPlanner(path, **kw)
