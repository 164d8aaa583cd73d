"""Per-agent observations of the viewpoint graph: the 8 node features of the paper.

Feature order (see README): 0 dx/position_scale, 1 dy/position_scale,
2 utility/utility_scale, 3 uncovered utility/utility_scale, 4 guidepost, 5 cleared,
6 counterfactual cleared, 7 occupancy by another agent.

Utility of a node = number of frontier *points* (one per ``frontier_block`` square tile
of frontier cells, see clearing.frontier_points) closer than ``utility_range`` with a
line of sight through free cells of the observation's grid (the belief: occupied and
unknown block; the ground truth for the privileged view). Nodes in contaminated space
get utility = uncovered utility = -1, so feature 2 and 3 are -1/utility_scale there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra

from viper_sim.pursuit.graph import N_SLOTS, STAY_SLOT, NodeLayout, ViewpointGraph
from viper_sim.pursuit.visibility import LineTable

N_FEATURES = 8
FEATURE_NAMES = ("dx", "dy", "utility", "uncovered_utility", "guidepost", "cleared", "counterfactual_cleared",
                 "occupancy")
# The node-feature columns by name: code reads features[:, COL_UTILITY], never features[:, 2].
(COL_DX, COL_DY, COL_UTILITY, COL_UNCOVERED, COL_GUIDEPOST, COL_CLEARED, COL_COUNTERFACTUAL,
 COL_OCCUPANCY) = range(N_FEATURES)
# Columns equal for every agent of the team (the shared belief) and columns that depend on
# which agent observes (its own position, its guidepost path, the *other* agents' nodes).
TEAM_COLUMNS = (COL_UTILITY, COL_UNCOVERED, COL_CLEARED, COL_COUNTERFACTUAL)
AGENT_COLUMNS = (COL_DX, COL_DY, COL_GUIDEPOST, COL_OCCUPANCY)


@dataclass
class Observation:
    """One agent's view of the team's shared graph (arrays are shared between agents: read only)."""

    node_ids: np.ndarray  # int64 (N,)
    node_xy: np.ndarray  # float32 (N, 2)
    features: np.ndarray  # float32 (N, 8)
    neighbors: np.ndarray  # int64 (N, 25)
    current: int
    agent_index: int
    agent_nodes: np.ndarray  # int64 (n,)
    action_mask: np.ndarray  # bool (25,)

    @property
    def n_nodes(self) -> int:
        return int(len(self.node_ids))


def node_utilities(
    layout: NodeLayout,
    graph: ViewpointGraph,
    points: np.ndarray,
    points_uncovered: np.ndarray,
    free_flat: np.ndarray,
    range_cells: float,
    lines: LineTable | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(utility, uncovered utility) per existing node (index order), as float64 counts.

    ``lines``: a LineTable with reach >= range_cells for the map (built when omitted)."""
    ids = graph.node_ids
    n_nodes = len(ids)
    util = np.zeros(n_nodes)
    unc = np.zeros(n_nodes)
    if len(points) == 0 or n_nodes == 0:
        return util, unc
    step = layout.step
    reach = int(np.ceil(range_cells / step)) + 1
    di, dj = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    di, dj = di.ravel(), dj.ravel()
    # nearest lattice point of each frontier point, then its lattice neighbourhood
    pi = np.rint((points[:, 0] - layout.row0) / step).astype(np.int64)
    pj = np.rint((points[:, 1] - layout.col0) / step).astype(np.int64)
    li = pi[:, None] + di[None, :]
    lj = pj[:, None] + dj[None, :]
    ok = (li >= 0) & (li < layout.lat_rows) & (lj >= 0) & (lj < layout.lat_cols)
    lat = np.where(ok, li * layout.lat_cols + lj, 0)
    node_idx = np.where(ok, graph.index_of[lat], -1)
    p_idx, k = np.nonzero(node_idx >= 0)
    n_idx = node_idx[p_idx, k]
    node_rc = layout.cell_rc[ids[n_idx]]
    d = node_rc - points[p_idx]
    close = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) < range_cells * range_cells
    p_idx, n_idx, node_rc = p_idx[close], n_idx[close], node_rc[close]
    if lines is None:
        lines = LineTable(int(np.ceil(range_cells)), layout.cols)
    seen = lines.clear(free_flat, node_rc, points[p_idx])
    util = np.bincount(n_idx[seen], minlength=n_nodes).astype(np.float64)
    unc_pairs = seen & points_uncovered[p_idx]
    unc = np.bincount(n_idx[unc_pairs], minlength=n_nodes).astype(np.float64)
    return util, unc


def guideposts(graph: ViewpointGraph, start_idx: np.ndarray, has_utility: np.ndarray) -> np.ndarray:
    """(len(start_idx), N) bool: nodes on the shortest graph path from each start node to
    the nearest (by path length) node with utility > 0, both ends included; all False
    when no such node is reachable."""
    n_nodes = len(graph.node_ids)
    out = np.zeros((len(start_idx), n_nodes), dtype=bool)
    targets = np.flatnonzero(has_utility)
    if len(targets) == 0 or n_nodes == 0:
        return out
    # one multi-source search from all targets (edges are symmetric): every node learns
    # its distance to, and the first step towards, its nearest target
    dist, pred, _ = dijkstra(graph.adjacency(), directed=False, indices=targets, return_predecessors=True,
                             min_only=True)
    for i, s in enumerate(np.asarray(start_idx).tolist()):
        if not np.isfinite(dist[s]):
            continue
        node = s
        out[i, node] = True
        while pred[node] >= 0:
            node = int(pred[node])
            out[i, node] = True
    return out


def build_observations(
    graph: ViewpointGraph,
    layout: NodeLayout,
    agent_nodes: np.ndarray,
    failed: np.ndarray,
    shared: np.ndarray,
    position_scale: float,
) -> list[Observation]:
    """Assemble per-agent observations from ``shared`` (N, 8) features (the TEAM_COLUMNS
    filled; the AGENT_COLUMNS are set here per agent)."""
    ids = graph.node_ids
    xy = layout.xy[ids]
    node_xy = xy.astype(np.float32)
    node_xy.setflags(write=False)  # shared by every agent's observation
    neighbors = graph.neighbors
    idx = graph.index_of[agent_nodes]
    has_util = shared[:, COL_UTILITY] > 0
    guide = guideposts(graph, idx, has_util)
    obs = []
    n = len(agent_nodes)
    for i in range(n):
        f = shared.copy()
        rel = (xy - layout.xy[agent_nodes[i]]) / position_scale
        f[:, COL_DX] = rel[:, 0]
        f[:, COL_DY] = rel[:, 1]
        f[:, COL_GUIDEPOST] = guide[i]
        others = np.delete(idx, i)
        f[others, COL_OCCUPANCY] = 1.0
        cur = int(idx[i])
        if failed[i]:
            mask = np.zeros(N_SLOTS, dtype=bool)
            mask[STAY_SLOT] = True
        else:
            mask = neighbors[cur] >= 0
        obs.append(
            Observation(
                node_ids=ids,
                node_xy=node_xy,
                features=f,
                neighbors=neighbors,
                current=cur,
                agent_index=i,
                agent_nodes=idx.copy(),
                action_mask=mask,
            )
        )
    return obs
