"""The policy network (planners/policy_net.py) against a plain-numpy reference written from its
docstring, small pieces worked out by hand, and the symmetries the architecture must have.

The reference forward pass (float64, one unpadded graph at a time, loops over nodes, heads and
slots) is the architecture as policy_net.py's docstring describes it:

- embed the node features (all 8, or only the team columns for the team-shared encoder);
- each encoder layer, pre-LayerNorm: h += Wo . attention(LN1(h)) where node i attends to the nodes in
  its valid neighbour slots (itself included) with scores q_i . k_j / sqrt(d_head) per head (plus the
  learned per-(head, slot) bias for the team encoder), then h += FF(LN2(h)), FF = W2 relu(W1 x);
- a final LayerNorm; for the team encoder, the agent columns' embedding is added and normed again;
- the decoder: the current node attends to every real node (pre-LN), then a feed-forward (pre-LN);
- the pointer: logit of slot s = 10 tanh(q . k_s / sqrt(d)) for the node in slot s of the current
  node, MASKED_LOGIT (-1e9) where that slot has no edge.

The network's own parameters are read into the reference; the arithmetic is not.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from policy_synthetic import FakeObservation, lattice_graph

from viper_sim.errors import ConfigError
from viper_sim.planners.policy_net import (
    MASKED_LOGIT,
    MultiHeadAttention,
    Pointer,
    PolicyNet,
    PolicyNetConfig,
    adjacency_from_neighbors,
    collate_observations,
    compact_neighbors,
    gather_nodes,
    neighbour_attention_dense,
    neighbour_attention_gather,
    pad_graphs,
    slot_matrix,
)
from viper_sim.pursuit.observation import AGENT_COLUMNS, TEAM_COLUMNS

pytestmark = pytest.mark.usefixtures("one_torch_thread")

PAPER = PolicyNetConfig(embed_dim=8, n_layers=2, n_heads=2, ff_dim=12)
TEAM = PolicyNetConfig(embed_dim=8, n_layers=2, n_heads=2, ff_dim=12, agent_features="decoder")


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().double().numpy()


def _ln(x, norm):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + norm.eps) * _np(norm.weight) + _np(norm.bias)


def _lin(x, lin):
    y = x @ _np(lin.weight).T
    return y + _np(lin.bias) if lin.bias is not None else y


def _ff(x, ff):
    return _lin(np.maximum(_lin(x, ff[0]), 0.0), ff[2])


def _softmax(s):
    e = np.exp(s - s.max())
    return e / e.sum()


def reference_logits(net: PolicyNet, f: np.ndarray, nb: np.ndarray, current: int) -> np.ndarray:
    cfg = net.cfg
    d, H = cfg.embed_dim, cfg.n_heads
    dh = d // H
    f = np.asarray(f, np.float64)
    n = len(f)
    x = f[:, list(TEAM_COLUMNS)] if cfg.team_encoder else f
    enc_mod = net.encoder
    h = _lin(x, enc_mod.embed)
    bias = _np(enc_mod.slot_bias) if enc_mod.slot_bias is not None else np.zeros((H, 25))
    for layer in enc_mod.layers:
        z = _ln(h, layer.norm1)
        q, k, v = _lin(z, layer.attn.wq), _lin(z, layer.attn.wk), _lin(z, layer.attn.wv)
        out = np.zeros_like(h)
        for i in range(n):
            slots = [s for s in range(25) if nb[i, s] >= 0]
            for hh in range(H):
                part = slice(hh * dh, (hh + 1) * dh)
                scores = np.array([q[i, part] @ k[nb[i, s], part] / math.sqrt(dh) + bias[hh, s] for s in slots])
                w = _softmax(scores)
                out[i, part] = sum(wi * v[nb[i, s], part] for wi, s in zip(w, slots))
        h = h + _lin(out, layer.attn.wo)
        h = h + _ff(_ln(h, layer.norm2), layer.ff)
    enc = _ln(h, enc_mod.norm)
    if cfg.team_encoder:
        enc = _ln(enc + _lin(f[:, list(AGENT_COLUMNS)], net.agent_embed), net.agent_norm)
    dec = net.decoder
    hc = enc[current]
    z = _ln(hc, dec.norm_q)
    q, k, v = _lin(z, dec.attn.wq), _lin(enc, dec.attn.wk), _lin(enc, dec.attn.wv)
    out = np.zeros(d)
    for hh in range(H):
        part = slice(hh * dh, (hh + 1) * dh)
        w = _softmax(k[:, part] @ q[part] / math.sqrt(dh))
        out[part] = w @ v[:, part]
    hc = hc + _lin(out, dec.attn.wo)
    hc = hc + _ff(_ln(hc, dec.norm_ff), dec.ff)
    qp = _lin(hc, net.pointer.wq)
    logits = np.full(25, MASKED_LOGIT)
    for s in range(25):
        j = nb[current, s]
        if j >= 0:
            logits[s] = 10.0 * math.tanh(qp @ _lin(enc[j], net.pointer.wk) / math.sqrt(d))
    return logits


def _net(cfg: PolicyNetConfig, seed: int) -> PolicyNet:
    torch.manual_seed(seed)
    net = PolicyNet(cfg).eval()
    with torch.no_grad():  # every parameter away from its initial value (LayerNorm 1 / 0, slot bias 0)
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.3)
        net.pointer.wq.weight.mul_(0.2)  # keep the pointer's tanh off its +-10 plateau, where slots look alike
    return net


GRAPHS = [lattice_graph(3, 4, seed=1, keep=0.6), lattice_graph(4, 4, seed=2, keep=0.9), lattice_graph(2, 3, seed=3)]


@pytest.mark.parametrize("form", ["gather", "dense"])
@pytest.mark.parametrize("cfg", [PAPER, TEAM], ids=["paper_layout", "team_encoder"])
def test_the_network_computes_what_its_docstring_describes(cfg, form):
    net = _net(cfg, 11)
    currents = [2, 5, 1]
    obs = [FakeObservation(f, nb, c) for (f, nb, _), c in zip(GRAPHS, currents)]
    b = collate_observations(obs)
    with torch.no_grad():
        got = net(b["features"], b["neighbors"], b["node_mask"], b["current"], form=form).double().numpy()
        probs = net.probs(b).double().numpy()
    for r, ((f, nb, _), c) in enumerate(zip(GRAPHS, currents)):
        want = reference_logits(net, f, nb, c)
        valid = nb[c] >= 0
        np.testing.assert_allclose(got[r][valid], want[valid], atol=2e-4, rtol=1e-4)
        assert np.all(got[r][~valid] == MASKED_LOGIT)
        e = np.exp(want[valid] - want[valid].max())
        np.testing.assert_allclose(probs[r][valid], e / e.sum(), atol=1e-5)
        assert np.all(probs[r][~valid] == 0.0)
        assert np.ptp(want[valid]) > 0.05  # the slots really differ, so a swapped slot would show


@pytest.mark.parametrize("cfg", [PAPER, TEAM], ids=["paper_layout", "team_encoder"])
def test_no_encoder_layers_is_embedding_and_norms_only(cfg):
    small = PolicyNetConfig(embed_dim=8, n_layers=0, n_heads=2, ff_dim=12, agent_features=cfg.agent_features)
    net = _net(small, 12)
    f, nb, _ = GRAPHS[0]
    b = collate_observations([FakeObservation(f, nb, 4)])
    with torch.no_grad():
        got = net(b["features"], b["neighbors"], b["node_mask"], b["current"])[0].double().numpy()
    want = reference_logits(net, f, nb, 4)
    valid = nb[4] >= 0
    np.testing.assert_allclose(got[valid], want[valid], atol=2e-4)


def _permuted(f, nb, current, perm):
    """Node i becomes node perm[i]; slots (directions) stay."""
    n = len(f)
    f2 = np.zeros_like(f)
    nb2 = -np.ones_like(nb)
    f2[perm] = f
    nb2[perm] = np.where(nb >= 0, perm[np.clip(nb, 0, n - 1)], -1)
    return f2, nb2, int(perm[current])


@pytest.mark.parametrize("form", ["gather", "dense"])
@pytest.mark.parametrize("cfg", [PAPER, TEAM], ids=["paper_layout", "team_encoder"])
def test_renumbering_the_nodes_changes_no_logit(cfg, form):
    net = _net(cfg, 13)
    f, nb, _ = GRAPHS[1]
    perm = np.random.default_rng(0).permutation(len(f))
    f2, nb2, c2 = _permuted(f, nb, 6, perm)
    a = collate_observations([FakeObservation(f, nb, 6)])
    b = collate_observations([FakeObservation(f2, nb2, c2)])
    with torch.no_grad():
        la = net(a["features"], a["neighbors"], a["node_mask"], a["current"], form=form)
        lb = net(b["features"], b["neighbors"], b["node_mask"], b["current"], form=form)
    torch.testing.assert_close(la, lb, atol=1e-5, rtol=1e-5)


def test_reordering_the_batch_reorders_the_outputs_and_graph_of_shares_by_row():
    """Rows are independent: permuting the rows (agents, or graphs) permutes the logits. With the team
    encoder, graph_of naming for each row a row with the same encoder input gives the same logits."""
    net = _net(TEAM, 14)
    f, nb, _ = GRAPHS[1]
    g, gnb, _ = GRAPHS[0]
    rows = [FakeObservation(f, nb, 0), FakeObservation(g, gnb, 3), FakeObservation(f, nb, 7),
            FakeObservation(g, gnb, 1)]
    b = collate_observations(rows)
    args = (b["features"], b["neighbors"], b["node_mask"], b["current"])
    order = [2, 0, 3, 1]
    with torch.no_grad():
        each = net(*args)
        shared = net(*args, graph_of=torch.tensor([0, 1, 0, 1]))
        perm = net(*[a[order] for a in args])
    torch.testing.assert_close(shared, each, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(perm, each[order], atol=1e-5, rtol=1e-5)


# ----------------------------------------------------------------------------- pieces by hand


def test_gather_nodes_picks_each_rows_own_nodes():
    h = torch.tensor([[[0.0], [1.0], [2.0]], [[10.0], [11.0], [12.0]]])  # value = 10 * row + node
    idx = torch.tensor([[2, 0], [1, 1]])
    assert gather_nodes(h, idx)[..., 0].tolist() == [[2.0, 0.0], [11.0, 11.0]]


def test_slot_matrix_adjacency_and_compaction_by_hand():
    # node 0 reaches node 1 through slot 0 and itself through slot 2; node 1 reaches node 0 through slot 1
    nb = torch.tensor([[[1, -1, 0], [-1, 0, -1]]])
    assert slot_matrix(nb, 2)[0].tolist() == [[2, 0], [1, 3]]  # 3 = no edge
    assert adjacency_from_neighbors(nb, 2)[0].tolist() == [[True, True], [True, False]]
    comp, slots = compact_neighbors(nb, return_slots=True)
    assert comp[0].tolist() == [[1, 0], [0, -1]]
    assert slots[0].tolist() == [[0, 2], [1, 0]]
    assert compact_neighbors(nb)[0].tolist() == [[1, 0], [0, -1]]
    # a graph with no edge at all keeps one column
    assert compact_neighbors(torch.full((1, 2, 3), -1)).shape == (1, 2, 1)


def test_neighbour_attention_by_hand_in_both_forms():
    """Two nodes, d = 4, two heads (d_head 2, scale 1/sqrt 2). Node 0 attends to {0, 1}, node 1 to {1}.
    Head 0 of node 0: scores q.k = (1*1 + 0*0, 1*0 + 0*1) / sqrt 2 = (0.7071, 0) -> weights
    (0.6698, 0.3302), output 0.6698 v0 + 0.3302 v1. Node 1 sees only itself: its output is v1."""
    q = torch.tensor([[[1.0, 0.0, 0.0, 2.0], [0.5, 0.5, 0.5, 0.5]]])
    k = torch.tensor([[[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 1.0, 0.0]]])
    v = torch.tensor([[[1.0, 2.0, 3.0, 4.0], [-1.0, 0.0, 1.0, 0.0]]])
    nb = torch.tensor([[[0, 1, -1], [-1, 1, -1]]])
    s = 1 / math.sqrt(2)
    out = neighbour_attention_gather(q, k, v, nb, 2, s)
    w0 = np.exp([s, 0.0]) / np.exp([s, 0.0]).sum()  # head 0 of node 0
    w1 = np.exp([2 * s, 0.0]) / np.exp([2 * s, 0.0]).sum()  # head 1: q = (0, 2), k0 = (0, 1), k1 = (1, 0)
    want0 = np.concatenate([w0[0] * np.array([1.0, 2.0]) + w0[1] * np.array([-1.0, 0.0]),
                            w1[0] * np.array([3.0, 4.0]) + w1[1] * np.array([1.0, 0.0])])
    np.testing.assert_allclose(out[0, 0].numpy(), want0, atol=1e-6)
    np.testing.assert_allclose(out[0, 1].numpy(), [-1.0, 0.0, 1.0, 0.0], atol=1e-6)
    dense = neighbour_attention_dense(q, k, v, adjacency_from_neighbors(nb, 2).unsqueeze(1), 2, s)
    torch.testing.assert_close(dense, out, atol=1e-6, rtol=1e-6)
    # a slot bias of +inf-like size on head 0's slot 1 moves all of node 0's head-0 weight onto node 1
    bias = torch.zeros(1, 2, 3, 2)
    bias[0, 0, 1, 0] = 50.0
    out_b = neighbour_attention_gather(q, k, v, nb, 2, s, bias)
    np.testing.assert_allclose(out_b[0, 0, :2].numpy(), [-1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(out_b[0, 0, 2:].numpy(), want0[2:], atol=1e-6)


def _identity_attention(d: int, n_heads: int, out_bias=None) -> MultiHeadAttention:
    m = MultiHeadAttention(d, n_heads)
    with torch.no_grad():
        for lin in (m.wq, m.wk, m.wv, m.wo):
            lin.weight.copy_(torch.eye(d))
        m.wo.bias.copy_(torch.zeros(d) if out_bias is None else torch.tensor(out_bias))
    return m


def test_cross_attention_by_hand_and_rows_without_keys_give_the_output_bias():
    """One head, d = 2, identity projections: query (1, 0) over keys (1, 0), (0, 1), (5, 5) with the
    third masked out: scores (1, 0) / sqrt 2, output the weighted keys. A row with no key gives 0 before
    the output projection, i.e. exactly wo's bias."""
    m = _identity_attention(2, 1, out_bias=[0.5, -0.25])
    query = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    keys = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [5.0, 5.0]], [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]])
    mask = torch.tensor([[True, True, False], [False, False, False]])
    out = m.cross(query, keys, mask)
    w = np.exp([1 / math.sqrt(2), 0.0]) / np.exp([1 / math.sqrt(2), 0.0]).sum()
    np.testing.assert_allclose(out[0].detach().numpy(), [w[0] + 0.5, w[1] - 0.25], atol=1e-6)
    np.testing.assert_allclose(out[1].detach().numpy(), [0.5, -0.25], atol=1e-7)


