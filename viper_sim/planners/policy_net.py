"""The graph-attention policy network (ViPER-style), shared by all agents.

Inputs are padded batches of graphs (see :func:`collate_observations`):

- ``features``  float32 (B, N, 8): node features of the world contract
- ``neighbors`` int64 (B, N, 25): neighbour slots (indices into N), -1 where there is no edge
- ``node_mask`` bool (B, N): True for real nodes, False for padding (graphs of different N)
- ``current``   int64 (B,): index of the agent's node

Architecture: node embedding (8 -> d); an encoder of pre-LayerNorm masked
self-attention layers in which each node attends only to its graph neighbours (the
25 slots, itself included); a decoder in which the agent's current node attends to
all nodes; and a single-head pointer over the current node's neighbour slots whose
scores are the policy logits. Padding slots get ``MASKED_LOGIT`` so they receive
exactly zero probability, and a node with k neighbours gets exactly k actions.

Neighbour attention is computed by *gathering* the (N, 25) neighbour lists
(O(N * 25)); the dense masked form (O(N^2)) gives the same outputs and is kept as the
reference (``attention: dense``).

Where the agent-specific features enter (``agent_features``):

- ``"encoder"`` (the paper's layout): all 8 features of the agent's own observation are
  embedded, so every agent of a team runs its own encoder.
- ``"decoder"`` (team-shared encoder): the encoder sees only the 4 columns that are the
  same for the whole team (utility, uncovered utility, cleared, counterfactual; see
  ``pursuit.observation.TEAM_COLUMNS``) and, having no coordinates, learns one attention
  bias per lattice direction (neighbour slot) and head, shared by all layers (as T5
  shares its relative-position bias). The agent's own columns (dx, dy, guidepost, other
  agents) are embedded and added to the encoder's output before the decoder. One team
  decision then runs the encoder once (``graph_of``) instead of once per agent: the
  same probabilities, a fraction of the time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from viper_sim.errors import ConfigError

# the choices are defined in planners/choices.py (torch-free, for the command line); read here too
from viper_sim.planners.choices import ATTENTION_FORMS as ATTENTION_FORMS
from viper_sim.planners.choices import AgentFeatures, AttentionForm
from viper_sim.pursuit.graph import N_SLOTS, STAY_SLOT
from viper_sim.pursuit.observation import AGENT_COLUMNS, N_FEATURES, TEAM_COLUMNS
from viper_sim.typed_config import Checked, bounds, from_dict, to_dict

# Finite instead of -inf: softmax still gives exactly 0.0, and 0 * log(0)-style terms stay finite.
MASKED_LOGIT = -1e9
POINTER_CLIP = 10.0  # logits = C * tanh(score), as in attention-model pointers: keeps early training sane


@dataclass(frozen=True)
class PolicyNetConfig(Checked):
    """Sizes of the policy (and critic) network. Defaults are the paper's (about 1.45 M parameters)."""

    WHAT = "network"

    embed_dim: int = field(default=128, metadata=bounds(1, 4096))
    n_layers: int = field(default=6, metadata=bounds(0, 64))
    n_heads: int = field(default=4, metadata=bounds(1, 64))
    ff_dim: int = field(default=512, metadata=bounds(1, 16384))
    n_features: int = field(default=N_FEATURES, metadata=bounds(1, 1024))
    attention: AttentionForm = "gather"
    agent_features: AgentFeatures = "encoder"

    def __post_init__(self) -> None:
        super().__post_init__()  # the bounds and choices above
        if self.embed_dim % self.n_heads:
            raise ConfigError(f"embed_dim ({self.embed_dim}) must be divisible by n_heads ({self.n_heads}).")
        if self.agent_features == "decoder" and self.n_features != N_FEATURES:
            raise ConfigError(f"agent_features 'decoder' needs the world's {N_FEATURES} features, "
                              f"got n_features {self.n_features}.")

    @property
    def team_encoder(self) -> bool:
        """True when one encoder pass can serve the whole team (``agent_features: decoder``)."""
        return self.agent_features == "decoder"

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "network") -> "PolicyNetConfig":
        """Through :func:`viper_sim.typed_config.from_dict`: unknown keys and wrong types name ``where.field``."""
        return from_dict(cls, d, where)

    def to_dict(self) -> dict:
        return to_dict(self)


# ----------------------------------------------------------------------------- attention


