"""The planner interface and the read-only belief view handed to planners.

A planner turns the team's observations (one ``Observation`` per agent, see
``viper_sim/pursuit/README.md``) into one action slot per agent (0..24, slot 12 =
stay). Baselines that reason about frontiers and visibility (Durham, greedy) also
receive a :class:`BeliefView`: the shared map *belief* of the team, never the
ground truth. See ``viper_sim/planners/README.md``. Planners are built by name in
``viper_sim/planners/registry.py``; this module imports no planner.
"""

from __future__ import annotations

import hashlib
from typing import Sequence

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.pursuit import BELIEF_FREE, BELIEF_OCCUPIED
from viper_sim.pursuit import UNKNOWN as BELIEF_UNKNOWN


def _read_only(a: np.ndarray) -> np.ndarray:
    v = np.asarray(a).view()
    v.flags.writeable = False
    return v


class BeliefView:
    """What the team knows, read live from a ``World`` (read-only numpy views).

    Exposes the belief grid, the cleared area, the frontiers, the agents, the
    viewpoint graph and the sensing parameters; it deliberately has no access to
    the ground-truth map (``world.map`` stays hidden). ``grid`` is an
    ``OccupancyMap`` of the *belief's* occupied cells, for the cell <-> world
    conversions of ``viper_sim.maps.occupancy``.
    """

    def __init__(self, world) -> None:
        self._world = world
        occ = world.map
        # Conversion helper only: same cell size and origin, cells are not the truth.
        self._grid = OccupancyMap(np.zeros(occ.shape, dtype=np.uint8), occ.cell_size, occ.origin, None, occ.name,
                                  occ.sensor_range)
        cfg = world.config
        self.sensor_range = float(world.sensor_range)
        self.utility_range = float(cfg.utility_range)
        self.node_spacing = float(cfg.node_spacing)
        self.sense_spacing = float(cfg.sense_spacing)  # metres between a move's sensing points
        self.evader_speed = cfg.evader_speed
        self.n_agents = int(cfg.n_agents)
        self.frontier_block = int(getattr(cfg, "frontier_block", 1))

    @property
    def grid(self) -> OccupancyMap:
        return self._grid

    @property
    def belief(self) -> np.ndarray:
        return _read_only(self._world.belief)

    @property
    def cleared(self) -> np.ndarray:
        return _read_only(self._world.cleared)

    @property
    def frontier(self) -> np.ndarray:
        return _read_only(self._world.frontier)

    @property
    def uncovered_frontier(self) -> np.ndarray:
        return _read_only(self._world.uncovered_frontier)

    @property
    def agent_xy(self) -> np.ndarray:
        return _read_only(self._world.agent_xy)

    @property
    def agent_nodes(self) -> np.ndarray:
        return _read_only(self._world.agent_nodes)

    @property
    def failed_agents(self) -> frozenset[int]:
        return frozenset(int(i) for i in np.flatnonzero(np.asarray(self._world.failed_agents, dtype=bool)))

    @property
    def step_count(self) -> int:
        return int(self._world.step_count)

    @property
    def agent_footprints(self) -> list[np.ndarray]:
        """Each agent's end-point footprint F_i(t) (flat cells; empty for a failed agent): what it sensed."""
        return [_read_only(f) for f in self._world.agent_footprints]

    def belief_world(self, footprints=None, belief: np.ndarray | None = None):
        """A copy of the world played on the team's belief, for planners that search ahead
        (``planners/search.py``); stepping it never changes the world. Built from what the team knows
        only (belief, cleared area, footprints, agents, the nodes of its graph):

        - it moves, and contamination spreads, through every cell not known to be an obstacle (unknown
          space may hold free passages and an evader);
        - its sensor sees through known free cells only (sight stops at unknown cells, so a simulated
          step never clears what the team could not be sure to see);
        - the nodes the team knows stay in their cells; lattice points not yet known are placed on the
          belief with unknown taken as free.

        ``footprints``: (k, 2) cells -> flat footprints on that sight (known free cells, diagonal gaps
        sealed), e.g. ``belief_sight.BeliefSight.certain``, a cache kept across decisions. ``belief``: a
        planning copy of the team's belief to build it on instead (e.g. with ``search.UnseenWalls``' walls),
        which may only turn unknown cells into occupied ones. With conservative clearing the copy senses with
        the team's last margins (:attr:`margins`)."""
        w = self._world
        occ = w.map
        own = np.asarray(w.belief)
        if belief is None:
            belief = own
        else:
            belief = np.asarray(belief)
            if belief.shape != own.shape or ((belief != own) & ~((own == BELIEF_UNKNOWN)
                                                                 & (belief == BELIEF_OCCUPIED))).any():
                raise ConfigError("BeliefView.belief_world(belief): expected the team's belief with at most "
                                  "unknown cells turned occupied.")
        blocked = (belief == BELIEF_OCCUPIED).astype(np.uint8)
        bw = w.fork(OccupancyMap(blocked, occ.cell_size, occ.origin, None, f"belief of {occ.name}", occ.sensor_range),
                    sight_free=belief == BELIEF_FREE, footprints=footprints, observations=False)
        # conservative clearing: the copy senses (steps and previews) with the margins of the team's last step, the
        # best guess of the next step's, so a plan never counts on a gap held by a footprint the team cannot vouch for
        bw.plan_margins = self.margins
        return bw

    @property
    def margins(self) -> np.ndarray | None:
        """(n,) metres each agent's footprint was shrunk by in its last step (conservative clearing; zeros after a
        nominal step or none), read-only."""
        m = getattr(self._world, "_arrival_margins", None)
        return None if m is None else _read_only(m)

    def node_cells(self, node_ids) -> np.ndarray:
        """(k, 2) (row, col) of the given node ids (the cell an agent at that node senses from)."""
        return self._world.graph.node_cell(node_ids)

    def point_cells(self, xy) -> np.ndarray:
        """(k, 2) (row, col) of world points, clipped to the map."""
        rc = self._grid.world_to_cell(np.asarray(xy, dtype=float).reshape(-1, 2))
        rc[:, 0] = np.clip(rc[:, 0], 0, self._grid.rows - 1)
        rc[:, 1] = np.clip(rc[:, 1], 0, self._grid.cols - 1)
        return rc


def observation_digest(observations: Sequence) -> bytes:
    """A digest of what the team observes (node features, node ids, every agent's node): equal digests
    mean a deterministic planner would decide the same. For the planners' loop breakers."""
    o = observations[0]
    h = hashlib.blake2b(np.ascontiguousarray(o.features).tobytes(), digest_size=16)
    h.update(np.ascontiguousarray(o.node_ids, np.int64).tobytes())
    h.update(np.ascontiguousarray(o.agent_nodes, np.int64).tobytes())  # the other agents' columns follow
    return h.digest()


class Planner:
    """Base class. Subclasses implement :meth:`plan`; :meth:`reset` re-seeds them.

    ``needs_belief``: True when :meth:`plan` requires a :class:`BeliefView`.
    """

    name = "planner"
    needs_belief = False

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self._sight = None  # footprint memory of baselines that use viper_sim.planners.belief_sight

    def plan(self, observations: Sequence, belief: BeliefView | None = None) -> np.ndarray:
        """Return int64 (n,) action slots, one per agent (index i = agent i)."""
        raise NotImplementedError

    def _require_belief(self, belief: BeliefView | None) -> BeliefView:
        if belief is None:
            raise ConfigError(f"the {self.name} planner needs the team's belief view; "
                              "call plan(observations, BeliefView(world)).")
        return belief
