"""Beam search over joint moves, several decision steps deep, on a copy of the world.

The core (:class:`JointMoveSearch`) plans on whatever world it is given and never changes
it: it scores candidate moves with ``World.preview`` (the world's own transition) and
looks further ahead on ``World.fork`` copies stepped with ``World.step``. Two users:

- ``--planner search`` (:class:`SearchPlanner`, here): the world it searches is the
  team's *belief* with unknown space taken as free (``BeliefView.optimistic_world``), so
  it sees nothing the team has not seen; its first move is one the real graph allows.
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

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from viper_sim.errors import ConfigError
from viper_sim.planners.base import BeliefView, Planner
from viper_sim.pursuit.graph import STAY_SLOT


@dataclass(frozen=True)
class SearchSettings:
    depth: int = 3  # decision steps looked ahead (1: the one-step teacher's choice among its candidates)
    beam: int = 3  # states kept per level
    branch: int = 3  # candidate joint moves expanded per state
    pull_per_metre: float = 0.3  # value per metre of mean graph distance to contaminated space

    def __post_init__(self) -> None:
        for name in ("depth", "beam", "branch"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= 16:
                raise ConfigError(f"search {name} = {v!r}: expected an integer from 1 to 16.")
        if not (isinstance(self.pull_per_metre, (int, float)) and 0 <= self.pull_per_metre < 1e3):
            raise ConfigError(f"search pull_per_metre = {self.pull_per_metre!r}: expected a number >= 0.")


def parse_search_spec(spec: str, prefix: str) -> SearchSettings:
    """'PREFIX' or 'PREFIX:depth=3,beam=3,branch=3,pull=0.3' (any subset) -> settings."""
    rest = spec[len(prefix):]
    if not rest:
        return SearchSettings()
    if not rest.startswith(":"):
        raise ConfigError(f"planner {spec!r}: expected {prefix} or {prefix}:depth=D,beam=B,branch=K,pull=P.")
    names = {"depth": "depth", "beam": "beam", "branch": "branch", "pull": "pull_per_metre"}
    kw: dict = {}
    for item in rest[1:].split(","):
        key, _, value = item.partition("=")
        key = key.strip()
        if key not in names or not value.strip():
            raise ConfigError(f"planner {spec!r}: {item!r} is not one of depth=, beam=, branch=, pull= with a value.")
        try:
            kw[names[key]] = float(value) if key == "pull" else int(value)
        except ValueError:
            raise ConfigError(f"planner {spec!r}: {key}={value!r} is not a number.") from None
    return SearchSettings(**kw)


@dataclass
class _State:
    value: float  # reward collected on the way + pull at the state (what the beam ranks by)
    collected: float  # reward collected on the way
    first: np.ndarray | None  # the root's joint move (node ids) this state descends from
    world: object  # a fork of the searched world after the moves, or the searched world itself at the root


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
    def candidates(self, world, neighbor_rows: np.ndarray) -> list[tuple[float, float, np.ndarray]]:
        """The ``branch`` best distinct joint moves from this state: (one-step value, reward, node ids).

        neighbor_rows: (n, 25) lattice ids of each agent's neighbour slots (-1: no edge)."""
        n = len(world.agent_nodes)
        failed = np.asarray(world.failed_agents, dtype=bool)
        dist = self._distance_to_contamination(world)
        seen: dict[tuple, tuple[float, float, np.ndarray]] = {}

        def score(t: np.ndarray) -> float:
            key = tuple(int(x) for x in t)
            if key not in seen:
                if len(set(key)) < n:
                    seen[key] = (-np.inf, -np.inf, t)  # two agents on one node: the world would re-route one
                else:
                    p = world.preview(t)
                    self.previews += 1
                    seen[key] = (p["reward"] + self._pull(dist, t), p["reward"], t)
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
    def plan_nodes(self, world, root_neighbors: np.ndarray | None = None) -> np.ndarray:
        """The node id per agent to move to now. ``world`` is read, previewed and forked, never stepped.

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
                for value, reward, targets in self.candidates(w, nb):
                    first = targets if state.first is None else state.first
                    pull = value - reward
                    if last:
                        children.append(_State(state.collected + value, state.collected + reward, first, None))
                        continue
                    child = _step_fork(w, targets)
                    collected = state.collected + child[1]
                    children.append(_State(collected + pull, collected, first, child[0]))
            if last:
                leaves.extend(children)
                break
            children.sort(key=lambda s: -s.value)  # stable
            beam = children[: cfg.beam]
            if not beam:
                break
        if not leaves:
            leaves = beam
        best = max(leaves, key=lambda s: s.value) if leaves else None  # max keeps the first of equals
        if best is None or best.first is None:
            return np.asarray(world.agent_nodes, np.int64).copy()
        return np.asarray(best.first, np.int64)


def _step_fork(world, targets: np.ndarray) -> tuple[object, float]:
    """(a fork of ``world`` stepped to these node ids, the step's reward). ``step_to`` the nodes' points, so
    a first move the real graph allows also plays on a belief map that places a node a little differently."""
    twin = world.fork()
    res = twin.step_to(world.layout.xy[np.asarray(targets, np.int64)])
    return twin, float(res.reward)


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
    """``--planner search``: the beam search on the team's belief, unknown space taken as free.

    Measured weak (results/planner_search: 0 of 3 held-out maps; it dithers, recontaminating what it just
    cleared). A likely cause, not yet tested: the belief map also lets the *sensor* see through unknown space,
    so the search over-rates how much a placement guards. Sight that stops at unknown cells is the next try."""

    name = "search"
    needs_belief = True

    def __init__(self, settings: SearchSettings | None = None, **_ignored) -> None:
        self.search = JointMoveSearch(settings)
        self.reset(None)

    def plan(self, observations: Sequence, belief: BeliefView | None = None) -> np.ndarray:
        view = self._require_belief(belief)
        world = view.optimistic_world()
        allowed = neighbor_rows_of(observations)
        for i in view.failed_agents:
            allowed[i] = -1
        targets = self.search.plan_nodes(world, root_neighbors=allowed)
        return slots_for(observations, targets)
