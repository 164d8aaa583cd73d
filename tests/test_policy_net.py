"""The graph-attention policy network: shapes, masks, gather == dense, padding, planner."""

import numpy as np
import pytest
import torch
from policy_synthetic import FakeObservation, lattice_graph

from viper_sim.errors import CheckpointError, ConfigError
from viper_sim.planners.policy_net import (
    MASKED_LOGIT,
    PolicyNet,
    PolicyNetConfig,
    collate_observations,
    compact_neighbors,
    count_parameters,
    encoder_groups,
    pad_graphs,
    same_team_graph,
)
from viper_sim.planners.policy_planner import PolicyPlanner, load_policy_file, save_policy_file

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SMALL = PolicyNetConfig(embed_dim=32, n_layers=3, n_heads=4, ff_dim=64)
TEAM = PolicyNetConfig(embed_dim=32, n_layers=3, n_heads=4, ff_dim=64, agent_features="decoder")
BOTH = pytest.mark.parametrize("cfg", [SMALL, TEAM], ids=["paper_layout", "team_encoder"])


def _net(cfg, seed):
    """A network in eval mode; the team encoder's slot bias starts at zero, so give it
    values or the tests would not see it."""
    torch.manual_seed(seed)
    net = PolicyNet(cfg).eval()
    if net.encoder.slot_bias is not None:
        with torch.no_grad():
            net.encoder.slot_bias.normal_(0.0, 1.0)
    return net


def _team_observations(f, nb, currents):
    """One team's observations of one graph: team columns shared, agent columns per agent
    (relative position, guidepost, other agents), as the world builds them."""
    obs = []
    for i, c in enumerate(currents):
        fi = f.copy()
        fi[:, 0:2] = f[:, 0:2] - f[c, 0:2]
        fi[:, 4] = (np.arange(len(f)) % (i + 2)) == 0
        fi[:, 7] = 0.0
        fi[[o for o in currents if o != c], 7] = 1.0
        obs.append(FakeObservation(fi, nb, c, i, currents))
    return obs


def _batch(graphs, currents):
    obs = [FakeObservation(f, nb, c) for (f, nb, _), c in zip(graphs, currents)]
    return collate_observations(obs), obs


def test_paper_size_network_has_about_1_45_million_parameters():
    n = count_parameters(PolicyNet(PolicyNetConfig()))
    assert 1.35e6 < n < 1.55e6, n


def test_bad_network_config_is_one_clear_error():
    with pytest.raises(ConfigError, match="divisible"):
        PolicyNetConfig(embed_dim=30, n_heads=4)
    with pytest.raises(ConfigError, match="network.layers is not a known setting"):
        PolicyNetConfig.from_dict({"embed_dim": 32, "layers": 3})


@BOTH
def test_padding_slots_get_zero_probability_and_k_neighbours_give_k_actions(cfg):
    net = _net(cfg, 0)
    graphs = [lattice_graph(5, 6, seed=s, block=0.3, keep=0.5) for s in range(4)]
    # Pick, per graph, the node with the fewest and with the most edges.
    currents = []
    for f, nb, _ in graphs:
        deg = (nb >= 0).sum(1)
        currents += [int(deg.argmin()), int(deg.argmax())]
    graphs = [g for g in graphs for _ in range(2)]
    batch, obs = _batch(graphs, currents)
    with torch.no_grad():
        logits = net(batch["features"], batch["neighbors"], batch["node_mask"], batch["current"])
        probs = net.probs(batch).numpy()
    assert logits.shape == (8, 25) and probs.shape == (8, 25)
    np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-6)
    for i, o in enumerate(obs):
        k = int(o.action_mask.sum())
        assert (probs[i] > 0).sum() == k  # exactly the node's neighbours are actions
        assert np.all(probs[i][~o.action_mask] == 0.0)  # padding: exactly zero, not tiny
        assert np.all(logits[i].numpy()[~o.action_mask] == MASKED_LOGIT)
    degrees = sorted({int(o.action_mask.sum()) for o in obs})
    assert len(degrees) > 2  # the test really covers nodes of different degree


