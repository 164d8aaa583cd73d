"""Discrete soft actor-critic with twin privileged critics, target networks and a learned
temperature, plus the behaviour-cloning update used for the imitation warm start.

Read top to bottom: :class:`SACConfig` (every knob), :class:`SACLearner` (networks,
optimisers, temperature) and its two updates, :meth:`SACLearner.sac_update` and
:meth:`SACLearner.bc_update`. Everything a resumed run needs is in
:meth:`SACLearner.state_dict`.

Discrete SAC (Christodoulou 2019), per agent transition (o, s, a, r, o', s'):

    V(s')  = sum_a' pi(a'|o') [ min_k Qtarg_k(s', a') - alpha log pi(a'|o') ]
    y      = r + gamma (1 - done) V(s')
    L_Q    = sum_k (Q_k(s, a) - y)^2                          (twin critics)
    L_pi   = sum_a pi(a|o) [ alpha log pi(a|o) - min_k Q_k(s, a) ]  (+ optional BC term)
    L_alpha = log_alpha * (H(pi(.|o)) - H_target)             (H_target = scale * log(k))

The critics see the privileged graph s and the other agents' moves (MAAC style); the
policy sees only the agent's own observation o. Invalid slots never get probability,
so they drop out of every sum.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from viper_sim.learning.critic import CriticNet, critic_inputs
from viper_sim.learning.replay import policy_inputs, policy_kwargs
from viper_sim.planners.policy_net import AttentionForm, PolicyNet, PolicyNetConfig
from viper_sim.typed_config import Checked, bounds


@dataclass(frozen=True)
class SACKnobs(Checked):
    """The SAC knobs and their ranges, defined once: the training config's ``sac`` group
    (``config.SacSection``: these plus its schedule) and the learner's :class:`SACConfig` derive from it."""

    WHAT = "SAC"

    gamma: float = field(default=1.0, metadata=bounds(0, 1))
    tau: float = field(default=0.005, metadata=bounds(0, 1))  # Polyak factor of the target critics
    lr_actor: float = field(default=2e-5, metadata=bounds(0, 1, lo_open=True))
    lr_critic: float = field(default=2e-5, metadata=bounds(0, 1, lo_open=True))
    lr_alpha: float = field(default=2e-5, metadata=bounds(0, 1, lo_open=True))
    init_alpha: float = field(default=0.1, metadata=bounds(0, 1e3, lo_open=True))
    # H_target = scale * log(number of valid actions), per state
    target_entropy_scale: float = field(default=0.01, metadata=bounds(0, 1))
    # keep a behaviour-cloning term in the actor loss (0 = pure SAC)
    bc_weight: float = field(default=0.0, metadata=bounds(0, 1e6))
    # Critic warm-up: the first ``actor_starts`` SAC updates train only the critics, so a policy
    # started from good weights is not pushed around by the random critics' Q values.
    actor_starts: int = field(default=0, metadata=bounds(0, 100_000_000))
    grad_clip: float = field(default=10.0, metadata=bounds(0, 1e6, lo_open=True))


@dataclass(frozen=True)
class SACConfig(SACKnobs):
    """The learner's knobs; the trainer builds it from the training config's ``sac`` group (the knobs) and
    its imitation settings (the last three)."""

    lr_bc: float = field(default=1e-3, metadata=bounds(0, 1, lo_open=True))  # imitation warm start
    # > 0: imitate softmax(expert slot scores / T) where the expert gave scores (else its one label)
    bc_soft_temperature: float = field(default=0.0, metadata=bounds(0, 1e3))
    # attention form for training updates (same outputs, see policy_net.resolve_form)
    attention: AttentionForm = "auto"


def soft_targets(scores: torch.Tensor, temperature: float) -> torch.Tensor:
    """(B, S) expert slot scores (-inf: not a move) -> softmax(scores / T); a row without any
    finite score gives zeros."""
    z = torch.where(torch.isfinite(scores), scores / temperature, torch.full_like(scores, -torch.inf))
    w = torch.exp(z - z.amax(-1, keepdim=True).clamp(min=-1e30))  # an all -inf row: exp(-inf) = 0
    return w / w.sum(-1, keepdim=True).clamp(min=1e-30)


