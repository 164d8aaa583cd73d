"""A privileged lookahead expert for imitation: it sees the ground-truth map.

At each team step it searches joint moves by coordinate ascent (one agent at a time,
every neighbour slot, the others held at their best so far) and scores each candidate
by *simulating the world's clearing rule on the true map*: cells newly cleared minus
cells recontaminated (unbounded evader), minus the team's longest step, exactly the
reward's terms, plus a small pull toward the nearest contaminated space (graph
distance on the ground-truth graph) so the team does not stall when no single move
clears anything.

It reads the world's state (``cleared``, the ground-truth graph) and simulates moves
through ``World.preview`` (the same code path as ``World.step``), never changing it; it exists only for
training (DAgger labels), where privileged information is allowed, and is not a planner for missions.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra


class LookaheadExpert:
    name = "lookahead"
    needs_belief = False

    def __init__(self, world, passes: int = 1, pull_per_metre: float = 0.3):
        self.world = world
        self.passes = int(passes)
        self.pull = float(pull_per_metre)
        cfg = world.config
        self.per_cell = cfg.reward_per_cell
        self.per_metre = cfg.reward_per_metre
        self._truth_edges = None
        self.reset(None)

    def reset(self, seed=None) -> None:
        self.rng = np.random.default_rng(seed)

    # ----------------------------------------------------------------- simulation
    def simulate(self, targets: np.ndarray) -> tuple[int, int, float]:
        """(newly cleared, recontaminated, longest step) if the agents moved to these lattice
        nodes: the world's own transition (``World.preview``), state untouched."""
        p = self.world.preview(targets)
        return int(p["newly_cleared"]), int(p["recontaminated"]), float(p["step_length"])

    # ----------------------------------------------------------------- pull
    def _distance_to_contamination(self) -> np.ndarray:
        """Graph distance (m, ground-truth graph) from every lattice node to the nearest node in contaminated space."""
        w = self.world
        g = w.truth_graph
        lay = w.layout
        ids = g.node_ids
        if self._truth_edges is None:
            a, b, d = g.edge_list()
            n = len(ids)
            self._truth_edges = csr_matrix((np.concatenate([d, d]), (np.concatenate([a, b]), np.concatenate([b, a]))),
                                           shape=(n, n))
        cont = ~w.cleared.ravel()[lay.cell_flat[ids]]
        out = np.full(lay.n_lattice, np.inf)
        if not cont.any():
            out[ids] = 0.0
            return out
        dist = dijkstra(self._truth_edges, directed=False, indices=np.flatnonzero(cont), min_only=True)
        out[ids] = dist * 1.0
        return out

    # ----------------------------------------------------------------- plan
    def plan(self, observations, belief=None) -> np.ndarray:
        return self.plan_with_scores(observations, scores=False)[0]

    def plan_with_scores(self, observations, scores: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """(slots, slot scores or None). The scores (n, 25) are, per agent, the score of every
        neighbour slot with the other agents held at their chosen moves: what the soft
        imitation targets are made of (``imitation.soft_target_temperature``). -inf marks a
        slot without an edge or one that would put two agents on one node."""
        w = self.world
        n = len(observations)
        nb_ids = [o.node_ids[o.neighbors[o.current]] for o in observations]  # lattice ids per slot (garbage where -1)
        masks = [o.neighbors[o.current] >= 0 for o in observations]
        dist = self._distance_to_contamination()
        targets = np.asarray(w.agent_nodes, np.int64).copy()
        slots = np.full(n, 12, np.int64)

        def score(t: np.ndarray) -> float:
            if len(np.unique(t)) < n:
                return -np.inf  # two agents on one node: the world would re-route one
            newly, lost, longest = self.simulate(t)
            d = dist[t]
            pull = -self.pull * float(np.mean(d[np.isfinite(d)])) if np.isfinite(d).any() else 0.0
            return self.per_cell * (newly - lost) - self.per_metre * longest + pull

        best = score(targets)
        for _ in range(self.passes):
            for i in self.rng.permutation(n):
                for k in np.flatnonzero(masks[i]):
                    if k == slots[i]:
                        continue
                    cand = targets.copy()
                    cand[i] = nb_ids[i][k]
                    s = score(cand)
                    if s > best + 1e-9:
                        best, targets, slots[i] = s, cand, k
        if not scores:
            return slots, None
        table = np.full((n, len(masks[0])), -np.inf)
        for i in range(n):
            for k in np.flatnonzero(masks[i]):
                if k == slots[i]:
                    table[i, k] = best
                    continue
                cand = targets.copy()
                cand[i] = nb_ids[i][k]
                table[i, k] = score(cand)
        return slots, table
