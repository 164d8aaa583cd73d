"""The privileged, attentive critic: Q(s, a_i, a_-i) for every neighbour slot of agent i.

Same encoder design as the policy, but over the *ground-truth* graph
(``world.observe_privileged()``). The agent's current node first attends to the
other agents' (current node, next node) pairs (MAAC style: who is where and where
they are going), then to all nodes, and the result, concatenated with each neighbour
slot's node embedding, is mapped by a feed-forward layer to one Q per slot.

Batch fields (privileged graph indices): ``features, neighbors, node_mask, current``
as for the policy, plus ``others_current`` / ``others_next`` int64 (B, M) and
``others_mask`` bool (B, M) (M = team size - 1, padded for smaller teams).
"""

from __future__ import annotations

import torch
from torch import nn

from viper_sim.planners.policy_net import (
    CurrentNodeDecoder,
    GraphEncoder,
    MultiHeadAttention,
    PolicyNetConfig,
    gather_nodes,
)


class CriticNet(nn.Module):
    def __init__(self, cfg: PolicyNetConfig | None = None):
        super().__init__()
        self.cfg = cfg or PolicyNetConfig()
        d = self.cfg.embed_dim
        self.encoder = GraphEncoder(self.cfg)
        self.pair = nn.Linear(2 * d, d)  # (other's current, other's next) -> one key/value
        self.norm_team = nn.LayerNorm(d)
        self.team_attn = MultiHeadAttention(d, self.cfg.n_heads)
        self.decoder = CurrentNodeDecoder(self.cfg)
        self.q_head = nn.Sequential(nn.Linear(2 * d, d), nn.ReLU(), nn.Linear(d, 1))

    def forward(self, features, neighbors, node_mask, current, others_current, others_next, others_mask,
                form: str | None = None):
        enc = self.encoder(features, neighbors, node_mask, form)
        B = enc.shape[0]
        hc = gather_nodes(enc, current.view(B, 1)).squeeze(1)
        if others_current.shape[1] > 0:
            pairs = torch.cat([gather_nodes(enc, others_current), gather_nodes(enc, others_next)], dim=-1)
            hc = hc + self.team_attn.cross(self.norm_team(hc), self.pair(pairs), others_mask)
        hc = self.decoder(hc, enc, node_mask)
        slots = gather_nodes(neighbors, current.view(B, 1)).squeeze(1)  # (B, S)
        h_slots = gather_nodes(enc, slots.clamp(min=0))
        q = self.q_head(torch.cat([hc.unsqueeze(1).expand_as(h_slots), h_slots], dim=-1)).squeeze(-1)
        # Slots without an edge are never chosen; give them a constant so nothing leaks from them.
        return q.masked_fill(slots < 0, 0.0)


def critic_inputs(batch: dict[str, torch.Tensor], prefix: str = "priv") -> tuple[torch.Tensor, ...]:
    """Pick the critic's positional inputs out of a replay batch (``prefix`` 'next_priv' for s')."""
    keys = ("features", "neighbors", "node_mask", "current", "others_current", "others_next", "others_mask")
    return tuple(batch[f"{prefix}_{k}"] for k in keys)


__all__ = ["CriticNet", "critic_inputs"]
