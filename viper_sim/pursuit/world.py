"""The 2D pursuit-evasion world: belief, clearing, recontamination, graph, observations.

One decision step (``step`` or ``step_to``):

1. failures whose condition now holds take effect (the agent stops moving and sensing);
2. conflicts are resolved (two agents on one node: the lower index keeps it, the other
   takes the unclaimed neighbour of its own node nearest to that target; agents that
   have failed claim their nodes first);
3. every working agent moves along the straight segment to its target and senses at
   points every ``sense_spacing`` metres along it and at its end (en-route sensing);
   the union of all these footprints is the *swept* area, the union of the end-point
   footprints is the team footprint F(t+1);
4. the belief learns the swept area (unknown mode);
5. recontamination: S = F(t) AND F(t+1) (paper eq. 1: only what was seen both before
   and after the move guards; cells seen only in passing do not), and contamination
   spreads from every contaminated free cell (unknown free cells included) through
   free cells outside S: without limit, or ``evader_speed`` metres for a bounded evader;
6. then the swept free cells become cleared (spread first, then this step's seen area,
   as in the paper);
7. frontiers (cleared cells 4-adjacent to contaminated free cells) and uncovered
   frontiers (frontier cells outside F(t+1)), the graph, metrics, reward and the next
   observations follow.
"""

from __future__ import annotations

import copy
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage

from viper_sim.errors import ViperError
from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.pursuit.clearing import (
    frontier_mask,
    frontier_points,
    guaranteed_footprints,
    sense_cells,
    spread_bounded,
    spread_steps,
    spread_unbounded,
)
from viper_sim.pursuit.config import WorldConfig
from viper_sim.pursuit.graph import N_SLOTS, NodeLayout, ViewpointGraph
from viper_sim.pursuit.observation import (
    COL_CLEARED,
    COL_COUNTERFACTUAL,
    COL_UNCOVERED,
    COL_UTILITY,
    N_FEATURES,
    Observation,
    build_observations,
    node_utilities,
)
from viper_sim.pursuit.visibility import LineTable, VisibilityFan, seal_diagonal_gaps

UNKNOWN = np.uint8(0)
BELIEF_FREE = np.uint8(1)
BELIEF_OCCUPIED = np.uint8(2)


@dataclass
class StepResult:
    observations: list[Observation]
    reward: float
    done: bool
    success: bool
    info: dict = field(default_factory=dict)


