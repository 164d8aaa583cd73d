"""ONNX export of the policy: onnxruntime gives the same action probabilities as torch."""

import numpy as np
import pytest
import torch
from policy_synthetic import FakeObservation, lattice_graph

from viper_sim.planners.onnx_export import OnnxPolicy, export_onnx
from viper_sim.planners.policy_net import PolicyNet, PolicyNetConfig, collate_observations

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("agent_features", ["encoder", "decoder"])
def test_onnxruntime_matches_torch_on_graphs_of_other_sizes(tmp_path, agent_features):
    torch.manual_seed(0)
    net = PolicyNet(PolicyNetConfig(embed_dim=32, n_layers=2, n_heads=4, ff_dim=64,
                                    agent_features=agent_features)).eval()
    if net.encoder.slot_bias is not None:
        with torch.no_grad():
            net.encoder.slot_bias.normal_()
    path = export_onnx(net, tmp_path / "policy.onnx")
    assert path.stat().st_size > 10_000
    session = OnnxPolicy(path)
    # Dynamic axes: team sizes and node counts unlike the export example, padded batch.
    for seed, (rows, cols, n_agents) in enumerate([(6, 7, 4), (9, 5, 3), (3, 3, 1)]):
        graphs = [lattice_graph(rows + i, cols, seed=100 * seed + i, keep=0.6) for i in range(n_agents)]
        obs = [FakeObservation(f, nb, (7 * i) % len(f)) for i, (f, nb, _) in enumerate(graphs)]
        batch = collate_observations(obs)
        with torch.no_grad():
            p_torch = net.probs(batch).numpy()
        p_onnx = session.probs(batch)
        assert p_onnx.shape == (n_agents, 25)
        np.testing.assert_allclose(p_onnx, p_torch, atol=1e-5)
        for o, p in zip(obs, p_onnx):
            assert np.all(p[~o.action_mask] == 0.0)
            assert (p > 0).sum() == o.action_mask.sum()