@BOTH
def test_gather_attention_equals_dense_masked_attention(cfg):
    net = _net(cfg, 1)
    graphs = [lattice_graph(6, 7, seed=10), lattice_graph(3, 4, seed=11), lattice_graph(5, 5, seed=12, keep=0.4)]
    batch, _ = _batch(graphs, [3, 1, 7])
    args = (batch["features"], batch["neighbors"], batch["node_mask"], batch["current"])
    with torch.no_grad():
        enc_g = net.encoder(*args[:3], form="gather")
        enc_d = net.encoder(*args[:3], form="dense")
        out_g, out_d = net(*args, form="gather"), net(*args, form="dense")
    torch.testing.assert_close(enc_g, enc_d, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out_g, out_d, atol=1e-5, rtol=1e-5)
    assert enc_g[0].abs().sum() > 0  # not trivially zero


def test_auto_form_is_dense_for_small_graphs_and_gather_for_large():
    from viper_sim.planners.policy_net import DENSE_AUTO_MAX_NODES, resolve_form

    assert resolve_form("auto", DENSE_AUTO_MAX_NODES) == "dense"
    assert resolve_form("auto", DENSE_AUTO_MAX_NODES + 1) == "gather"
    assert resolve_form("gather", 3) == "gather"


def test_compaction_keeps_every_edge():
    _, nb, _ = lattice_graph(5, 5, seed=3, keep=0.5)
    nbt = torch.from_numpy(nb)[None]
    comp = compact_neighbors(nbt)[0].numpy()
    assert comp.shape[1] == (nb >= 0).sum(1).max() < 25
    for row, crow in zip(nb, comp):
        assert sorted(row[row >= 0]) == sorted(crow[crow >= 0])


@BOTH
def test_padding_nodes_do_not_change_a_graphs_output(cfg):
    net = _net(cfg, 2)
    small, big = lattice_graph(3, 4, seed=20), lattice_graph(7, 7, seed=21)
    alone, _ = _batch([small], [2])
    padded, _ = _batch([small, big], [2, 5])
    assert padded["features"].shape[1] > alone["features"].shape[1]
    with torch.no_grad():
        p_alone = net.probs(alone)[0]
        p_padded = net.probs(padded)[0]
    torch.testing.assert_close(p_alone, p_padded, atol=1e-6, rtol=1e-5)


def test_pad_graphs_rejects_too_small_padding():
    f, nb, _ = lattice_graph(3, 3, seed=0)
    with pytest.raises(ValueError, match="smaller"):
        pad_graphs([(f, nb)], n_pad=len(f) - 1)


@BOTH
def test_gradient_step_on_tiny_problem_lowers_the_loss(cfg):
    torch.manual_seed(3)
    net = PolicyNet(cfg)
    graphs = [lattice_graph(4, 5, seed=30 + i) for i in range(6)]
    batch, obs = _batch(graphs, [1] * 6)
    target = torch.tensor([int(np.flatnonzero(o.action_mask)[-1]) for o in obs])
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(15):
        loss = torch.nn.functional.cross_entropy(
            net(batch["features"], batch["neighbors"], batch["node_mask"], batch["current"]), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses


@BOTH
def test_policy_file_round_trip_and_planner_any_team_size(tmp_path, cfg):
    net = _net(cfg, 4)
    path = save_policy_file(tmp_path / "p" / "policy.pt", net, meta={"episodes": 3})
    loaded, meta = load_policy_file(tmp_path / "p")
    assert meta == {"episodes": 3}
    f, nb, _ = lattice_graph(6, 6, seed=40)
    for n_agents in (1, 3, 5):
        obs = [FakeObservation(f, nb, c, i, list(range(n_agents))) for i, c in enumerate(range(n_agents))]
        planner = PolicyPlanner(path)
        acts = planner.plan(obs)
        assert acts.shape == (n_agents,) and acts.dtype == np.int64
        assert all(o.action_mask[a] for o, a in zip(obs, acts))
        torch.testing.assert_close(torch.from_numpy(planner.action_probabilities(obs)),
                                   net.probs(collate_observations(obs)).detach())
    sampler = PolicyPlanner(path, sample=True, seed=7)
    obs = [FakeObservation(f, nb, c) for c in range(len(f))]
    draws = np.stack([sampler.plan(obs) for _ in range(5)])
    assert all(obs[i].action_mask[a] for row in draws for i, a in enumerate(row))
    assert (draws != PolicyPlanner(path).plan(obs)).any()  # it samples, not just the most likely slot
    sampler.reset(7)
    np.testing.assert_array_equal(sampler.plan(obs), draws[0])  # seeded: replays exactly


def test_missing_or_foreign_policy_file_is_a_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="no policy file"):
        load_policy_file(tmp_path)
    torch.save({"hello": 1}, tmp_path / "policy.pt")
    with pytest.raises(CheckpointError, match="not a viper-sim policy"):
        load_policy_file(tmp_path)


