"""Export the policy network to ONNX, and run the exported file with onnxruntime.

The exported graph takes the padded batch of :func:`collate_observations`
(``features`` float32 (B, N, 8), ``neighbors`` int64 (B, N, 25), ``node_mask`` bool
(B, N), ``current`` int64 (B,)) with dynamic B and N, and returns ``probs`` float32
(B, 25): the action probabilities, exactly 0 on slots without an edge.

    viper-sim export-onnx policies/NAME out.onnx   (see cli_train.py)
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from viper_sim.io_atomic import atomic_path
from viper_sim.planners.policy_net import N_FEATURES, N_SLOTS, STAY_SLOT, PolicyNet

INPUT_NAMES = ["features", "neighbors", "node_mask", "current"]


class _ProbsWrapper(nn.Module):
    def __init__(self, policy: PolicyNet):
        super().__init__()
        self.policy = policy

    def forward(self, features, neighbors, node_mask, current):
        # Always the gathering form: its cost stays O(N * 25) for any graph the file will see.
        return torch.softmax(self.policy(features, neighbors, node_mask, current, form="gather"), dim=-1)


def _example_inputs(batch: int = 2, nodes: int = 12):
    g = torch.Generator().manual_seed(0)
    features = torch.randn(batch, nodes, N_FEATURES, generator=g)
    neighbors = torch.full((batch, nodes, N_SLOTS), -1, dtype=torch.int64)
    neighbors[:, :, STAY_SLOT] = torch.arange(nodes)
    neighbors[:, 1:, 13] = torch.arange(nodes - 1)
    node_mask = torch.ones(batch, nodes, dtype=torch.bool)
    current = torch.zeros(batch, dtype=torch.int64)
    return features, neighbors, node_mask, current


def export_onnx(policy: PolicyNet, path: str | os.PathLike, opset: int = 17) -> Path:
    """Write the policy as an ONNX file (atomically), dynamic batch and node count."""
    path = Path(path)
    model = _ProbsWrapper(policy).eval()
    dynamic = {
        "features": {0: "batch", 1: "nodes"},
        "neighbors": {0: "batch", 1: "nodes"},
        "node_mask": {0: "batch", 1: "nodes"},
        "current": {0: "batch"},
        "probs": {0: "batch"},
    }
    with atomic_path(path) as tmp, torch.no_grad(), warnings.catch_warnings():
        # The TorchScript exporter (dynamo=False) needs no onnxscript; its deprecation notice is noise here.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            model,
            _example_inputs(),
            str(tmp),
            input_names=INPUT_NAMES,
            output_names=["probs"],
            dynamic_axes=dynamic,
            opset_version=opset,
            dynamo=False,
        )
    return path


class OnnxPolicy:
    """onnxruntime session over an exported policy: same inputs as the torch batch (numpy)."""

    def __init__(self, path: str | os.PathLike, threads: int | None = None):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = int(threads)
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])

    def probs(self, batch: dict) -> np.ndarray:
        feeds = {k: np.asarray(batch[k].numpy() if hasattr(batch[k], "numpy") else batch[k]) for k in INPUT_NAMES}
        return self.session.run(["probs"], feeds)[0]