def test_pointer_logits_by_hand():
    """Identity projections, d = 2: logit = 10 tanh(hc . h_s / sqrt 2); no edge: exactly MASKED_LOGIT."""
    p = Pointer(2)
    with torch.no_grad():
        p.wq.weight.copy_(torch.eye(2))
        p.wk.weight.copy_(torch.eye(2))
    hc = torch.tensor([[1.0, 2.0]])
    hs = torch.tensor([[[1.0, 0.0], [0.0, -1.0], [3.0, 3.0]]])
    out = p(hc, hs, torch.tensor([[True, True, False]]))[0].detach().numpy()
    np.testing.assert_allclose(out[:2], [10 * math.tanh(1 / math.sqrt(2)), 10 * math.tanh(-2 / math.sqrt(2))],
                               atol=1e-5)
    assert out[2] == MASKED_LOGIT


def test_pad_graphs_by_hand():
    f1 = np.ones((2, 3), np.float32)
    nb1 = np.array([[0, 1, -1], [1, -1, 0]])
    f2 = 2 * np.ones((1, 3), np.float32)
    nb2 = np.array([[-1, 0, -1]])
    # the graphs' own neighbour lists are 3 wide here; pad_graphs writes them into 25 slots
    nb1_25 = -np.ones((2, 25), np.int64)
    nb1_25[:, :3] = nb1
    nb2_25 = -np.ones((1, 25), np.int64)
    nb2_25[:, :3] = nb2
    feats, nbrs, mask = pad_graphs([(f1, nb1_25), (f2, nb2_25)], n_pad=3)
    assert feats.shape == (2, 3, 3) and nbrs.shape == (2, 3, 25) and mask.shape == (2, 3)
    assert mask.tolist() == [[True, True, False], [True, False, False]]
    assert feats[0, :2].tolist() == f1.tolist() and not feats[0, 2].any() and not feats[1, 1:].any()
    assert nbrs[0, :2].tolist() == nb1_25.tolist()
    # padding nodes: a self-loop in the stay slot and nothing else
    for b, i in ((0, 2), (1, 1), (1, 2)):
        assert np.flatnonzero(nbrs[b, i] >= 0).tolist() == [12] and nbrs[b, i, 12] == i
    f, n, m = pad_graphs([(f1, nb1_25)])
    assert f.shape == (1, 2, 3) and m.all()
    pad_graphs([(f1, nb1_25)], n_pad=2)  # exactly the largest graph is allowed


