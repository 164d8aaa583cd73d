"""Discrete SAC, the imitation loss and DAgger's beta schedule against hand computations.

The learner's networks are swapped for lookup tables (a row of logits or Q values per state,
chosen by the batch's ``current`` index), so every number below is worked out by hand:

    V(s')   = sum_a pi(a|s') [ min_k Qtarg_k(s', a) - alpha log pi(a|s') ]   (TARGET critics)
    y       = r + gamma (1 - done) V(s')
    L_Q     = sum_k mean (Q_k(s, a) - y)^2
    L_pi    = mean sum_a pi(a|s) [ alpha log pi(a|s) - min_k Q_k(s, a) ]
    L_alpha = log_alpha * mean (H(pi(.|s)) - scale * log(valid actions))
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from viper_sim.learning.sac import SACConfig, SACLearner, soft_targets
from viper_sim.planners.policy_net import PolicyNetConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")

MASKED = -1e9  # a slot without an edge: the networks give it this logit
TINY = PolicyNetConfig(embed_dim=8, n_layers=0, n_heads=2, ff_dim=8)


class TablePolicy(torch.nn.Module):
    """Logits = a learnable table row per state (rows picked by ``current``)."""

    def __init__(self, logits):
        super().__init__()
        self.table = torch.nn.Parameter(torch.tensor(logits, dtype=torch.float32))

    def forward(self, features, neighbors, node_mask, current, form=None, **kw):
        return self.table[current]


class TableCritic(torch.nn.Module):
    def __init__(self, q):
        super().__init__()
        self.table = torch.nn.Parameter(torch.tensor(q, dtype=torch.float32))

    def forward(self, features, neighbors, node_mask, current, others_current, others_next, others_mask, form=None):
        return self.table[current]


# states 0, 1: s (this step); states 2, 3: s' (next step). Three action slots; slot 2 of state 2 has no edge.
POLICY = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, math.log(2.0), MASKED], [0.0, 0.0, 0.0]]
ONLINE = [[[0.0, 5.0, 1.0], [2.0, 0.0, 0.0], [100.0, 100.0, 100.0], [100.0, 100.0, 100.0]],
          [[1.0, 6.0, 0.0], [3.0, 1.0, 0.0], [100.0, 100.0, 100.0], [100.0, 100.0, 100.0]]]
TARGET = [[[0.0] * 3, [0.0] * 3, [1.0, 2.0, 50.0], [3.0, 0.0, -1.0]],
          [[0.0] * 3, [0.0] * 3, [2.0, 1.0, 60.0], [1.0, 0.0, 5.0]]]
REWARD = [1.0, -2.0]
DONE = [0.0, 1.0]
ACTION = [1, 0]
ALPHA = 0.5
GAMMA = 0.9


def hand_targets() -> list[float]:
    """y by hand: s'_0 has pi = (1/3, 2/3, 0), min target Q = (1, 1, 50); s'_1 is terminal."""
    p = [1 / 3, 2 / 3]
    v0 = sum(pi * (1.0 - ALPHA * math.log(pi)) for pi in p)  # = 1 + alpha * H(pi)
    return [REWARD[0] + GAMMA * v0, REWARD[1]]


def batch() -> dict[str, torch.Tensor]:
    b = {"reward": torch.tensor(REWARD), "done": torch.tensor(DONE), "action": torch.tensor(ACTION),
         "expert_action": torch.tensor([1, -1])}
    for prefix, cur in (("obs", [0, 1]), ("next_obs", [2, 3])):
        b[f"{prefix}_features"] = torch.zeros(2, 1, 8)
        b[f"{prefix}_neighbors"] = torch.zeros(2, 1, 25, dtype=torch.long)
        b[f"{prefix}_node_mask"] = torch.ones(2, 1, dtype=torch.bool)
        b[f"{prefix}_current"] = torch.tensor(cur)
    for prefix, cur in (("priv", [0, 1]), ("next_priv", [2, 3])):
        b[f"{prefix}_features"] = torch.zeros(2, 1, 8)
        b[f"{prefix}_neighbors"] = torch.zeros(2, 1, 25, dtype=torch.long)
        b[f"{prefix}_node_mask"] = torch.ones(2, 1, dtype=torch.bool)
        b[f"{prefix}_current"] = torch.tensor(cur)
        b[f"{prefix}_others_current"] = torch.zeros(2, 0, dtype=torch.long)
        b[f"{prefix}_others_next"] = torch.zeros(2, 0, dtype=torch.long)
        b[f"{prefix}_others_mask"] = torch.zeros(2, 0, dtype=torch.bool)
    return b


def learner(policy=POLICY, **cfg) -> SACLearner:
    base = dict(gamma=GAMMA, init_alpha=ALPHA, tau=0.25, lr_actor=0.05, lr_critic=0.05, lr_alpha=0.05, lr_bc=0.05,
                target_entropy_scale=0.5)
    base.update(cfg)
    sac = SACLearner(TINY, TINY, SACConfig(**base), seed=0)
    sac.policy = TablePolicy(policy)
    sac.critics = torch.nn.ModuleList([TableCritic(ONLINE[0]), TableCritic(ONLINE[1])])
    sac.target_critics = torch.nn.ModuleList([TableCritic(TARGET[0]), TableCritic(TARGET[1])]).requires_grad_(False)
    sac.actor_opt = torch.optim.Adam(sac.policy.parameters(), lr=sac.cfg.lr_actor)
    sac.critic_opt = torch.optim.Adam(sac.critics.parameters(), lr=sac.cfg.lr_critic)
    sac.bc_opt = torch.optim.Adam(sac.policy.parameters(), lr=sac.cfg.lr_bc)
    return sac


def critic_loss_by_hand(sac: SACLearner, y: list[float]) -> float:
    total = 0.0
    for critic in sac.critics:
        q = critic.table.detach()
        total += float(np.mean([(float(q[s, a]) - y[s]) ** 2 for s, a in zip((0, 1), ACTION)]))
    return total


def probs(sac: SACLearner, state: int) -> torch.Tensor:
    return torch.softmax(sac.policy.table.detach()[state], -1)


def test_the_soft_target_uses_the_target_critics_the_done_mask_and_the_entropy_bonus():
    sac = learner()
    y = hand_targets()
    before = critic_loss_by_hand(sac, y)
    stats = sac.sac_update(batch())
    assert stats["critic/target_mean"] == pytest.approx(np.mean(y), abs=1e-5)
    # L_Q with Q(s0, 1) = 5 / 6 and Q(s1, 0) = 2 / 3 against y
    assert stats["loss/critic"] == pytest.approx(before, abs=1e-4)
    assert stats["critic/q_mean"] == pytest.approx((5.0 + 2.0) / 2, abs=1e-6)


def test_the_critic_step_lowers_the_critic_loss_and_the_targets_follow_by_polyak():
    sac = learner()
    y = hand_targets()
    before = critic_loss_by_hand(sac, y)
    target_before = [t.table.detach().clone() for t in sac.target_critics]
    sac.sac_update(batch())
    assert critic_loss_by_hand(sac, y) < before - 0.1
    # only the Q values of the actions taken move; the others keep their values
    q = sac.critics[0].table.detach()
    assert float(q[0, 1]) < 5.0 and float(q[1, 0]) < 2.0  # both above their targets: pushed down
    assert float(q[0, 0]) == 0.0 and float(q[0, 2]) == 1.0
    for t, c, t0 in zip(sac.target_critics, sac.critics, target_before):
        assert torch.allclose(t.table, 0.75 * t0 + 0.25 * c.table.detach(), atol=1e-6)


def test_the_actor_loss_by_hand_and_one_step_raises_the_higher_q_action():
    sac = learner()
    stats = sac.sac_update(batch())
    # s0, s1: uniform policy; min_k Q(s0) = (0, 5, 0), min_k Q(s1) = (2, 0, 0)
    expected = np.mean([sum((1 / 3) * (ALPHA * math.log(1 / 3) - q) for q in qs) for qs in ((0, 5, 0), (2, 0, 0))])
    assert stats["loss/actor"] == pytest.approx(expected, abs=1e-5)
    assert float(probs(sac, 0)[1]) > 1 / 3 + 0.01  # the action with Q = 5 gains probability
    assert float(probs(sac, 1)[0]) > 1 / 3 + 0.01
    assert float(probs(sac, 0)[0]) < 1 / 3 and float(probs(sac, 0)[2]) < 1 / 3


@pytest.mark.parametrize("logits, alpha_rises", [
    ([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], False),  # entropy log 3 above the target 0.5 log 3: alpha falls
    ([[12.0, 0.0, 0.0], [0.0, 12.0, 0.0]], True),  # nearly deterministic, entropy under the target: alpha rises
])
def test_the_temperature_moves_toward_the_target_entropy(logits, alpha_rises):
    sac = learner(policy=logits + POLICY[2:])
    stats = sac.sac_update(batch())
    p = torch.softmax(torch.tensor(logits), -1)
    entropy = -(p * p.log()).sum(-1).mean().item()
    assert stats["policy/entropy"] == pytest.approx(entropy, abs=1e-5)
    assert stats["loss/alpha"] == pytest.approx(math.log(ALPHA) * (entropy - 0.5 * math.log(3)), abs=1e-5)
    assert (sac.alpha > ALPHA) == alpha_rises and sac.alpha != ALPHA
    assert stats["policy/alpha"] == pytest.approx(sac.alpha)


def test_masked_slots_get_no_probability_and_count_out_of_the_entropy_target():
    """s'_0's slot 2 has no edge: its huge target Q (50, 60) must not enter V(s'_0) (checked via y
    above); here: the temperature target counts 2 valid slots in a state with one masked slot."""
    pol = [[0.0, 0.0, MASKED], [0.0, 0.0, MASKED]] + POLICY[2:]
    sac = learner(policy=pol)
    stats = sac.sac_update(batch())
    entropy = math.log(2)
    assert stats["policy/entropy"] == pytest.approx(entropy, abs=1e-5)
    assert stats["loss/alpha"] == pytest.approx(math.log(ALPHA) * (entropy - 0.5 * math.log(2)), abs=1e-5)
    assert float(probs(sac, 0)[2]) == 0.0


def test_the_bc_loss_is_cross_entropy_on_the_labelled_rows_and_a_step_follows_the_expert():
    sac = learner(policy=[[0.0, math.log(2.0), 0.0], [5.0, 0.0, 0.0]] + POLICY[2:])
    stats = sac.bc_update(batch())
    # row 0: pi = (1/4, 2/4, 1/4), expert slot 1 -> -log(1/2); row 1 is unlabelled (-1) and ignored
    assert stats["loss/bc"] == pytest.approx(math.log(2.0), abs=1e-5)
    assert stats["bc/accuracy"] == 1.0
    assert float(probs(sac, 0)[1]) > 0.5 + 0.01
    assert torch.allclose(sac.policy.table.detach()[1], torch.tensor([5.0, 0.0, 0.0]))  # no label: no gradient


def test_soft_bc_targets_are_the_softmax_of_the_expert_scores_over_its_moves():
    sac = learner(policy=[[0.0, math.log(2.0), 0.0], [5.0, 0.0, 0.0]] + POLICY[2:], bc_soft_temperature=0.1)
    b = batch()
    b["expert_scores"] = torch.tensor([[0.0, 0.1, -math.inf], [1.0, 0.0, 0.0]])  # row 1 unlabelled: ignored
    stats = sac.bc_update(b)
    t1 = math.e / (1.0 + math.e)  # softmax((0, 0.1) / 0.1) on the two moves; slot 2 is not one
    by_hand = -((1.0 - t1) * math.log(0.25) + t1 * math.log(0.5))
    assert stats["loss/bc"] == pytest.approx(by_hand, abs=1e-5)
    assert torch.allclose(sac.policy.table.detach()[1], torch.tensor([5.0, 0.0, 0.0]))  # no label: no gradient
    # temperature 0 keeps the one label; a labelled row without finite scores also falls back to it
    hard = learner(policy=[[0.0, math.log(2.0), 0.0], [5.0, 0.0, 0.0]] + POLICY[2:])
    assert hard.bc_update(b)["loss/bc"] == pytest.approx(math.log(2.0), abs=1e-5)
    b["expert_scores"][0] = -math.inf
    fallback = learner(policy=[[0.0, math.log(2.0), 0.0], [5.0, 0.0, 0.0]] + POLICY[2:], bc_soft_temperature=0.1)
    assert fallback.bc_update(b)["loss/bc"] == pytest.approx(math.log(2.0), abs=1e-5)


def test_soft_targets_sharpen_to_the_best_move_and_never_weight_a_non_move():
    scores = torch.tensor([[0.3, -math.inf, 0.1, 0.29], [-math.inf] * 4])
    sharp, flat = soft_targets(scores, 1e-4), soft_targets(scores, 1e3)
    assert torch.allclose(sharp[0], torch.tensor([1.0, 0.0, 0.0, 0.0]), atol=1e-6)
    assert torch.allclose(flat[0], torch.tensor([1 / 3, 0.0, 1 / 3, 1 / 3]), atol=1e-3)
    assert float(flat[0, 1]) == 0.0 and torch.all(sharp[1] == 0)
    assert float(soft_targets(scores, 0.1)[0].sum()) == pytest.approx(1.0)


def test_sac_with_a_bc_weight_adds_the_cross_entropy_to_the_actor_loss():
    pure, mixed = learner(), learner(bc_weight=10.0)
    s_pure = pure.sac_update(batch())
    s_mixed = mixed.sac_update(batch())
    assert s_pure["loss/bc"] == 0.0
    assert s_mixed["loss/bc"] == pytest.approx(math.log(3.0), abs=1e-5)  # uniform row 0, expert slot 1
    assert s_mixed["loss/actor"] == pytest.approx(s_pure["loss/actor"], abs=1e-6)  # reported without the bc term
    # with the strong bc term the expert's slot of row 0 gains more than with SAC alone
    assert float(probs(mixed, 0)[1]) >= float(probs(pure, 0)[1])


def test_state_dict_round_trip_restores_every_piece():
    a = learner()
    a.sac_update(batch())
    b = learner()
    b.load_state_dict(a.state_dict())
    assert torch.equal(a.policy.table, b.policy.table) and b.alpha == pytest.approx(a.alpha)
    for x, y in zip(a.target_critics, b.target_critics):
        assert torch.equal(x.table, y.table)
    assert b.updates == a.updates == 1
    sa, sb = a.sac_update(batch()), b.sac_update(batch())
    assert sa == pytest.approx(sb)


# ----------------------------------------------------------------------------- DAgger's beta

def test_dagger_beta_falls_linearly_over_the_imitation_episodes_then_is_zero(tmp_path):
    """beta = beta_start + (beta_end - beta_start) * e / (episodes - 1) for imitation episode e;
    0 once SAC takes over (the learner drives)."""
    import yaml

    from viper_sim.learning.config import load_train_config
    from viper_sim.learning.trainer import Trainer

    cfg = {"seed": 1, "run_dir": str(tmp_path / "run"), "torch_threads": 1,
           "network": {"embed_dim": 8, "n_layers": 0, "n_heads": 2, "ff_dim": 8},
           "critic_network": {"embed_dim": 8, "n_layers": 0, "n_heads": 2, "ff_dim": 8},
           "imitation": {"expert": "greedy", "episodes": 5, "beta_start": 0.9, "beta_end": 0.1},
           "sac": {"episodes": 3}}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    trainer = Trainer(load_train_config(path))
    specs = [trainer.episode_spec(e) for e in range(8)]
    assert [round(s.beta, 6) for s in specs] == [0.9, 0.7, 0.5, 0.3, 0.1, 0.0, 0.0, 0.0]
    assert [s.expert for s in specs] == ["greedy"] * 5 + [None] * 3  # labels only while imitating (bc_weight 0)
    assert [s.privileged for s in specs] == [False] * 5 + [True] * 3


def test_the_learner_builds_twin_critics_separate_targets_and_optimisers_from_its_config():
    cfg = SACConfig(lr_actor=0.01, lr_critic=0.02, lr_alpha=0.03, lr_bc=0.04, init_alpha=0.25)
    sac = SACLearner(TINY, PolicyNetConfig(embed_dim=4, n_layers=0, n_heads=1, ff_dim=4), cfg, seed=0)
    assert sac.policy.cfg.embed_dim == 8 and all(c.cfg.embed_dim == 4 for c in sac.critics)
    assert sac.alpha == pytest.approx(0.25) and sac.log_alpha.requires_grad and sac.updates == 0
    for critic, target in zip(sac.critics, sac.target_critics):
        for p, q in zip(critic.parameters(), target.parameters()):
            assert torch.equal(p, q) and p.data_ptr() != q.data_ptr()  # a copy, not the same tensors
            assert p.requires_grad and not q.requires_grad
    optimisers = (sac.actor_opt, sac.critic_opt, sac.alpha_opt, sac.bc_opt)
    assert [g["lr"] for opt in optimisers for g in opt.param_groups] == [0.01, 0.02, 0.03, 0.04]
    assert {id(p) for p in sac.actor_opt.param_groups[0]["params"]} == {id(p) for p in sac.policy.parameters()}
    assert {id(p) for p in sac.critic_opt.param_groups[0]["params"]} == {id(p) for p in sac.critics.parameters()}


def test_labels_of_slot_zero_count_and_a_small_bc_weight_still_adds_the_term():
    sac = learner(policy=[[0.0, math.log(2.0), 0.0], [0.0, 0.0, 0.0]] + POLICY[2:])
    b = batch()
    b["expert_action"] = torch.tensor([0, 0])  # slot 0 is a label like any other
    stats = sac.bc_update(b)
    # row 0: pi(0) = 1/4; row 1: pi(0) = 1/3
    assert stats["loss/bc"] == pytest.approx((math.log(4.0) + math.log(3.0)) / 2, abs=1e-5)
    assert stats["bc/accuracy"] == 0.5  # row 1's argmax is slot 0 (first of a tie), row 0's is slot 1
    s = learner(bc_weight=0.5).sac_update(batch())
    assert s["loss/bc"] == pytest.approx(math.log(3.0), abs=1e-5)
    two = learner()
    two.sac_update(batch())
    two.sac_update(batch())
    assert two.updates == 2
    two.bc_update(batch())
    assert two.updates == 3