def masked_log_softmax(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(probabilities, log-probabilities); masked slots have probability exactly 0."""
    logp = torch.log_softmax(logits, dim=-1)
    return logp.exp(), logp


class SACLearner:
    def __init__(self, policy_cfg: PolicyNetConfig, critic_cfg: PolicyNetConfig, cfg: SACConfig, seed: int = 0):
        torch.manual_seed(seed)
        self.cfg = cfg
        self.policy = PolicyNet(policy_cfg)
        self.critics = torch.nn.ModuleList([CriticNet(critic_cfg), CriticNet(critic_cfg)])
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), requires_grad=True)
        self.actor_opt = torch.optim.Adam(self.policy.parameters(), lr=cfg.lr_actor)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=cfg.lr_critic)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.lr_alpha)
        self.bc_opt = torch.optim.Adam(self.policy.parameters(), lr=cfg.lr_bc)
        self.updates = 0
        self.sac_updates = 0

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    # ------------------------------------------------------------------ SAC
    def sac_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        cfg = self.cfg
        alpha = self.log_alpha.exp().detach()
        action = batch["action"].unsqueeze(1)

        # 1. Critic targets from the next step, with the target critics and the current policy.
        with torch.no_grad():
            next_p, next_logp = masked_log_softmax(self.policy(*policy_inputs(batch, "next_obs"), form=cfg.attention,
                                                               **policy_kwargs(batch, "next_obs")))
            q_next = torch.min(*(qt(*critic_inputs(batch, "next_priv"), form=cfg.attention)
                                 for qt in self.target_critics))
            v_next = (next_p * (q_next - alpha * next_logp)).sum(-1)
            y = batch["reward"] + cfg.gamma * (1.0 - batch["done"]) * v_next

        # 2. Twin critic regression on the action taken.
        q_all = [q(*critic_inputs(batch, "priv"), form=cfg.attention) for q in self.critics]
        q_taken = [qa.gather(1, action).squeeze(1) for qa in q_all]
        critic_loss = sum(F.mse_loss(qt, y) for qt in q_taken)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critics.parameters(), cfg.grad_clip)
        self.critic_opt.step()

        # 3. Actor: minimise the expected (alpha log pi - Q) under its own distribution
        #    (not during the critic warm-up: the losses are reported, no step is taken).
        train_actor = self.sac_updates >= cfg.actor_starts
        with torch.set_grad_enabled(train_actor):  # no autograd graph for a step not taken
            logits = self.policy(*policy_inputs(batch, "obs"), form=cfg.attention, **policy_kwargs(batch, "obs"))
            p, logp = masked_log_softmax(logits)
            q_min = torch.min(q_all[0], q_all[1]).detach()
            actor_loss = (p * (alpha * logp - q_min)).sum(-1).mean()
            bc_loss = self._bc_loss(logits, batch) if cfg.bc_weight > 0 else torch.zeros(())
        if train_actor:
            self.actor_opt.zero_grad()
            (actor_loss + cfg.bc_weight * bc_loss).backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.grad_clip)
            self.actor_opt.step()

        # 4. Temperature: push the policy entropy towards the target (per state: scale * log k).
        entropy = -(p * logp).sum(-1).detach()
        n_valid = (logits > -1e8).sum(-1).clamp(min=2).to(entropy.dtype)
        target_entropy = cfg.target_entropy_scale * torch.log(n_valid)
        with torch.set_grad_enabled(train_actor):
            alpha_loss = (self.log_alpha * (entropy - target_entropy)).mean()
        if train_actor:
            self.alpha_opt.zero_grad()
            alpha_loss.backward()
            self.alpha_opt.step()

        # 5. Target critics follow slowly.
        with torch.no_grad():
            for pt, pc in zip(self.target_critics.parameters(), self.critics.parameters()):
                pt.mul_(1.0 - cfg.tau).add_(pc, alpha=cfg.tau)

        self.updates += 1
        self.sac_updates += 1
        return {
            "loss/critic": critic_loss.item(),
            "loss/actor": actor_loss.item(),
            "loss/alpha": alpha_loss.item(),
            "loss/bc": bc_loss.item(),
            "policy/entropy": float(entropy.mean()),
            "policy/alpha": self.alpha,
            "critic/q_mean": q_taken[0].mean().item(),
            "critic/target_mean": float(y.mean()),
        }

    # ------------------------------------------------------------------ imitation
    def _bc_loss(self, logits: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Cross-entropy to the expert, mean over labelled rows: to its label, or, with
        ``bc_soft_temperature`` > 0 on rows that carry ``expert_scores``, to the soft target."""
        expert_action = batch["expert_action"]
        labelled = expert_action >= 0
        if not bool(labelled.any()):
            return torch.zeros(())
        target = F.one_hot(expert_action.clamp(min=0), logits.shape[-1]).to(logits.dtype)
        scores = batch.get("expert_scores")
        if self.cfg.bc_soft_temperature > 0 and scores is not None:
            soft = soft_targets(scores, self.cfg.bc_soft_temperature)
            has = torch.isfinite(scores).any(-1, keepdim=True)
            target = torch.where(has, soft, target)
        _, logp = masked_log_softmax(logits)
        # 0 * log 0 on masked slots: the target is 0 there and the logit finite, so no NaN.
        return -(target * logp).sum(-1)[labelled].mean()

    def bc_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One cross-entropy step towards the expert's actions (DAgger labels)."""
        logits = self.policy(*policy_inputs(batch, "obs"), form=self.cfg.attention, **policy_kwargs(batch, "obs"))
        loss = self._bc_loss(logits, batch)
        self.bc_opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.cfg.grad_clip)
        self.bc_opt.step()
        self.updates += 1
        labelled = batch["expert_action"] >= 0
        acc = ((logits.argmax(-1)[labelled] == batch["expert_action"][labelled]).float().mean()
               if bool(labelled.any()) else torch.zeros(()))
        p, logp = masked_log_softmax(logits.detach())
        return {"loss/bc": loss.item(), "bc/accuracy": float(acc), "policy/entropy": float(-(p * logp).sum(-1).mean())}

    # ------------------------------------------------------------------ checkpoint state
    def state_dict(self) -> dict:
        return {
            "policy": self.policy.state_dict(),
            "critics": self.critics.state_dict(),
            "target_critics": self.target_critics.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "bc_opt": self.bc_opt.state_dict(),
            "updates": self.updates,
            "sac_updates": self.sac_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.policy.load_state_dict(state["policy"])
        self.critics.load_state_dict(state["critics"])
        self.target_critics.load_state_dict(state["target_critics"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.bc_opt.load_state_dict(state["bc_opt"])
        self.updates = int(state["updates"])
        self.sac_updates = int(state.get("sac_updates", 0))  # checkpoints from before the critic warm-up have none
        # The config is the source of truth for learning rates (a resumed run may lower them).
        for opt, lr in ((self.actor_opt, self.cfg.lr_actor), (self.critic_opt, self.cfg.lr_critic),
                        (self.alpha_opt, self.cfg.lr_alpha), (self.bc_opt, self.cfg.lr_bc)):
            for group in opt.param_groups:
                group["lr"] = lr