class _MapCache:
    """Everything that depends on the map and the config only (reused across resets)."""

    def __init__(self, occ_map: OccupancyMap, cfg: WorldConfig, sight_free: np.ndarray | None = None,
                 kept_nodes: tuple[np.ndarray, np.ndarray] | None = None, footprint_source=None):
        self.map = occ_map
        self.rows, self.cols = occ_map.shape
        self.cell = occ_map.cell_size
        self.free = occ_map.free.copy()
        self.free.setflags(write=False)
        self.free_flat = self.free.ravel()
        self.n_free = np.count_nonzero(self.free)
        if self.n_free == 0:
            raise ViperError(f"{occ_map.name}: the map has no free cell, so there is nothing to clear.")
        self.truth_belief = np.where(self.free, BELIEF_FREE, BELIEF_OCCUPIED).astype(np.uint8).ravel()
        sensor_range = occ_map.sensor_range if occ_map.sensor_range is not None else cfg.sensor_range
        self.sensor_range = float(sensor_range)
        self.fan = VisibilityFan(self.sensor_range / self.cell, occ_map.shape)
        self.sight = self.fan.padded(seal_diagonal_gaps(self.free if sight_free is None else sight_free))
        self.footprint_source = footprint_source  # (k, 2) cells -> footprints, replacing the fan and the cache
        self.layout = NodeLayout(occ_map, cfg.node_spacing, kept=kept_nodes)
        self.lines = LineTable(int(np.ceil(cfg.utility_range / self.cell)), self.cols)
        self.truth_graph = ViewpointGraph(self.layout)
        self.truth_graph.update(self.free_flat)
        # nearest free cell of every cell (to sense from when a flown position drifts into a wall)
        _, (nr, nc) = ndimage.distance_transform_edt(~self.free, return_indices=True)
        self.nearest_free = (nr * self.cols + nc).ravel()
        labels, _ = ndimage.label(self.free)
        self.free_labels = labels.ravel()
        self.footprints: OrderedDict[int, np.ndarray] = OrderedDict()
        self.cache_size = cfg.footprint_cache

    def footprint_list(self, cells_flat: np.ndarray) -> list[np.ndarray]:
        """Ground-truth footprints (flat cell indices) from the given free cells, cached."""
        if self.footprint_source is not None:
            return self.footprint_source(np.stack(np.divmod(np.asarray(cells_flat, np.int64), self.cols), axis=1))
        out: list[np.ndarray | None] = [None] * len(cells_flat)
        missing = []
        for i, c in enumerate(cells_flat.tolist()):
            fp = self.footprints.get(c)
            if fp is None:
                missing.append(i)
            else:
                self.footprints.move_to_end(c)
                out[i] = fp
        if missing:
            uniq = np.unique(cells_flat[missing])
            rc = np.stack(np.divmod(uniq, self.cols), axis=1)
            fps = self.fan.footprints(self.sight, rc)
            new = dict(zip(uniq.tolist(), fps))
            for i in missing:
                out[i] = new[int(cells_flat[i])]
            if self.cache_size:
                for c, fp in new.items():
                    fp = fp.astype(np.int32)
                    self.footprints[c] = fp
                if len(self.footprints) > self.cache_size:
                    for _ in range(len(self.footprints) - self.cache_size):
                        self.footprints.popitem(last=False)
        return out  # type: ignore[return-value]


