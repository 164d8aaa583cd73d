"""Run a trained graph-attention policy as a planner (no training code needed).

``PolicyPlanner("policies/NAME")`` (or the path of a ``policy.pt`` file) loads the
policy network and, at each decision, batches the team's observations (one graph per
agent, any team size: the network is shared and decentralised) and picks each
agent's slot: the most probable one (default) or a sample drawn from the planner's
seeded generator (``sample=True``).

Loop breaker (``break_loops=True``, the default): the world and the most-likely-move rule are
both deterministic, so a team that meets an observation it has already decided on (the same
features and agent nodes) would repeat what followed, a loop until the step limit: a certain
failure. The commonest loop is the whole team staying put. At a repeated observation the
planner therefore changes one agent's move: the likeliest (agent, slot) alternative to the
most likely joint move that it has not tried at that observation yet (ties: agent, then slot
order). First visits, failed agents (they only stay) and sampled moves are left alone.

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

from viper_sim.errors import CheckpointError, ConfigError
from viper_sim.io_atomic import atomic_path
from viper_sim.planners.base import Planner, observation_digest
from viper_sim.planners.policy_net import PolicyNet, PolicyNetConfig, collate_observations, same_team_graph
from viper_sim.torch_io import load_plain_torch_file, to_plain_data
from viper_sim.typed_config import from_dict

POLICY_FORMAT = "viper-sim-policy/1"
POLICY_FILE = "policy.pt"


def save_policy_file(path: str | os.PathLike, policy: PolicyNet, meta: dict | None = None) -> Path:
    path = Path(path)
    payload = {
        "format": POLICY_FORMAT,
        "network": policy.cfg.to_dict(),
        "state_dict": {k: v.detach().clone() for k, v in policy.state_dict().items()},
        "meta": to_plain_data(dict(meta or {})),  # plain data only: the file loads with weights_only=True
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


# The name that stands for the recommended policy (``policy:recommended``); the choice itself is the
# one line of policies/RECOMMENDED (a folder name under policies/).
RECOMMENDED_ALIAS = "recommended"
POLICIES_DIR = Path(__file__).resolve().parents[2] / "policies"


def recommended_policy_dir(policies_dir: str | os.PathLike = POLICIES_DIR) -> Path:
    """The folder of the recommended policy, as named by ``policies/RECOMMENDED``."""
    pointer = Path(policies_dir) / "RECOMMENDED"
    try:
        name = pointer.read_text().strip()
    except OSError:
        raise CheckpointError(
            f"{pointer}: cannot read it; 'policy:recommended' needs this file naming a folder "
            f"under {Path(policies_dir)}."
        ) from None
    if not name or "/" in name or "\\" in name or name in (".", ".."):
        raise CheckpointError(f"{pointer}: expected one policy folder name (e.g. cpu_small), got {name!r}.")
    return Path(policies_dir) / name


def resolve_policy_path(path: str | os.PathLike) -> Path:
    p = recommended_policy_dir() if str(path) == RECOMMENDED_ALIAS else Path(path)
    if p.is_dir():
        p = p / POLICY_FILE
    if not p.is_file():
        where = f"{path} ({p.parent if p.name == POLICY_FILE else p})" if str(path) == RECOMMENDED_ALIAS else path
        raise CheckpointError(f"{where}: no policy file there (expected a {POLICY_FILE} or a folder holding one).")
    return p


def load_policy_file(path: str | os.PathLike) -> tuple[PolicyNet, dict]:
    """Return (policy in eval mode, meta). Loaded as plain data only (no code runs from the file)."""
    p = resolve_policy_path(path)
    payload = load_plain_torch_file(p, "policy file")
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise CheckpointError(f"{p}: not a viper-sim policy file (expected format {POLICY_FORMAT!r}).")
    missing = [k for k in ("network", "state_dict") if k not in payload]
    if missing:
        raise CheckpointError(f"{p}: the policy file lacks {' and '.join(missing)}.")
    state, meta = payload["state_dict"], payload.get("meta", {})
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{p}: state_dict must map parameter names to tensors.")
    if not isinstance(meta, dict):
        raise CheckpointError(f"{p}: meta must be a mapping, got {type(meta).__name__}.")
    try:
        cfg = from_dict(PolicyNetConfig, payload["network"], where=f"{p}: network")
    except ConfigError as exc:
        raise CheckpointError(str(exc)) from None
    net = PolicyNet(cfg)
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        raise CheckpointError(
            f"{p}: the weights do not match the network config it declares ({str(exc).splitlines()[0]})."
        ) from None
    net.eval()
    return net, dict(meta)


def sample_slots(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One slot per row of ``probs`` (n, 25), drawn by inverse CDF from ``rng``: padding slots
    (p = 0) are never drawn, even when float round-off lands past the last valid one."""
    u = rng.random(len(probs))
    cdf = np.cumsum(probs, axis=1)
    # the first slot whose cumulative share passes u: a slot there has p > 0 (a uniform of 0 skips leading padding)
    picks = np.minimum((cdf <= u[:, None] * cdf[:, -1:]).sum(axis=1), probs.shape[1] - 1)
    valid = probs > 0
    return np.array([p if valid[i, p] else int(np.flatnonzero(valid[i])[-1]) for i, p in enumerate(picks)], np.int64)


