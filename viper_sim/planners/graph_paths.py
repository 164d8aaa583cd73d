"""Shortest paths on the viewpoint graph as an observation describes it.

Nodes are the observation's indices 0..N-1; edge weights are the straight-line
lengths in metres (what the trajectory-length metric counts).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from viper_sim.pursuit.graph import STAY_SLOT


class GraphPaths:
    """Dijkstra from a set of source nodes over one observation's graph."""

    def __init__(self, node_xy: np.ndarray, neighbors: np.ndarray, sources) -> None:
        self.node_xy = np.asarray(node_xy, dtype=np.float64)
        self.neighbors = np.asarray(neighbors)
        n_nodes = len(self.node_xy)
        rows, slots = np.nonzero(self.neighbors >= 0)
        cols = self.neighbors[rows, slots]
        keep = rows != cols
        rows, cols = rows[keep], cols[keep]
        w = np.linalg.norm(self.node_xy[rows] - self.node_xy[cols], axis=1)
        w = np.maximum(w, 1e-9)  # csgraph treats explicit zeros as missing edges
        self.adjacency = csr_matrix((w, (rows, cols)), shape=(n_nodes, n_nodes))
        self.sources = np.asarray(sources, dtype=np.int64)
        if len(self.sources):
            d, p = dijkstra(self.adjacency, directed=True, indices=self.sources, return_predecessors=True)
        else:
            d = np.zeros((0, n_nodes))
            p = np.zeros((0, n_nodes), dtype=np.int32)
        self.dist = d  # (len(sources), N), inf where unreachable
        self.pred = p

    def dist_from(self, node: int) -> np.ndarray:
        """Graph distance (m) from ``node`` to every node (the graph is undirected), memoised."""
        node = int(node)
        memo = self.__dict__.setdefault("_from", {})
        if node not in memo:
            memo[node] = dijkstra(self.adjacency, directed=True, indices=node)
        return memo[node]

    def hops_toward(self, current: int, target: int) -> list[int]:
        """Neighbours of ``current`` that bring it closer to ``target``, best first.

        Order: length of the whole route through that neighbour (edge + rest), then
        the remaining distance, then the index; so the first entries are the first
        hops of the shortest paths and the later ones small detours.
        """
        d = self.dist_from(target)
        cur = int(current)
        if not np.isfinite(d[cur]) or cur == int(target):
            return []
        nb = self.neighbors[cur]
        nb = nb[(nb >= 0) & (nb != cur)]
        nb = nb[d[nb] < d[cur] - 1e-9]
        if len(nb) == 0:
            return []
        edge = np.linalg.norm(self.node_xy[nb] - self.node_xy[cur], axis=1)
        order = np.lexsort((nb, d[nb], np.round(edge + d[nb], 6)))
        return [int(x) for x in nb[order]]

    def next_hop(self, k: int, target: int) -> int:
        """The node after source k on its shortest path to target (the source itself if target is it or unreachable)."""
        s = int(self.sources[k])
        t = int(target)
        if t == s or not np.isfinite(self.dist[k, t]):
            return s
        pred = self.pred[k]
        while True:
            prev = int(pred[t])
            if prev == s or prev < 0:
                return t
            t = prev


def slot_to(neighbors: np.ndarray, current: int, target: int) -> int:
    """Action slot that moves from node ``current`` to its neighbour ``target`` (STAY_SLOT if target is current)."""
    if target == current:
        return STAY_SLOT
    slots = np.flatnonzero(neighbors[current] == target)
    if len(slots) == 0:
        raise ValueError(f"node {target} is not a neighbour of node {current}")
    return int(slots[0])