def _split_heads(x: torch.Tensor, n_heads: int) -> torch.Tensor:
    return x.reshape(*x.shape[:-1], n_heads, x.shape[-1] // n_heads)


def gather_nodes(h: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """h (B, N, D), index (B, ...) of node indices in [0, N) -> (B, ..., D)."""
    B, N, D = h.shape
    offset = (torch.arange(B, device=index.device) * N).view(B, *([1] * (index.dim() - 1)))
    # index_select on the flattened batch is several times faster than torch.gather here.
    out = h.reshape(B * N, D).index_select(0, (index + offset).reshape(-1))
    return out.reshape(*index.shape, D)


def neighbour_attention_gather(q, k, v, neighbors, n_heads: int, scale: float, slot_bias=None):
    """Each node attends to its neighbour slots. q, k, v (B, N, d); neighbors (B, N, S);
    slot_bias None or (B, N, S, H) added to the scores (see GraphEncoder)."""
    B, N, d = q.shape
    valid = neighbors >= 0
    idx = neighbors.clamp(min=0)
    kg = _split_heads(gather_nodes(k, idx), n_heads)  # (B, N, S, H, dh)
    vg = _split_heads(gather_nodes(v, idx), n_heads)
    qh = _split_heads(q, n_heads).unsqueeze(2)  # (B, N, 1, H, dh)
    # Broadcast multiply + sum: much faster on CPU than einsum's tiny batched matmuls.
    scores = (qh * kg).sum(-1) * scale  # (B, N, S, H)
    if slot_bias is not None:
        scores = scores + slot_bias
    scores = scores.masked_fill(~valid.unsqueeze(-1), MASKED_LOGIT)
    w = torch.softmax(scores, dim=2)
    out = (w.unsqueeze(-1) * vg).sum(2)  # (B, N, H, dh)
    return out.reshape(B, N, d)


def compact_neighbors(neighbors: torch.Tensor, return_slots: bool = False):
    """Move valid slots first and drop the columns that are padding in every row.

    Attention over a node's neighbours does not depend on slot order, so the encoder
    may use this shorter list (corridor nodes have far fewer than 25 edges). With
    ``return_slots`` also the original slot of every kept column (for the slot bias).
    """
    valid = neighbors >= 0
    order = torch.argsort((~valid).to(torch.int8), dim=-1, stable=True)
    k_max = max(int(valid.sum(-1).max()), 1)
    out = torch.gather(neighbors, -1, order[..., :k_max])
    return (out, order[..., :k_max]) if return_slots else out


def slot_matrix(neighbors: torch.Tensor, n_nodes: int) -> torch.Tensor:
    """(B, N, S) neighbour slots -> (B, N, N) int64: the slot through which row reaches
    column, S where there is no edge (the dense form's view of the slot bias)."""
    B, N, S = neighbors.shape
    out = torch.full((B, N, n_nodes + 1), S, dtype=torch.int64, device=neighbors.device)
    idx = torch.where(neighbors >= 0, neighbors, torch.full_like(neighbors, n_nodes))
    out.scatter_(2, idx, torch.arange(S, device=neighbors.device).expand(B, N, S).contiguous())
    return out[..., :n_nodes]


def adjacency_from_neighbors(neighbors: torch.Tensor, n_nodes: int) -> torch.Tensor:
    """(B, N, S) neighbour slots -> (B, N, N) bool adjacency (row attends to column)."""
    B, N, S = neighbors.shape
    adj = torch.zeros(B, N, n_nodes + 1, dtype=torch.bool, device=neighbors.device)
    idx = torch.where(neighbors >= 0, neighbors, torch.full_like(neighbors, n_nodes))  # -1 -> dump column
    adj.scatter_(2, idx, True)
    return adj[..., :n_nodes]


def neighbour_attention_dense(q, k, v, adjacency, n_heads: int, scale: float):
    """Reference form: full (N x N) attention, ``adjacency`` (B, 1, N, N) an additive mask
    (0 on edges, MASKED_LOGIT elsewhere) or a bool mask (True on edges).

    Uses the fused scaled_dot_product_attention kernel (about 2x faster than spelling it
    out on CPU); its scale is 1/sqrt(d_head), the same as ``scale``.
    """
    B, N, d = q.shape
    qh = _split_heads(q, n_heads).transpose(1, 2)  # (B, H, N, dh)
    kh = _split_heads(k, n_heads).transpose(1, 2)
    vh = _split_heads(v, n_heads).transpose(1, 2)
    out = F.scaled_dot_product_attention(qh, kh, vh, attn_mask=adjacency, scale=scale)
    return out.transpose(1, 2).reshape(B, N, d)


DENSE_AUTO_MAX_NODES = 512


def resolve_form(form: str, n_nodes: int) -> str:
    """'auto': dense masked attention for small padded graphs (its backward is plain matrix
    products, about 2x faster to train on CPU), gathering beyond DENSE_AUTO_MAX_NODES
    nodes where N^2 memory would dominate. Both forms give the same outputs."""
    if form == "auto":
        return "dense" if n_nodes <= DENSE_AUTO_MAX_NODES else "gather"
    return form


class MultiHeadAttention(nn.Module):
    """Projections around the two neighbour-attention forms, plus a masked cross-attention."""

    def __init__(self, d: int, n_heads: int):
        super().__init__()
        self.n_heads = n_heads
        self.scale = 1.0 / math.sqrt(d // n_heads)
        self.wq = nn.Linear(d, d, bias=False)
        self.wk = nn.Linear(d, d, bias=False)
        self.wv = nn.Linear(d, d, bias=False)
        self.wo = nn.Linear(d, d)

    def neighbours(self, h: torch.Tensor, graph, form: str) -> torch.Tensor:
        """graph: (neighbour slots (B, N, S), slot bias (B, N, S, H) or None) for 'gather';
        additive mask (B, 1 or H, N, N) for 'dense'."""
        if form == "gather":
            nbrs, bias = graph
            return self.wo(neighbour_attention_gather(self.wq(h), self.wk(h), self.wv(h), nbrs, self.n_heads,
                                                      self.scale, bias))
        return self.wo(neighbour_attention_dense(self.wq(h), self.wk(h), self.wv(h), graph, self.n_heads, self.scale))

    def cross(self, query: torch.Tensor, keys: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        """query (B, d) attends to keys (B, M, d) where key_mask (B, M) is True. Rows with no key give 0."""
        B, M, d = keys.shape
        qh = _split_heads(self.wq(query), self.n_heads)  # (B, H, dh)
        kh = _split_heads(self.wk(keys), self.n_heads)  # (B, M, H, dh)
        vh = _split_heads(self.wv(keys), self.n_heads)
        scores = torch.einsum("bhd,bmhd->bhm", qh, kh) * self.scale
        scores = scores.masked_fill(~key_mask.unsqueeze(1), MASKED_LOGIT)
        w = torch.softmax(scores, dim=-1) * key_mask.unsqueeze(1).to(scores.dtype)
        out = torch.einsum("bhm,bmhd->bhd", w, vh).reshape(B, d)
        return self.wo(out)


class FeedForward(nn.Sequential):
    def __init__(self, d: int, ff: int):
        super().__init__(nn.Linear(d, ff), nn.ReLU(), nn.Linear(ff, d))


class EncoderLayer(nn.Module):
    """Pre-LayerNorm ("identity map reordering") masked self-attention + feed-forward."""

    def __init__(self, cfg: PolicyNetConfig):
        super().__init__()
        self.norm1 = nn.LayerNorm(cfg.embed_dim)
        self.attn = MultiHeadAttention(cfg.embed_dim, cfg.n_heads)
        self.norm2 = nn.LayerNorm(cfg.embed_dim)
        self.ff = FeedForward(cfg.embed_dim, cfg.ff_dim)

    def forward(self, h, graph, form):
        h = h + self.attn.neighbours(self.norm1(h), graph, form)
        return h + self.ff(self.norm2(h))


class GraphEncoder(nn.Module):
    """Node embedding + stacked neighbour-attention layers; shared design of policy and critic."""

    def __init__(self, cfg: PolicyNetConfig):
        super().__init__()
        self.cfg = cfg
        self.embed = nn.Linear(len(TEAM_COLUMNS) if cfg.team_encoder else cfg.n_features, cfg.embed_dim)
        # Team-shared encoder: no coordinates in its input, so direction comes from a learned
        # bias per (head, neighbour slot), one table for all layers.
        self.slot_bias = nn.Parameter(torch.zeros(cfg.n_heads, N_SLOTS)) if cfg.team_encoder else None
        self.layers = nn.ModuleList([EncoderLayer(cfg) for _ in range(cfg.n_layers)])
        self.norm = nn.LayerNorm(cfg.embed_dim)

    def forward(self, features, neighbors, node_mask, form: str | None = None):
        form = resolve_form(form or self.cfg.attention, features.shape[1])
        if self.cfg.team_encoder:
            features = features[..., list(TEAM_COLUMNS)]
        if form == "gather":
            nbrs, slots = neighbors, None
            if not (torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()):
                # data-dependent width: skipped when exporting
                nbrs, slots = compact_neighbors(neighbors, return_slots=True)
            bias = None
            if self.slot_bias is not None:
                table = self.slot_bias.t()  # (S, H)
                bias = table.expand(*nbrs.shape, -1) if slots is None else table[slots]
            graph = (nbrs, bias)
        else:
            N = features.shape[1]
            if self.slot_bias is None:
                # Additive mask, built once for all layers (a bool mask would be converted in every layer).
                adj = adjacency_from_neighbors(neighbors, N).unsqueeze(1)
                graph = (torch.zeros(adj.shape, dtype=features.dtype, device=features.device)
                         .masked_fill(~adj, MASKED_LOGIT))
            else:
                H, B = self.cfg.n_heads, features.shape[0]
                masked = torch.full((H, 1), MASKED_LOGIT, dtype=features.dtype, device=features.device)
                table = torch.cat([self.slot_bias, masked], dim=1).reshape(-1)  # (H * (S + 1)): slot S = no edge
                # One flat index_select (about 3x faster on CPU than advanced indexing here).
                head_offset = (torch.arange(H, device=features.device) * (N_SLOTS + 1)).view(1, H, 1, 1)
                index = slot_matrix(neighbors, N).unsqueeze(1) + head_offset  # (B, H, N, N)
                graph = table.index_select(0, index.reshape(-1)).view(B, H, N, N)
        h = self.embed(features)
        for layer in self.layers:
            h = layer(h, graph, form)
        # Padding nodes carry garbage-free zeros so nothing downstream can depend on them.
        return self.norm(h) * node_mask.unsqueeze(-1).to(h.dtype)


class CurrentNodeDecoder(nn.Module):
    """The agent's current node attends to all (real) nodes, then a feed-forward (pre-LN)."""

    def __init__(self, cfg: PolicyNetConfig):
        super().__init__()
        d = cfg.embed_dim
        self.norm_q = nn.LayerNorm(d)
        self.attn = MultiHeadAttention(d, cfg.n_heads)
        self.norm_ff = nn.LayerNorm(d)
        self.ff = FeedForward(d, cfg.ff_dim)

    def forward(self, hc, enc, node_mask):
        hc = hc + self.attn.cross(self.norm_q(hc), enc, node_mask)
        return hc + self.ff(self.norm_ff(hc))


class Pointer(nn.Module):
    """Single-head attention whose (clipped) scores over the neighbour slots are the logits."""

    def __init__(self, d: int):
        super().__init__()
        self.wq = nn.Linear(d, d, bias=False)
        self.wk = nn.Linear(d, d, bias=False)
        self.scale = 1.0 / math.sqrt(d)

    def forward(self, hc, h_slots, slot_mask):
        score = torch.einsum("bd,bsd->bs", self.wq(hc), self.wk(h_slots)) * self.scale
        logits = POINTER_CLIP * torch.tanh(score)
        return logits.masked_fill(~slot_mask, MASKED_LOGIT)


class PolicyNet(nn.Module):
    """Observation graph -> logits over the 25 neighbour slots of the agent's current node."""

    def __init__(self, cfg: PolicyNetConfig | None = None):
        super().__init__()
        self.cfg = cfg or PolicyNetConfig()
        self.encoder = GraphEncoder(self.cfg)
        if self.cfg.team_encoder:
            self.agent_embed = nn.Linear(len(AGENT_COLUMNS), self.cfg.embed_dim)
            self.agent_norm = nn.LayerNorm(self.cfg.embed_dim)
        self.decoder = CurrentNodeDecoder(self.cfg)
        self.pointer = Pointer(self.cfg.embed_dim)

    def forward(self, features, neighbors, node_mask, current, form: str | None = None,
                graph_of: torch.Tensor | None = None):
        """``graph_of`` (B,) int64, team-shared encoder only: row r's encoder input (neighbours,
        mask, team columns) equals row ``graph_of[r]``'s, so the encoder runs once per distinct
        graph (zeros for one team's decision). The caller guarantees the equality
        (``same_team_graph``, ``encoder_groups``); without it every row is encoded."""
        B = features.shape[0]
        if graph_of is not None and self.cfg.team_encoder:
            reps, inverse = torch.unique(graph_of, return_inverse=True)
            enc = self.encoder(features[reps], neighbors[reps], node_mask[reps], form)[inverse]
        else:
            enc = self.encoder(features, neighbors, node_mask, form)
        if self.cfg.team_encoder:
            agent = self.agent_embed(features[..., list(AGENT_COLUMNS)])
            enc = self.agent_norm(enc + agent) * node_mask.unsqueeze(-1).to(enc.dtype)
        hc = gather_nodes(enc, current.view(B, 1)).squeeze(1)  # (B, d)
        hc = self.decoder(hc, enc, node_mask)
        slots = gather_nodes(neighbors, current.view(B, 1)).squeeze(1)  # (B, S) neighbour slots of the current node
        slot_mask = slots >= 0
        h_slots = gather_nodes(enc, slots.clamp(min=0))
        return self.pointer(hc, h_slots, slot_mask)

    def probs(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.softmax(self(batch["features"], batch["neighbors"], batch["node_mask"], batch["current"]), dim=-1)


def encoder_input_key(features: np.ndarray, neighbors: np.ndarray) -> tuple:
    """What a team-shared encoder reads of one graph (neighbour lists and team columns), as
    a hashable key: rows with equal keys get equal encoder outputs."""
    nb = np.asarray(neighbors)
    return (nb.shape, np.ascontiguousarray(nb, dtype=np.int16).tobytes(),
            np.ascontiguousarray(np.asarray(features)[:, list(TEAM_COLUMNS)], dtype=np.float32).tobytes())


def encoder_groups(graphs: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """(features, neighbors) per row -> (B,) int64: for each row the first row with the same
    encoder input (``encoder_input_key``), to pass as ``PolicyNet(..., graph_of=...)``.
    Compares contents, so it holds for any batch."""
    first: dict[tuple, int] = {}
    out = np.empty(len(graphs), np.int64)
    for r, (f, nb) in enumerate(graphs):
        out[r] = first.setdefault(encoder_input_key(f, nb), r)
    return out


def same_team_graph(observations: Sequence) -> bool:
    """True when the observations are one team's view of one graph (the world's are, unless
    a caller builds its own): the encoder pass of a team-shared encoder may be shared."""
    return bool((encoder_groups([(o.features, o.neighbors) for o in observations]) == 0).all())


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# ----------------------------------------------------------------------------- batching


def pad_graphs(graphs: Sequence[tuple[np.ndarray, np.ndarray]], n_pad: int | None = None):
    """Pad (features (N_i, F), neighbors (N_i, S)) graphs to one (B, N, .) batch.

    Padding nodes get zero features, node_mask False, and a self-loop in the stay slot so
    their (ignored) attention rows stay well defined.
    """
    n_max = max(int(f.shape[0]) for f, _ in graphs)
    N = n_max if n_pad is None else int(n_pad)
    if N < n_max:
        raise ValueError(f"n_pad={N} is smaller than the largest graph ({n_max} nodes).")
    B = len(graphs)
    F = graphs[0][0].shape[1]
    feats = np.zeros((B, N, F), np.float32)
    nbrs = np.full((B, N, N_SLOTS), -1, np.int64)
    nbrs[:, :, STAY_SLOT] = np.arange(N)
    mask = np.zeros((B, N), bool)
    for b, (f, nb) in enumerate(graphs):
        n = f.shape[0]
        feats[b, :n] = f
        nbrs[b, :n] = nb
        mask[b, :n] = True
    return feats, nbrs, mask


def collate_observations(observations: Sequence, n_pad: int | None = None) -> dict[str, torch.Tensor]:
    """World-contract ``Observation`` objects -> the network's padded tensor batch."""
    feats, nbrs, mask = pad_graphs([(np.asarray(o.features), np.asarray(o.neighbors)) for o in observations], n_pad)
    return {
        "features": torch.from_numpy(feats),
        "neighbors": torch.from_numpy(nbrs),
        "node_mask": torch.from_numpy(mask),
        "current": torch.tensor([int(o.current) for o in observations], dtype=torch.int64),
    }
