"""Beam search over joint moves, several decision steps deep, on a copy of the world.

The core (:class:`JointMoveSearch`) plans on whatever world it is given and never changes
it: it scores candidate moves with ``World.preview`` (the world's own transition) and
looks further ahead on ``World.fork`` copies stepped with ``World.step``. Two users:

- ``--planner search`` / ``search-fast`` / ``search-deep`` / ``recommended`` (:class:`SearchPlanner`,
  here): the world it searches is the team's *belief* (``BeliefView.belief_world``: moves and
  contamination through everything not known to be an obstacle, sight through known free cells only,
  known nodes in their real cells), so it sees nothing the team has not seen, and an
  :class:`ExplorationValue` stands for what unknown space may show; its first move is one the real
  graph allows.
- the privileged DAgger teacher (``viper_sim.learning.search_teacher``) hands it the
  true world instead: every simulated step then reveals what would really be seen.

One search, per decision:

1. *Candidates* at a state: coordinate ascent over the agents (index order), every
   neighbour slot of one agent with the others held at their best so far, each joint
   move scored by its one-step value: the step's reward (``preview``: 1e-3 per cell newly
   cleared minus recontaminated, minus 1/30 per metre of the longest step, plus the
   success bonus) plus a pull of ``pull_per_metre`` per metre of the team's mean graph
   distance to contaminated space (so the team does not stall when no move clears
   anything; the one-step teacher's own term). The ``branch`` best distinct joint moves
   seen are the state's candidates (joint moves putting two agents on one node are skipped).
2. *Beam*: the candidates of the root are stepped on forks; each child's value is the
   reward collected so far plus its pull; the ``beam`` best children are expanded the same
   way, ``depth`` levels in all (the last level scores by ``preview`` only). The first
   joint move of the best leaf is the decision.

Everything is deterministic: fixed agent and slot order, ties kept in generation order.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Sequence

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from viper_sim.errors import ConfigError
from viper_sim.planners.base import BeliefView, Planner, observation_digest
from viper_sim.planners.belief_sight import BeliefSight, sight_for
from viper_sim.pursuit import BELIEF_OCCUPIED
from viper_sim.pursuit import UNKNOWN as BELIEF_UNKNOWN
from viper_sim.pursuit.graph import STAY_SLOT
from viper_sim.typed_config import Checked, bounds, bounds_text


@dataclass(frozen=True)
class SearchSettings(Checked):
    WHAT = "search"

    # decision steps looked ahead (1: the one-step teacher's choice among its candidates)
    depth: int = field(default=3, metadata=bounds(1, 16))
    beam: int = field(default=3, metadata=bounds(1, 16))  # states kept per level
    branch: int = field(default=3, metadata=bounds(1, 16))  # candidate joint moves expanded per state
    # value per metre of mean graph distance to contaminated space
    pull_per_metre: float = field(default=0.3, metadata=bounds(0, 1000, hi_open=True))
    # belief planner only: value of an unknown cell inside an optimistic footprint, as a share of a cleared cell's
    explore: float = field(default=0.3, metadata=bounds(0, 1000, hi_open=True))
    # belief planner only: 1 plans the unknown cells proven walls by the cleared area's behaviour as wall
    # (UnseenWalls); 0: not
    unseen_walls: int = field(default=0, metadata=bounds(0, 1))

    def __post_init__(self) -> None:
        # Checked compares bounds, not types: a depth of 2.5 (a loop count) or a pull of "x" stops here
        for f in fields(self):
            v = getattr(self, f.name)
            integer = f.type in (int, "int")
            if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)):
                raise ConfigError(f"search {f.name} must be {'an integer' if integer else 'a number'} "
                                  f"{bounds_text(f.metadata)}, got {v!r}.")
        super().__post_init__()


# The shipped settings of the belief search (``make_planner("search-fast")``, ...), tuned on validation maps
# 3881-3900 only: results/planner_tuning/README.md. ``search`` is the plain defaults.
SHIPPED: dict[str, SearchSettings] = {
    "search": SearchSettings(),
    "search-fast": SearchSettings(depth=1, beam=1, branch=3, pull_per_metre=0.3, explore=1.0, unseen_walls=1),
    "search-deep": SearchSettings(depth=2, beam=3, branch=3, pull_per_metre=0.3, explore=1.0, unseen_walls=1),
}


def parse_search_spec(spec: str, prefix: str) -> SearchSettings:
    """'PREFIX' or 'PREFIX:depth=3,beam=3,branch=3,pull=0.3,explore=0.3' (any subset) -> settings;
    with ``base`` the unnamed values come from it instead of the defaults."""
    return parse_search_options(spec, prefix, SearchSettings())


def parse_search_options(spec: str, prefix: str, base: "SearchSettings") -> "SearchSettings":
    """The options after ``prefix`` in ``spec`` (see :func:`parse_search_spec`) applied over ``base``."""
    rest = spec[len(prefix):]
    if not rest:
        return base
    if not rest.startswith(":"):
        raise ConfigError(f"planner {spec!r}: expected {prefix} or "
                          f"{prefix}:depth=D,beam=B,branch=K,pull=P,explore=E,walls=0|1.")
    names = {"depth": "depth", "beam": "beam", "branch": "branch", "pull": "pull_per_metre", "explore": "explore",
             "walls": "unseen_walls"}
    kw: dict = {}
    for item in rest[1:].split(","):
        key, _, value = item.partition("=")
        key = key.strip()
        if key not in names or not value.strip():
            raise ConfigError(f"planner {spec!r}: {item!r} is not one of depth=, beam=, branch=, pull=, explore=, "
                              "walls= with a value.")
        try:
            kw[names[key]] = float(value) if key in ("pull", "explore") else int(value)
        except ValueError:
            raise ConfigError(f"planner {spec!r}: {key}={value!r} is not a number.") from None
    return replace(base, **kw)


@dataclass
class _State:
    value: float  # reward collected on the way + pull at the state (what the beam ranks by)
    collected: float  # reward collected on the way (exploration value included)
    first: np.ndarray | None  # the root's joint move (node ids) this state descends from
    world: object  # a fork of the searched world after the moves, or the searched world itself at the root
    explored: np.ndarray | None = None  # unknown cells already counted on the way (flat bool), with an explorer


class ExplorationValue:
    """The value of looking into unknown space, for a search on the team's belief (where sight stops at
    unknown cells, so simulated steps never clear any): ``per_cell`` for each unknown cell inside the
    optimistic footprint (only known obstacles block) of an agent's end node, counted once along a path.

    unknown: flat bool of the belief's unknown cells; footprints: (k, 2) cells -> flat footprints."""

    def __init__(self, unknown: np.ndarray, footprints, per_cell: float):
        self.unknown = np.asarray(unknown, dtype=bool).reshape(-1)
        self.footprints = footprints
        self.per_cell = float(per_cell)
        self._unknown_seen: dict[int, np.ndarray] = {}  # flat cell -> unknown cells of its footprint

    def _unknown_from(self, world, node: int) -> np.ndarray:
        cell = int(world.layout.cell_flat[node])
        hit = self._unknown_seen.get(cell)
        if hit is None:
            fp = np.asarray(self.footprints(world.layout.cell_rc[[node]])[0], np.int64)
            hit = self._unknown_seen[cell] = fp[self.unknown[fp]]
        return hit

    def gain(self, world, targets: np.ndarray, explored: np.ndarray | None) -> tuple[float, np.ndarray]:
        """(value of the new unknown cells these end nodes would look into, those cells (flat ids))."""
        parts = [self._unknown_from(world, int(t)) for t in targets]
        new = np.unique(np.concatenate(parts)) if len(parts) > 1 else parts[0]
        if explored is not None:
            new = new[~explored[new]]
        return self.per_cell * len(new), new

    def counted(self, explored: np.ndarray | None, new: np.ndarray) -> np.ndarray:
        """The cells counted on a path once ``new`` is added (built only for states the beam steps into)."""
        out = np.zeros_like(self.unknown) if explored is None else explored.copy()
        out[new] = True
        return out


