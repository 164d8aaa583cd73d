"""Synthetic graphs shaped like the world contract, for the policy / learning tests.

Nodes sit on a lattice with some cells blocked; slot k links to lattice offset
(k // 5 - 2, k % 5 - 2) when both ends are free and a seeded coin keeps the edge
(edges are symmetric, slot 12 is always the node itself), as in
viper_sim/pursuit/README.md.
"""

from __future__ import annotations

import numpy as np


def lattice_graph(rows: int, cols: int, seed: int, block: float = 0.25, keep: float = 0.8):
    rng = np.random.default_rng(seed)
    free = rng.random((rows, cols)) > block
    free[rows // 2, cols // 2] = True
    ids = -np.ones((rows, cols), np.int64)
    ids[free] = np.arange(int(free.sum()))
    n = int(free.sum())
    nbrs = -np.ones((n, 25), np.int64)
    xy = np.zeros((n, 2), np.float32)
    coin = rng.random((rows, cols, 25))
    for r in range(rows):
        for c in range(cols):
            i = ids[r, c]
            if i < 0:
                continue
            xy[i] = (4.0 * c, 4.0 * r)
            for k in range(25):
                dr, dc = k // 5 - 2, k % 5 - 2
                r2, c2 = r + dr, c + dc
                if not (0 <= r2 < rows and 0 <= c2 < cols) or ids[r2, c2] < 0:
                    continue
                # One coin per unordered pair keeps edges symmetric.
                a, b = ((r, c, k), (r2, c2, 24 - k))
                keep_it = k == 12 or (coin[a] if a < b else coin[b]) < keep
                if keep_it:
                    nbrs[i, k] = ids[r2, c2]
    feats = np.zeros((n, 8), np.float32)
    feats[:, :2] = (xy - xy[0]) / 40.0
    feats[:, 2:4] = rng.random((n, 2)).astype(np.float32)
    feats[:, 4:] = (rng.random((n, 4)) > 0.7).astype(np.float32)
    return feats, nbrs, xy


class FakeObservation:
    """Only the fields the policy reads (see the Observation table of the contract)."""

    def __init__(self, features, neighbors, current, agent_index=0, agent_nodes=None):
        self.features = features
        self.neighbors = neighbors
        self.current = int(current)
        self.agent_index = agent_index
        self.agent_nodes = np.asarray(agent_nodes if agent_nodes is not None else [current], np.int64)
        self.action_mask = neighbors[current] >= 0
        self.node_ids = np.arange(len(features))
        self.node_xy = np.zeros((len(features), 2), np.float32)


def synthetic_transitions(count: int, seed: int, n_agents: int = 3):
    """Replay transitions over small lattice graphs with consistent indices and masks."""
    rng = np.random.default_rng(seed)
    out = []
    for t in range(count):
        f, nb, _ = lattice_graph(4 + t % 3, 5, seed=seed * 1000 + t)
        fp, nbp, _ = lattice_graph(6, 6, seed=seed * 1000 + t + 500, block=0.1)
        n, n_priv = len(f), len(fp)
        cur = int(rng.integers(n))
        pcur = int(rng.integers(n_priv))
        # The action slot means the same direction in both graphs: pick one valid in both.
        valid = np.flatnonzero((nb[cur] >= 0) & (nbp[pcur] >= 0))
        others = rng.integers(n_priv, size=n_agents - 1)
        tr = {
            "obs_features": f, "obs_neighbors": nb.astype(np.int16), "obs_current": cur,
            "next_obs_features": f, "next_obs_neighbors": nb.astype(np.int16),
            "next_obs_current": int(nb[cur, valid[-1]]),
            "priv_features": fp, "priv_neighbors": nbp.astype(np.int16), "priv_current": pcur,
            "priv_others_current": others, "priv_others_next": others,
            "next_priv_features": fp, "next_priv_neighbors": nbp.astype(np.int16), "next_priv_current": pcur,
            "next_priv_others_current": others, "next_priv_others_next": others,
            "action": int(rng.choice(valid)), "expert_action": int(valid[0]),
            "reward": float(rng.normal()), "done": bool(t % 7 == 6),
        }
        out.append(tr)
    return out