class PolicyPlanner(Planner):
    """The learned planner: one shared network, each agent decides from its own observation."""

    name = "policy"
    needs_belief = False

    def __init__(
        self,
        path: str | os.PathLike | None = None,
        *,
        policy: PolicyNet | None = None,
        sample: bool = False,
        seed: int | None = None,
        attention: str | None = None,
        threads: int | None = 1,
        break_loops: bool = True,
        **_ignored,
    ):
        if policy is None:
            if path is None:
                raise CheckpointError("PolicyPlanner needs a policy path (policies/NAME) or a policy network.")
            policy, self.meta = load_policy_file(path)
        else:
            self.meta = {}
        self.policy = policy.eval()
        self.sample = bool(sample)
        self.break_loops = bool(break_loops)
        self.loops_broken = 0  # decisions the loop breaker changed since reset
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
        graph_of = (
            torch.zeros(len(observations), dtype=torch.int64)
            if self.policy.cfg.team_encoder and same_team_graph(observations)
            else None
        )
        with torch.inference_mode():
            logits = self.policy(
                b["features"], b["neighbors"], b["node_mask"], b["current"], form=self.attention, graph_of=graph_of
            )
            return torch.softmax(logits, dim=-1).numpy()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._seen: dict[bytes, set] = {}  # observation digest -> alternatives tried there
        self.loops_broken = 0

    def plan(self, observations: Sequence, belief=None) -> np.ndarray:
        return self.decide(observations, self.action_probabilities(observations))

    def decide(self, observations: Sequence, probs: np.ndarray) -> np.ndarray:
        """The team's slots from the network's probabilities: the most likely move (through the
        loop breaker), or with ``sample`` a draw from this planner's seeded generator."""
        if not self.sample:
            slots = probs.argmax(axis=1).astype(np.int64)
            return self._break_loop(observations, probs, slots) if self.break_loops else slots
        return sample_slots(probs, self.rng)

    def plan_with_scores(self, observations: Sequence) -> tuple[np.ndarray, np.ndarray]:
        """(slots, log-probabilities (n, 25), -inf off the moves): as an imitation teacher, soft
        targets at temperature 1 are exactly this network's probabilities."""
        probs = self.action_probabilities(observations)
        scores = np.log(probs, out=np.full_like(probs, -np.inf), where=probs > 0)
        return self.decide(observations, probs), scores

    def _break_loop(self, observations: Sequence, probs: np.ndarray, slots: np.ndarray) -> np.ndarray:
        key = observation_digest(observations)
        tried = self._seen.get(key)
        if tried is None:
            self._seen[key] = set()
            return slots
        alternatives = [(-float(probs[i, k]), i, k) for i, ob in enumerate(observations)
                        for k in np.flatnonzero(np.asarray(ob.action_mask, bool)) if k != slots[i]
                        and probs[i, k] > 0 and (i, int(k)) not in tried]
        if not alternatives:
            return slots  # every alternative was tried here: keep the policy's own choice
        _, agent, slot = min(alternatives)
        tried.add((agent, int(slot)))
        slots = slots.copy()
        slots[agent] = int(slot)
        self.loops_broken += 1
        return slots


def load_policy_planner(path: str | os.PathLike, **kw) -> PolicyPlanner:
    return PolicyPlanner(path, **kw)