def test_team_encoder_shares_one_pass_and_gives_each_agents_own_probabilities():
    net = _net(TEAM, 5)
    f, nb, _ = lattice_graph(7, 8, seed=50, keep=0.6)
    obs = _team_observations(f, nb, [0, 9, 17, 30])
    assert same_team_graph(obs)
    batch = collate_observations(obs)
    args = (batch["features"], batch["neighbors"], batch["node_mask"], batch["current"])
    with torch.no_grad():
        each = net(*args)  # every row encoded on its own
        shared = {form: net(*args, form=form, graph_of=torch.zeros(4, dtype=torch.int64))
                  for form in ("gather", "dense")}
    for out in shared.values():
        torch.testing.assert_close(out, each, atol=1e-5, rtol=1e-5)
    # The agents' own columns matter: the same node with another agent's features decides differently.
    assert not torch.allclose(torch.softmax(each[0], -1),
                              torch.softmax(net(*[a[1:2] for a in args[:3]], args[3][:1])[0], -1))
    # The planner takes the shared path and returns the same probabilities.
    planner = PolicyPlanner(policy=net)
    np.testing.assert_allclose(planner.action_probabilities(obs), torch.softmax(each, -1).numpy(), atol=1e-6)


def test_team_encoder_sees_no_agent_columns_and_the_paper_layout_does():
    f, nb, _ = lattice_graph(5, 6, seed=60)
    obs = _team_observations(f, nb, [0, 7])
    batch = collate_observations(obs)
    x = (batch["features"], batch["neighbors"], batch["node_mask"])
    for cfg, same in ((TEAM, True), (SMALL, False)):
        enc = _net(cfg, 6).encoder
        with torch.no_grad():
            e = enc(*x)
        assert torch.allclose(e[0], e[1], atol=1e-6) is same


def test_slot_bias_gives_the_team_encoder_direction():
    """Without coordinates only the slot bias tells a node which neighbour lies where:
    mirroring the graph left-right must change the encoding once the bias is set."""
    net = _net(TEAM, 7)
    f, nb, _ = lattice_graph(5, 5, seed=70, block=0.0, keep=1.0)
    mirrored = np.where(nb >= 0, nb, -1)[:, [5 * (k // 5) + 4 - k % 5 for k in range(25)]]
    a = collate_observations([FakeObservation(f, nb, 0)])
    b = collate_observations([FakeObservation(f, mirrored, 0)])
    with torch.no_grad():
        ea = net.encoder(a["features"], a["neighbors"], a["node_mask"])
        eb = net.encoder(b["features"], b["neighbors"], b["node_mask"])
        net.encoder.slot_bias.zero_()
        za = net.encoder(a["features"], a["neighbors"], a["node_mask"])
        zb = net.encoder(b["features"], b["neighbors"], b["node_mask"])
    assert (ea - eb).abs().max() > 1e-3
    torch.testing.assert_close(za, zb, atol=1e-5, rtol=1e-5)  # with no bias, slot order is invisible


def test_encoder_groups_pairs_rows_by_content():
    f, nb, _ = lattice_graph(4, 5, seed=80)
    g, gnb, _ = lattice_graph(4, 5, seed=81)
    team = _team_observations(f, nb, [0, 3, 6])
    other = FakeObservation(g, gnb, 1)
    changed = team[0].features.copy()
    changed[2, 5] += 1.0  # one team column differs: another belief
    rows = [(o.features, o.neighbors) for o in team] + [(g, gnb), (changed, nb), (team[1].features, nb.copy())]
    np.testing.assert_array_equal(encoder_groups(rows), [0, 0, 0, 3, 4, 0])
    assert not same_team_graph(team + [other])


def test_agent_features_setting_is_checked():
    with pytest.raises(ConfigError, match="agent_features"):
        PolicyNetConfig(agent_features="both")