def test_collate_observations_keeps_each_rows_current_node():
    obs = [FakeObservation(f, nb, c) for (f, nb, _), c in zip(GRAPHS, [3, 0, 2])]
    b = collate_observations(obs)
    assert b["current"].dtype == torch.int64 and b["current"].tolist() == [3, 0, 2]
    assert b["features"].dtype == torch.float32 and b["node_mask"].dtype == torch.bool
    assert b["node_mask"].sum(1).tolist() == [len(f) for f, _, _ in GRAPHS]
    assert b["features"].shape[1] == max(len(f) for f, _, _ in GRAPHS)
    assert collate_observations(obs, n_pad=40)["features"].shape == (3, 40, 8)


def test_encoder_zeroes_padding_nodes():
    net = _net(PAPER, 15)
    b = collate_observations([FakeObservation(f, nb, 0) for f, nb, _ in GRAPHS[:2]], n_pad=20)
    with torch.no_grad():
        for form in ("gather", "dense"):
            e = net.encoder(b["features"], b["neighbors"], b["node_mask"], form=form)
            assert torch.all(e[~b["node_mask"]] == 0.0) and e[b["node_mask"]].abs().sum() > 0


def test_config_rules():
    assert PolicyNetConfig().embed_dim == 128 and PolicyNetConfig().n_layers == 6
    assert PolicyNetConfig().n_heads == 4 and PolicyNetConfig().ff_dim == 512
    assert PolicyNetConfig().attention == "gather" and PolicyNetConfig().agent_features == "encoder"
    assert not PolicyNetConfig().team_encoder and TEAM.team_encoder
    with pytest.raises(ConfigError, match=r"embed_dim \(10\) must be divisible by n_heads \(4\)"):
        PolicyNetConfig(embed_dim=10, n_heads=4)
    PolicyNetConfig(embed_dim=12, n_heads=4, n_layers=0)  # divisible, no layers: fine
    with pytest.raises(ConfigError, match="agent_features 'decoder' needs the world's 8 features, got n_features 9"):
        PolicyNetConfig(agent_features="decoder", n_features=9)
    PolicyNetConfig(n_features=9)  # the paper layout takes any feature count
    d = TEAM.to_dict()
    assert PolicyNetConfig.from_dict(d) == TEAM
    with pytest.raises(ConfigError, match="net.depth"):
        PolicyNetConfig.from_dict({"depth": 2}, where="net")


# fifth session (issue 27's mutation run): pad_graphs 30 of the run of 18 December 15:10 (cdee935) survived


def test_padding_nodes_have_no_neighbour_but_themselves_marked_minus_one():
    nb = -np.ones((1, 25), np.int64)
    nb[0, 12] = 0
    _, nbrs, _ = pad_graphs([(np.ones((1, 3), np.float32), nb)], n_pad=3)
    for i in (1, 2):
        row = nbrs[0, i]
        assert row[12] == i and set(np.delete(row, 12).tolist()) == {-1}  # -1: the observation's "no neighbour"