class UnseenWalls:
    """Unknown cells the team can tell are not open, contaminated space, from how its cleared area behaved.

    In a step contamination spreads (4-connected) from every free cell not cleared, through every free
    cell not guarded, before the step's sensing clears what it sees; an unknown cell is never cleared (it
    was never seen). So a cell that was cleared before a step, is still cleared after it, and was not seen
    during it proved that its unknown 4-neighbours are not free: they are walls no ray has hit yet (a
    grazing angle, a corner). Planning them as wall keeps the belief search from predicting
    recontamination through them, and from being pulled toward them. "Seen during the step" is taken
    wide: any cell within one cell of the footprint, on the sight through known free cells, of a sensing
    point of a move (every ``sense_spacing`` metres along each agent's straight move, as the world senses;
    a true footprint lies inside that sight). Only the team's own observations are read (cleared area,
    positions, belief), between consecutive decisions (one world step apart)."""

    def __init__(self) -> None:
        self.walls: np.ndarray | None = None  # bool (rows, cols): proven walls
        self._last: tuple[int, np.ndarray, np.ndarray] | None = None  # (step, cleared, agent xy) at the last call

    def update(self, view: BeliefView, certain) -> bool:
        """Take this decision's evidence (repeated calls at one step add nothing); True when walls were added.
        ``certain``: (k, 2) cells -> footprints through known free cells (``BeliefSight.certain``)."""
        step, cleared, xy = view.step_count, np.asarray(view.cleared, bool), np.asarray(view.agent_xy, float)
        if self.walls is None or self.walls.shape != cleared.shape:
            self.walls = np.zeros(cleared.shape, bool)
        last, added = self._last, False
        if last is not None and step == last[0] + 1 and last[1].shape == cleared.shape:
            unknown = np.asarray(view.belief) == BELIEF_UNKNOWN
            pad = np.pad(unknown, 1, constant_values=False)
            by_unknown = pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]
            kept = last[1] & cleared & by_unknown
            if kept.any():
                grid = view.grid
                pts = []
                for a, b in zip(last[2], xy):
                    k = max(1, int(np.ceil(np.linalg.norm(b - a) / view.sense_spacing - 1e-9)))
                    f = np.arange(1, k + 1) / k
                    pts.append(a[None, :] + f[:, None] * (b - a)[None, :])
                cells = np.unique(np.clip(grid.world_to_cell(np.concatenate(pts)), 0,
                                          np.array(cleared.shape) - 1), axis=0)
                seen = np.zeros(cleared.size, bool)
                for fp in certain(cells):
                    seen[fp] = True
                seen = ndimage.binary_dilation(seen.reshape(cleared.shape), structure=np.ones((3, 3), bool))
                kept &= ~seen
                if kept.any():
                    kp = np.pad(kept, 1, constant_values=False)
                    proven = unknown & (kp[:-2, 1:-1] | kp[2:, 1:-1] | kp[1:-1, :-2] | kp[1:-1, 2:]) & ~self.walls
                    if proven.any():
                        self.walls |= proven
                        added = True
        if last is None or step != last[0]:
            self._last = (step, cleared.copy(), xy.copy())
        return added


