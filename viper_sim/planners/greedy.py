"""Greedy utility planner: every agent for itself, no guarding, no recontamination check.

Each agent in turn (index order) moves to the neighbouring node whose
view would newly clear the most area, not counting cells that agents earlier in the
turn already claimed. When no neighbour adds anything it heads one hop toward the
nearest node (graph distance) that does; when no node anywhere adds anything it
follows the guidepost feature (the A* path to the nearest node with utility). Ties
go to the shorter move, then to the lower slot, so it is deterministic.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from viper_sim.planners.base import BeliefView, Planner
from viper_sim.planners.belief_sight import sight_for
from viper_sim.planners.graph_paths import GraphPaths, slot_to
from viper_sim.pursuit import BELIEF_OCCUPIED
from viper_sim.pursuit.graph import STAY_SLOT
from viper_sim.pursuit.observation import COL_GUIDEPOST, COL_UTILITY


class GreedyPlanner(Planner):
    name = "greedy"
    needs_belief = True

    def __init__(self) -> None:
        self.reset(None)

    def plan(self, observations: Sequence, belief: BeliefView | None = None) -> np.ndarray:
        view = self._require_belief(belief)
        n = len(observations)
        actions = np.full(n, STAY_SLOT, dtype=np.int64)
        o = observations[0]
        failed = view.failed_agents
        if not view.frontier.any():
            return actions
        bel = view.belief
        self._sight = sight = sight_for(view, getattr(self, "_sight", None))
        node_xy = np.asarray(o.node_xy, dtype=float)
        node_cells = view.node_cells(o.node_ids)
        cur = np.array([int(ob.current) for ob in observations], dtype=np.int64)
        gain_mask = ~view.cleared.ravel() & (bel.ravel() != BELIEF_OCCUPIED)
        claimed_cells = np.zeros(gain_mask.size, dtype=bool)
        claimed_nodes = {int(cur[i]) for i in failed}
        # Nodes worth going to: those with utility (they see frontier points).
        paths = GraphPaths(o.node_xy, o.neighbors, cur)
        candidates = np.flatnonzero(o.features[:, COL_UTILITY] > 0)
        cand_sets = {int(c): fp[gain_mask[fp]] for c, fp in zip(candidates, sight.optimistic(node_cells[candidates]))}
        for i in range(n):
            if i in failed:
                continue
            ob = observations[i]
            c = int(cur[i])
            nb = ob.neighbors[c]
            # staying adds nothing: the agent already sees all it can from there
            slots = [k for k in range(25) if k != STAY_SLOT and nb[k] >= 0 and int(nb[k]) not in claimed_nodes]
            if not slots:
                continue
            targets = np.array([int(nb[k]) for k in slots])
            fps = sight.optimistic(node_cells[targets])
            gains = np.array([int((gain_mask[fp] & ~claimed_cells[fp]).sum()) for fp in fps])
            dist = np.linalg.norm(node_xy[targets] - node_xy[c], axis=1)
            order = np.lexsort((np.array(slots), dist, -gains))
            best = int(order[0])
            if gains[best] > 0:
                k, fp = slots[best], fps[best]
            else:
                k, fp = self._toward_gain(ob, i, c, paths, cand_sets, claimed_cells, claimed_nodes), None
            actions[i] = k
            target = int(nb[k])
            claimed_nodes.add(target)
            if fp is None:
                fp = sight.optimistic(node_cells[target])[0]
            claimed_cells[fp[gain_mask[fp]]] = True
        return actions

    @staticmethod
    def _toward_gain(ob, i, c, paths: GraphPaths, cand_sets, claimed_cells, claimed_nodes) -> int:
        best, best_d = None, np.inf
        for node, cells in cand_sets.items():
            if (~claimed_cells[cells]).any() and paths.dist[i, node] < best_d:
                best, best_d = node, paths.dist[i, node]
        if best is not None:
            hop = paths.next_hop(i, best)
            if hop not in claimed_nodes:
                return slot_to(ob.neighbors, c, hop)
        # fall back on the guidepost: a neighbour on the A* path to the nearest node with utility
        guide = [k for k in range(25)
                 if ob.neighbors[c, k] >= 0 and k != STAY_SLOT and ob.features[ob.neighbors[c, k], COL_GUIDEPOST] > 0]
        guide = [k for k in guide if int(ob.neighbors[c, k]) not in claimed_nodes]
        return guide[0] if guide else STAY_SLOT