class World:
    """See the module doc and viper_sim/pursuit/README.md (the contract)."""

    def __init__(self, occ_map: OccupancyMap, config: WorldConfig | None = None, seed: int | None = None):
        self.config = config if config is not None else WorldConfig()
        self._rng = np.random.default_rng(seed)
        self._cache = _MapCache(occ_map, self.config)
        self._spread_cells = (None if self.config.evader_speed is None
                              else spread_steps(self.config.evader_speed, occ_map.cell_size))
        self._ready = False
        self._lazy_observations = False  # see fork(observations=False)
        self._sense_margins = None  # step_to's margins, for that step only
        # a planner's copy senses every step and preview with these (BeliefView.belief_world); None: as given
        self.plan_margins = None

    # ------------------------------------------------------------------ state
    @property
    def map(self) -> OccupancyMap:
        return self._cache.map

    @property
    def layout(self) -> NodeLayout:
        return self._cache.layout

    @property
    def free(self) -> np.ndarray:
        """Ground-truth free cells (bool, rows x cols; read only)."""
        return self._cache.free

    @property
    def free_cells(self) -> int:
        """Number of ground-truth free cells."""
        return self._cache.n_free

    @property
    def sensor_range(self) -> float:
        return self._cache.sensor_range

    @property
    def truth_graph(self) -> ViewpointGraph:
        """The graph over the whole ground-truth free space (what the privileged critic sees)."""
        return self._cache.truth_graph

    def set_map(self, occ_map: OccupancyMap) -> None:
        """Use another map from the next ``reset`` on."""
        self._cache = _MapCache(occ_map, self.config)
        self._spread_cells = (None if self.config.evader_speed is None
                              else spread_steps(self.config.evader_speed, occ_map.cell_size))
        self._ready = False

    # ------------------------------------------------------------------ reset
    def reset(self, start_nodes=None, seed: int | None = None) -> list[Observation]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        c = self._cache
        cfg = self.config
        n = cfg.n_agents
        if start_nodes is None:
            nodes = self._draw_start_nodes()
        else:
            nodes = np.asarray(start_nodes, dtype=np.int64).reshape(-1)
            if len(nodes) != n:
                raise ViperError(f"reset(start_nodes=...): expected {n} node ids, got {len(nodes)}.")
            if len(np.unique(nodes)) != n:
                raise ViperError(f"reset(start_nodes={nodes.tolist()}): node ids must be distinct.")
            bad = [int(x) for x in nodes if not (0 <= x < c.layout.n_lattice and c.layout.valid[x])]
            if bad:
                raise ViperError(f"reset(start_nodes=...): {bad} are not nodes of map {c.map.name} "
                                 "(no free cell there).")
        self.belief = (c.truth_belief.reshape(c.rows, c.cols).copy() if cfg.known_map
                       else np.zeros((c.rows, c.cols), dtype=np.uint8))
        self.cleared = np.zeros((c.rows, c.cols), dtype=bool)
        self.agent_nodes = nodes.copy()
        self.agent_xy = c.layout.xy[nodes].copy()
        self.failed_agents = np.zeros(n, dtype=bool)
        self._arrival_margins = np.zeros(n)  # each agent's margin at its last arrival (step_to), 0: exact
        self.step_count = 0
        self.done = False
        self.success = False
        self._agent_lengths = np.zeros(n)
        self._trajectory_length = 0.0
        self.graph = ViewpointGraph(c.layout)
        cells = c.layout.cell_flat[nodes]
        fps = c.footprint_list(cells)
        seen = np.zeros(c.rows * c.cols, dtype=bool)
        for fp in fps:
            seen[fp] = True
        self.agent_footprints = [np.asarray(fp, dtype=np.int64) for fp in fps]
        self._seen_now = seen.reshape(c.rows, c.cols)
        if not cfg.known_map:
            self.belief.ravel()[seen] = c.truth_belief[seen]
        self.cleared.ravel()[seen & c.free_flat] = True
        self._finish_update(newly=np.count_nonzero(self.cleared), lost=0, step_length=0.0, end_nodes=nodes)
        self._ready = True
        return self.observe()

    def _draw_start_nodes(self) -> np.ndarray:
        c = self._cache
        n = self.config.n_agents
        lay = c.layout
        valid = np.flatnonzero(lay.valid)
        if c.map.start is not None:
            r, col = c.map.start
            anchor_flat = r * c.cols + col
        else:
            # no marker: a random free cell of the largest free component
            counts = np.bincount(c.free_labels)
            counts[0] = 0
            comp_cells = np.flatnonzero(c.free_labels == int(np.argmax(counts)))
            anchor_flat = int(comp_cells[self._rng.integers(len(comp_cells))])
        comp = c.free_labels[anchor_flat]
        cand = valid[c.free_labels[lay.cell_flat[valid]] == comp]
        if len(cand) < n:
            raise ViperError(f"{c.map.name}: the free space around the start holds {len(cand)} nodes, "
                             f"fewer than the {n} agents.")
        anchor_xy = c.map.cell_to_world(np.divmod(anchor_flat, c.cols))
        d = np.linalg.norm(lay.xy[cand] - anchor_xy[None, :], axis=1)
        near = cand[np.argsort(d, kind="stable")[: max(2 * n, n + 2)]]
        return np.sort(self._rng.choice(near, size=n, replace=False)).astype(np.int64)

    # ------------------------------------------------------------------ stepping
    def resolve_actions(self, actions) -> np.ndarray:
        """The node ids the agents would reach with these slots, after conflict resolution
        (pure: nothing changes). Raises ViperError for a slot without an edge."""
        self._check_running()
        n = self.config.n_agents
        actions = np.asarray(actions).reshape(-1)
        if len(actions) != n or not np.issubdtype(actions.dtype, np.integer):
            raise ViperError(f"step(actions): expected {n} integer slots in 0..24, got {actions.tolist()}.")
        nb = self.graph.neighbors_lattice
        wanted = np.empty(n, dtype=np.int64)
        for i in range(n):
            a = int(actions[i])
            if self.failed_agents[i]:
                wanted[i] = self.agent_nodes[i]
                continue
            if not 0 <= a < N_SLOTS or nb[self.agent_nodes[i], a] < 0:
                raise ViperError(f"step(actions): agent {i} chose slot {a}, which has no edge from node "
                                 f"{int(self.agent_nodes[i])} (check action_mask).")
            wanted[i] = nb[self.agent_nodes[i], a]
        return self._resolve_conflicts(wanted)

    def step(self, actions) -> StepResult:
        """Every agent moves to the neighbour in slot ``actions[i]`` (0..24, 12 = stay)."""
        self._check_running()
        self._apply_failures()
        targets = self.resolve_actions(actions)
        return self._advance(self._cache.layout.xy[targets], targets)

    def step_to(self, targets_xy, margins=None) -> StepResult:
        """The agents arrived at these world points (n, 2): sense along the way from where
        they were, then snap each to the nearest graph node for the next observation.
        Failed agents stay where they are whatever is given. ``margins`` (n,) metres: each
        agent may truly be anywhere within its margin of the given point, so it clears and
        guards only what it sees from all of that disk (``clearing.guaranteed_footprints``:
        conservative clearing); None or 0: the nominal footprint."""
        self._check_running()
        n = self.config.n_agents
        t = np.asarray(targets_xy, dtype=float)
        if t.shape != (n, 2) or not np.isfinite(t).all():
            raise ViperError(f"step_to(targets_xy): expected a finite ({n}, 2) array of world metres, "
                             f"got shape {t.shape}.")
        if margins is not None:
            margins = np.asarray(margins, dtype=float).reshape(-1)
            if margins.shape != (n,) or not (np.isfinite(margins) & (margins >= 0)).all():
                raise ViperError(f"step_to(margins): expected {n} finite margins >= 0 (metres), "
                                 f"got {margins.tolist()}.")
        self._apply_failures()
        t = np.where(self.failed_agents[:, None], self.agent_xy, t)
        self._sense_margins = margins  # read by _transition for this step only (step() and preview() sense nominally)
        try:
            result = self._advance(t, None)
        finally:
            self._sense_margins = None
        self._arrival_margins = np.zeros(n) if margins is None else margins.copy()
        return result

    def _check_running(self) -> None:
        if not self._ready:
            raise ViperError("World.step: call reset() first.")
        if self.done:
            raise ViperError("World.step: the episode is over (done); call reset().")

    def apply_failures(self, also=None) -> np.ndarray:
        """Mark the agents whose ``AgentFailure`` triggers now (what ``step`` does first), plus
        those flagged in ``also`` (n,) bool; returns ``failed_agents``. For runners that move
        the agents themselves before ``step_to`` (missions: a failed drone must not fly)."""
        self._check_running()
        self._apply_failures()
        if also is not None:
            self.failed_agents |= np.asarray(also, dtype=bool).reshape(-1)
        return self.failed_agents

    def _apply_failures(self) -> None:
        m = self.metrics
        for f in self.config.failures:
            if not self.failed_agents[f.agent] and f.triggered(self.step_count, m["cleared_rate"], m["explored_rate"]):
                self.failed_agents[f.agent] = True

    def _resolve_conflicts(self, wanted: np.ndarray) -> np.ndarray:
        n = len(wanted)
        lay = self._cache.layout
        nb = self.graph.neighbors_lattice
        out = wanted.copy()
        claimed: set[int] = {int(self.agent_nodes[i]) for i in range(n) if self.failed_agents[i]}
        for i in range(n):
            if self.failed_agents[i]:
                continue
            t = int(wanted[i])
            if t in claimed:
                options = [int(x) for x in nb[self.agent_nodes[i]] if x >= 0 and int(x) not in claimed]
                if options:
                    d = np.linalg.norm(lay.xy[options] - lay.xy[t][None, :], axis=1)
                    t = options[int(np.argmin(d))]
                else:
                    t = int(self.agent_nodes[i])  # boxed in: stay (may share a node)
            out[i] = t
            claimed.add(t)
        return out

    def _transition(self, end_xy: np.ndarray) -> dict:
        """What a move of the working agents to ``end_xy`` would do (state untouched)."""
        c = self._cache
        cfg = self.config
        n = cfg.n_agents
        active = ~self.failed_agents
        start_xy = self.agent_xy
        lengths = np.where(active, np.linalg.norm(end_xy - start_xy, axis=1), 0.0)
        # sensing points: every sense_spacing metres along each move, end included
        origins, is_end, owner = [], [], []
        for i in np.flatnonzero(active):
            k = max(1, int(np.ceil(lengths[i] / cfg.sense_spacing - 1e-9)))
            f = np.arange(1, k + 1) / k
            origins.append(start_xy[i][None, :] + f[:, None] * (end_xy[i] - start_xy[i])[None, :])
            e = np.zeros(k, dtype=bool)
            e[-1] = True
            is_end.append(e)
            owner.append(np.full(k, i))
        rows, cols = c.rows, c.cols
        n_cells = rows * cols
        sweep = np.zeros(n_cells, dtype=bool)
        f_new = np.zeros(n_cells, dtype=bool)
        footprints = [np.zeros(0, dtype=np.int64) for _ in range(n)]
        if origins:
            pts = np.concatenate(origins)
            ends = np.concatenate(is_end)
            owners = np.concatenate(owner)
            cells = sense_cells(c.map, c.nearest_free, pts)
            fps = c.footprint_list(cells)
            margins = self._sense_margins if self._sense_margins is not None else self.plan_margins
            start = self._arrival_margins
            if margins is not None and ((margins > 0).any() or (start > 0).any()):
                # an en-route point of the believed path matches the true path at the same fraction, which runs
                # from within the last arrival's margin to within this one's: it is as sure as the larger of the
                # two (a sigma may fall between arrivals), and the truth senses within sense_spacing / 2 of that
                # point: en-route margins grow by that much
                route = np.maximum(margins, start)[owners]
                point_margins = np.where(ends, margins[owners],
                                         route + np.where(route > 0, cfg.sense_spacing / 2, 0.0))
                fps = guaranteed_footprints(pts, point_margins, c.footprint_list, c.map, c.sensor_range, nominal=fps,
                                            nearest_free=c.nearest_free)
            for fp, e, i in zip(fps, ends, owners):
                sweep[fp] = True
                if e:
                    f_new[fp] = True
                    footprints[i] = np.asarray(fp, dtype=np.int64)
        old_cleared = self.cleared
        guard = self._seen_now.ravel() & f_new
        passable = (c.free_flat & ~guard).reshape(rows, cols)
        contaminated = c.free & ~old_cleared
        if self._spread_cells is None:
            contaminated = spread_unbounded(contaminated, passable)
        else:
            contaminated = spread_bounded(contaminated, passable, self._spread_cells)
        cleared = c.free & ~contaminated
        cleared.ravel()[sweep & c.free_flat] = True
        return {
            "sweep": sweep,
            "seen_now": f_new.reshape(rows, cols),
            "footprints": footprints,
            "cleared": cleared,
            "lengths": lengths,
            "newly": np.count_nonzero(cleared & ~old_cleared),
            "lost": np.count_nonzero(old_cleared & ~cleared),
        }

    def preview(self, target_nodes) -> dict:
        """What ``step`` to these node ids (one per agent, as after conflict resolution)
        would give, without changing anything: ``newly_cleared``, ``recontaminated``,
        ``step_length``, ``cleared_rate``, ``success`` and ``reward``. Failed agents stay.
        For lookahead planners and experts: same code path as ``step``."""
        self._check_running()
        t = np.asarray(target_nodes, dtype=np.int64).reshape(-1)
        n = self.config.n_agents
        if len(t) != n or not all(0 <= x < self.layout.n_lattice and self.layout.valid[x] for x in t):
            raise ViperError(f"preview(target_nodes={t.tolist()}): expected {n} node ids of this map.")
        end_xy = np.where(self.failed_agents[:, None], self.agent_xy, self.layout.xy[t])
        tr = self._transition(end_xy)
        step_length = float(tr["lengths"].max())
        n_cleared = np.count_nonzero(tr["cleared"])
        success = n_cleared == self._cache.n_free
        reward = self._reward(tr["newly"], tr["lost"], step_length, success)
        return {
            "newly_cleared": tr["newly"],
            "recontaminated": tr["lost"],
            "step_length": step_length,
            "cleared_rate": n_cleared / self._cache.n_free,
            "success": bool(success),
            "reward": float(reward),
        }

    def _reward(self, newly: int, lost: int, step_length: float, success: bool) -> float:
        """The team's shared reward for one step: per cell newly cleared minus recontaminated,
        minus per metre of the longest step, plus the success bonus."""
        cfg = self.config
        reward = cfg.reward_per_cell * (newly - lost) - cfg.reward_per_metre * step_length
        return reward + cfg.reward_success if success else reward

    def fork(self, occ_map: OccupancyMap | None = None, *, sight_free: np.ndarray | None = None,
             footprints=None, observations: bool = True) -> "World":
        """An independent copy of the current state to simulate ahead on (search planners, teachers):
        stepping the copy never changes this world. It shares this world's map caches.

        With ``occ_map`` (same shape, cell size and origin) the copy plays on that map instead, as a
        *known* map, with no scheduled failures (the agents failed so far stay failed): e.g. the belief
        with unknown space taken as free, for a planner that may not see the truth. The team's current
        footprint and cleared area carry over (cleared cells must be free there). Every node of this
        world's graph keeps its cell (the node layout of ``occ_map`` alone could place it elsewhere);
        the other lattice points are placed on ``occ_map``. ``sight_free`` (bool, rows x cols; default
        ``occ_map``'s free cells) is what the sensor sees through there, e.g. only the known free cells
        of a belief; ``footprints`` ((k, 2) cells -> list of flat footprints) replaces the copy's own
        footprint computation (a planner's footprint cache kept across decisions), and must agree with
        ``sight_free``. ``observations=False``: the copy and its own forks build observations only when
        ``observe()`` asks (a step's result then holds None), for searches that read rewards only."""
        if not self._ready:
            raise ViperError("World.fork: call reset() first.")
        if occ_map is None and (sight_free is not None or footprints is not None):
            raise ViperError("World.fork: sight_free and footprints need the map the copy plays on (occ_map).")
        twin = object.__new__(World)
        twin.__dict__.update(self.__dict__)
        twin._rng = copy.deepcopy(self._rng)
        for name in ("belief", "cleared", "agent_nodes", "agent_xy", "failed_agents", "_agent_lengths", "_seen_now"):
            setattr(twin, name, getattr(self, name).copy())
        twin.agent_footprints = list(self.agent_footprints)
        twin.metrics = dict(self.metrics)
        twin._lazy_observations = self._lazy_observations or not observations
        if occ_map is None:
            twin.graph = copy.copy(self.graph)  # the layout is shared; what update() changes in place is copied
            for name in ("exists", "neighbors_lattice", "_pending"):
                setattr(twin.graph, name, getattr(self.graph, name).copy())
            return twin
        c = self._cache
        if occ_map.shape != (c.rows, c.cols) or occ_map.cell_size != c.cell or occ_map.origin != c.map.origin:
            raise ViperError(f"World.fork: {occ_map.name} must have this world's shape {(c.rows, c.cols)}, "
                             f"cell size {c.cell} m and origin {c.map.origin}.")
        if (self.cleared & ~occ_map.free).any():
            raise ViperError(f"World.fork: {occ_map.name} blocks cells this world has cleared.")
        twin.config = replace(self.config, known_map=True, failures=())
        if sight_free is not None:
            sight_free = np.asarray(sight_free, dtype=bool)
            if sight_free.shape != (c.rows, c.cols):
                raise ViperError(f"World.fork: sight_free must have this world's shape {(c.rows, c.cols)}, "
                                 f"got {sight_free.shape}.")
        ids = self.graph.node_ids
        if not occ_map.free.ravel()[c.layout.cell_flat[ids]].all():
            raise ViperError(f"World.fork: {occ_map.name} blocks cells of nodes this world's graph has.")
        twin._cache = _MapCache(occ_map, twin.config, sight_free=sight_free,
                                kept_nodes=(ids, c.layout.cell_rc[ids]), footprint_source=footprints)
        twin.belief = twin._cache.truth_belief.reshape(c.rows, c.cols).copy()
        twin.graph = ViewpointGraph(twin._cache.layout)
        twin._finish_update(newly=0, lost=0, step_length=float(self.metrics["step_length"]), end_nodes=self.agent_nodes)
        return twin

    def _advance(self, end_xy: np.ndarray, end_nodes: np.ndarray | None) -> StepResult:
        c = self._cache
        cfg = self.config
        n = cfg.n_agents
        tr = self._transition(end_xy)
        self.agent_footprints = tr["footprints"]
        if not cfg.known_map:
            sweep = tr["sweep"]
            self.belief.ravel()[sweep] = c.truth_belief[sweep]
        self.cleared = tr["cleared"]
        self._seen_now = tr["seen_now"]
        newly, lost, lengths = tr["newly"], tr["lost"], tr["lengths"]
        # move
        self.agent_xy = end_xy.copy()
        self._agent_lengths += lengths
        step_length = float(lengths.max()) if n else 0.0
        self._trajectory_length += step_length
        self.step_count += 1
        self._finish_update(newly=newly, lost=lost, step_length=step_length, end_nodes=end_nodes)
        m = self.metrics
        reward = self._reward(newly, lost, step_length, self.success)
        self.done = bool(self.success or self.step_count >= cfg.max_steps or self._trajectory_length > cfg.max_length)
        info = dict(m)
        info["truncated"] = bool(self.done and not self.success)
        return StepResult(self._observations, float(reward), self.done, bool(self.success), info)

    def _finish_update(self, newly: int, lost: int, step_length: float, end_nodes: np.ndarray | None) -> None:
        c = self._cache
        self.frontier = frontier_mask(self.cleared, c.free)
        self.uncovered_frontier = self.frontier & ~self._seen_now
        belief_free = self.belief.ravel() == BELIEF_FREE
        self.graph.update(belief_free)
        if end_nodes is None:
            # arrived at arbitrary points: snap to the nearest node
            end_nodes = np.array([self.graph.nearest_node(p) for p in self.agent_xy], dtype=np.int64)
        self.agent_nodes = np.asarray(end_nodes, dtype=np.int64).copy()
        n_cleared = np.count_nonzero(self.cleared)
        self.success = n_cleared == c.n_free
        self.metrics = {
            "cleared_rate": n_cleared / c.n_free,
            "explored_rate": np.count_nonzero(belief_free) / c.n_free,
            "trajectory_length": float(self._trajectory_length),
            "agent_lengths": self._agent_lengths.copy(),
            "step_length": float(step_length),
            "steps": int(self.step_count),
            "newly_cleared": int(newly),
            "recontaminated": int(lost),
            "success": bool(self.success),
            "frontier_cells": np.count_nonzero(self.frontier),
            "uncovered_frontier_cells": np.count_nonzero(self.uncovered_frontier),
        }
        self._counterfactual = None
        self._observations = None if self._lazy_observations else self._build(self.graph, belief_free)
        self._privileged = None

    # ------------------------------------------------------------------ observations
    def observe(self) -> list[Observation]:
        """The current observations (one per agent)."""
        if not self._ready:
            raise ViperError("World.observe: call reset() first.")
        if self._observations is None:  # a fork made with observations=False
            self._observations = self._build(self.graph, self.belief.ravel() == BELIEF_FREE)
        return self._observations

    def observe_privileged(self) -> list[Observation]:
        """The same observations built on the ground-truth graph and line of sight (every
        free cell known), for the privileged critic. Cleared area and frontiers are the real ones."""
        if not self._ready:
            raise ViperError("World.observe_privileged: call reset() first.")
        if self._privileged is None:
            self._privileged = self._build(self._cache.truth_graph, self._cache.free_flat)
        return self._privileged

    def _counterfactual_cleared(self) -> np.ndarray | None:
        """Cleared cells that would stay cleared for one more step were no agent guarding."""
        if self._spread_cells is None:
            return None
        if self._counterfactual is None:
            c = self._cache
            cont = spread_bounded(c.free & ~self.cleared, c.free, self._spread_cells)
            self._counterfactual = (self.cleared & ~cont).ravel()
        return self._counterfactual

    def _build(self, graph: ViewpointGraph, los_free_flat: np.ndarray) -> list[Observation]:
        c = self._cache
        cfg = self.config
        lay = c.layout
        ids = graph.node_ids
        cells = lay.cell_flat[ids]
        pts, pts_unc = frontier_points(self.frontier, self.uncovered_frontier, cfg.frontier_block)
        util, unc = node_utilities(lay, graph, pts, pts_unc, los_free_flat, cfg.utility_range / c.cell, c.lines)
        node_cleared = self.cleared.ravel()[cells]
        util[~node_cleared] = -1.0
        unc[~node_cleared] = -1.0
        shared = np.zeros((len(ids), N_FEATURES), dtype=np.float32)
        shared[:, COL_UTILITY] = util / cfg.utility_scale
        shared[:, COL_UNCOVERED] = unc / cfg.utility_scale
        shared[:, COL_CLEARED] = node_cleared
        cf = self._counterfactual_cleared()
        if cf is not None:
            shared[:, COL_COUNTERFACTUAL] = cf[cells]
        return build_observations(graph, lay, self.agent_nodes, self.failed_agents, shared, cfg.position_scale)

    # ------------------------------------------------------------------ helpers
    def belief_footprints(self, cells_rc, transparent: np.ndarray | None = None) -> list[np.ndarray]:
        """Footprints (flat cell indices, int64) from the given (row, col) cells with this
        world's sensor range, on ``transparent`` (bool rows x cols; default: the belief's
        known-free cells), diagonal gaps sealed as for the real sensor. For planners that
        reason about what the team could see from candidate positions."""
        c = self._cache
        if transparent is None:
            transparent = self.belief == BELIEF_FREE
        transparent = np.asarray(transparent, dtype=bool)
        if transparent.shape != (c.rows, c.cols):
            raise ViperError(f"belief_footprints: transparent must have the map's shape {(c.rows, c.cols)}, "
                             f"got {transparent.shape}.")
        rc = np.asarray(cells_rc, dtype=np.int64).reshape(-1, 2)
        if not c.map.in_bounds(rc).all():
            raise ViperError(f"belief_footprints: cells {rc[~c.map.in_bounds(rc)].tolist()} lie outside "
                             f"the {c.rows} x {c.cols} map.")
        return c.fan.footprints(c.fan.padded(seal_diagonal_gaps(transparent)), rc)


    def node_utility(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(node_ids, utility, uncovered utility) as raw counts (-1 in contaminated space)."""
        obs = self.observe()[0]
        s = self.config.utility_scale
        return obs.node_ids, np.rint(obs.features[:, COL_UTILITY] * s), np.rint(obs.features[:, COL_UNCOVERED] * s)