class JointMoveSearch:
    """See the module doc. ``plan_nodes(world)`` returns the chosen node id per agent."""

    def __init__(self, settings: SearchSettings | None = None):
        self.settings = settings if settings is not None else SearchSettings()
        self._edges_of = None  # (graph, csr matrix of its edges): one distance graph per map
        self.previews = 0  # World.preview calls of the last plan (for benchmarks and tests)

    # ----------------------------------------------------------------- value terms
    def _distance_to_contamination(self, world) -> np.ndarray:
        """Graph distance (m) from every lattice node to the nearest node in contaminated space, over the
        searched world's full graph (``truth_graph``: the true map, or the belief with unknown as free)."""
        g = world.truth_graph
        if self._edges_of is None or self._edges_of[0] is not g:
            a, b, d = g.edge_list()
            n = len(g.node_ids)
            self._edges_of = (g, csr_matrix((np.concatenate([d, d]), (np.concatenate([a, b]), np.concatenate([b, a]))),
                                            shape=(n, n)))
        ids = g.node_ids
        out = np.full(world.layout.n_lattice, np.inf)
        contaminated = ~world.cleared.ravel()[world.layout.cell_flat[ids]]
        if not contaminated.any():
            out[ids] = 0.0
            return out
        out[ids] = dijkstra(self._edges_of[1], directed=False, indices=np.flatnonzero(contaminated), min_only=True)
        return out

    def _pull(self, dist: np.ndarray, targets: np.ndarray) -> float:
        d = dist[targets]
        d = d[np.isfinite(d)]
        return -self.settings.pull_per_metre * float(d.mean()) if len(d) else 0.0

    # ----------------------------------------------------------------- candidates
    def candidates(self, world, neighbor_rows: np.ndarray, explorer: ExplorationValue | None = None,
                   explored: np.ndarray | None = None) -> list[tuple[float, float, np.ndarray, np.ndarray | None]]:
        """The ``branch`` best distinct joint moves from this state: (one-step value, reward, node ids, counted
        newly counted unknown cells or None). The reward includes the explorer's value when one is given.

        neighbor_rows: (n, 25) lattice ids of each agent's neighbour slots (-1: no edge)."""
        n = len(world.agent_nodes)
        failed = np.asarray(world.failed_agents, dtype=bool)
        dist = self._distance_to_contamination(world)
        per_cell = world.config.reward_per_cell
        seen: dict[tuple, tuple[float, float, np.ndarray, np.ndarray | None]] = {}

        def score(t: np.ndarray) -> float:
            key = tuple(int(x) for x in t)
            if key not in seen:
                if len(set(key)) < n:
                    seen[key] = (-np.inf, -np.inf, t, None)  # two agents on one node: the world would re-route one
                else:
                    p = world.preview(t)
                    self.previews += 1
                    reward, new = p["reward"], None
                    if explorer is not None:
                        cells, new = explorer.gain(world, t, explored)
                        reward += per_cell * cells
                    seen[key] = (reward + self._pull(dist, t), reward, t, new)
            return seen[key][0]

        targets = np.asarray(world.agent_nodes, np.int64).copy()
        best = score(targets)
        for i in range(n):
            if failed[i]:
                continue
            row = neighbor_rows[i]
            for k in np.flatnonzero(row >= 0):
                if k == STAY_SLOT:
                    continue
                cand = targets.copy()
                cand[i] = row[k]
                s = score(cand)
                if s > best + 1e-9:
                    best, targets = s, cand
        ranked = sorted((v for v in seen.values() if np.isfinite(v[0])), key=lambda v: -v[0])  # stable: ties keep order
        return ranked[: self.settings.branch]

    # ----------------------------------------------------------------- the beam
    def plan_nodes(self, world, root_neighbors: np.ndarray | None = None,
                   explorer: ExplorationValue | None = None) -> np.ndarray:
        """The node id per agent to move to now (the first of :meth:`ranked_first_moves`)."""
        return self.ranked_first_moves(world, root_neighbors, explorer)[0]

    def ranked_first_moves(self, world, root_neighbors: np.ndarray | None = None,
                           explorer: ExplorationValue | None = None) -> list[np.ndarray]:
        """The distinct first joint moves (node ids per agent) the search reached, best leaf first; staying
        put when it found none. ``world`` is read, previewed and forked, never stepped.

        root_neighbors: (n, 25) neighbour lattice ids allowed for the first move (default: the world's own
        graph); the belief planner passes the real graph's, since its world's graph is optimistic."""
        cfg = self.settings
        self.previews = 0
        beam = [_State(0.0, 0.0, None, world)]
        leaves: list[_State] = []
        for level in range(cfg.depth):
            last = level == cfg.depth - 1
            children: list[_State] = []
            for state in beam:
                w = state.world
                if w.done:
                    leaves.append(state)
                    continue
                own = w.graph.neighbors_lattice[w.agent_nodes]
                nb = root_neighbors if level == 0 and root_neighbors is not None else own
                for value, reward, targets, new in self.candidates(w, nb, explorer, state.explored):
                    first = targets if state.first is None else state.first
                    pull = value - reward
                    collected = state.collected + reward
                    if last:
                        children.append(_State(collected + pull, collected, first, None))
                        continue
                    explored = None if explorer is None else explorer.counted(state.explored, new)
                    children.append(_State(collected + pull, collected, first, _step_fork(w, targets), explored))
            if last:
                leaves.extend(children)
                break
            children.sort(key=lambda s: -s.value)  # stable
            beam = children[: cfg.beam]
            if not beam:
                break
        if not leaves:
            leaves = beam
        ranked: list[np.ndarray] = []
        for leaf in sorted(leaves, key=lambda s: -s.value):  # stable: the first of equals first
            if leaf.first is not None and not any(np.array_equal(leaf.first, r) for r in ranked):
                ranked.append(np.asarray(leaf.first, np.int64))
        return ranked or [np.asarray(world.agent_nodes, np.int64).copy()]


def _step_fork(world, targets: np.ndarray) -> object:
    """A fork of ``world`` stepped to these node ids (``step_to`` their points; the step's reward is the
    preview's, the same transition)."""
    twin = world.fork(observations=False)
    twin.step_to(world.layout.xy[np.asarray(targets, np.int64)])
    return twin


def slots_for(observations: Sequence, targets: np.ndarray) -> np.ndarray:
    """Action slots (one per agent) that move each agent to its target node id; stay where none does."""
    out = np.full(len(observations), STAY_SLOT, np.int64)
    for i, (o, t) in enumerate(zip(observations, targets)):
        row = o.node_ids[np.maximum(o.neighbors[o.current], 0)]
        hit = np.flatnonzero((o.neighbors[o.current] >= 0) & (row == int(t)))
        if len(hit):
            out[i] = int(hit[0])
    return out


def neighbor_rows_of(observations: Sequence) -> np.ndarray:
    """(n, 25) lattice ids of each agent's neighbour slots in the real graph (-1: no edge)."""
    rows = []
    for o in observations:
        nb = o.neighbors[o.current]
        rows.append(np.where(nb >= 0, o.node_ids[np.maximum(nb, 0)], -1))
    return np.asarray(rows, np.int64)


class SearchPlanner(Planner):
    """``--planner search``: the beam search on the team's belief (:meth:`BeliefView.belief_world`).

    The searched world moves and spreads contamination through every cell not known to be an obstacle
    (unknown space may hide an evader and a passage), but its sensor sees through known free cells only,
    so a simulated step clears only what the team could be sure to see; what lies behind unknown space is
    valued by :class:`ExplorationValue` instead (``explore``). Nodes the team knows keep their real cells.
    With ``walls=1`` (on in ``search-fast`` and ``search-deep``) the unknown cells :class:`UnseenWalls` has
    proven to be walls are planned as walls.
    Footprints on the belief are remembered across decisions (``belief_sight.BeliefSight``: only origins
    near a cell that changed are recomputed).

    Loop breaker (as the policy planner's): the search is deterministic, so a team meeting an observation
    it has decided on before would repeat what followed. There, the next-ranked first move the search
    found that was not yet tried at that observation is taken instead; once those are all tried, the
    next of :meth:`_alternatives` (so a team never stays put for good at one observation).

    ``candidate_filter`` (``search-fast:filter=PATH,topk=K``): the first level tries only the moves it keeps
    (``planners/candidate_filter.py``); the loop breaker's alternatives come from all the real moves."""

    name = "search"
    needs_belief = True

    def __init__(self, settings: SearchSettings | None = None, break_loops: bool = True,
                 candidate_filter=None, **_ignored) -> None:
        self.search = JointMoveSearch(settings)
        self.break_loops = bool(break_loops)
        self.candidate_filter = candidate_filter  # planners.candidate_filter.PolicyCandidateFilter or None
        self.reset(None)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._belief_sight = BeliefSight()  # footprints on the belief, kept across this episode's decisions
        self._tried: dict[bytes, list[tuple]] = {}  # observation digest -> first moves taken there
        self._unseen_walls = UnseenWalls()
        self.loops_broken = 0

    def plan(self, observations: Sequence, belief: BeliefView | None = None) -> np.ndarray:
        view = self._require_belief(belief)
        planned = np.array(view.belief)
        walls = self._unseen_walls if self.search.settings.unseen_walls else None
        if walls is not None and walls.walls is not None and walls.walls.shape == planned.shape:
            planned[walls.walls & (planned == BELIEF_UNKNOWN)] = BELIEF_OCCUPIED
        sight = sight_for(view, self._belief_sight, belief=planned)
        # the certain sight is the same on either belief (unknown cells block it anyway)
        if walls is not None and walls.update(view, sight.certain):
            planned[walls.walls & (planned == BELIEF_UNKNOWN)] = BELIEF_OCCUPIED
            sight = sight_for(view, self._belief_sight, belief=planned)
        world = view.belief_world(footprints=sight.certain, belief=planned)
        explorer = None
        if self.search.settings.explore > 0:
            explorer = ExplorationValue(planned == BELIEF_UNKNOWN, sight.optimistic, self.search.settings.explore)
        allowed = neighbor_rows_of(observations)
        for i in view.failed_agents:
            allowed[i] = -1
        cf = self.candidate_filter
        tried_first = allowed if cf is None else cf.restrict(observations, allowed)
        ranked = self.search.ranked_first_moves(world, root_neighbors=tried_first, explorer=explorer)
        if not self.break_loops:
            return slots_for(observations, ranked[0])
        more = lambda: self._alternatives(world, allowed, explorer, ranked[0])  # noqa: E731 (only when needed)
        return slots_for(observations, self._break_loop(observations, ranked, more))

    def _break_loop(self, observations: Sequence, ranked: list[np.ndarray], more) -> np.ndarray:
        key = observation_digest(observations)
        tried = self._tried.get(key)
        if tried is None:
            self._tried[key] = [tuple(int(x) for x in ranked[0])]
            return ranked[0]
        for moves in (ranked, None):
            for move in moves if moves is not None else more():
                t = tuple(int(x) for x in move)
                if t not in tried:
                    tried.append(t)
                    self.loops_broken += 1
                    return move
        return ranked[0]

    def _alternatives(self, world, allowed: np.ndarray, explorer, best: np.ndarray) -> list[np.ndarray]:
        """Moves to try once the search's own ranking is exhausted at a repeated observation (a team that
        would otherwise stay put for good): the 16 best joint moves by one-step value, then every move that
        changes one agent's node from ``best``, in agent and slot order, so every one is tried in time."""
        wide = JointMoveSearch(replace(self.search.settings, branch=16))
        out = [np.asarray(t, np.int64) for _, _, t, _ in wide.candidates(world, allowed, explorer)]
        for i in range(len(best)):
            for k in np.flatnonzero(allowed[i] >= 0):
                m = np.asarray(best, np.int64).copy()
                m[i] = allowed[i, k]
                if len(set(m.tolist())) == len(m):
                    out.append(m)
        return out
