"""Durham et al. (2012) frontier-guarding planner, adapted to the viewpoint graph.

As the ViPER authors compared against it (planners/README.md documents every choice):

1. Next-best views: among the reachable nodes with utility (they see cleared
   frontier points), pick views greedily, each the one that adds the most newly
   cleared area (cells not yet cleared that the view may see, unknown space
   counted as free) beyond the views already picked; at most one per agent.
2. Guards: for each view in that order, the nearest free agent by graph
   distance that may move becomes its guard and moves one hop toward it.
3. Followers: every other agent moves one hop toward the nearest guard.
4. An agent does not make a move after which more than one frontier point that
   it keeps in view would be seen by nobody (it alone guards them: it stays put).
5. Never a move known to recontaminate: every frontier cell next to free space
   known to be contaminated that is in view now must stay in some agent's
   footprint (sight through known-free cells only) after the joint move; checked
   for every planned move, and again for the joint move (agents held back one at
   a time until it passes).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from viper_sim.planners.base import BeliefView, Planner
from viper_sim.planners.belief_sight import sight_for
from viper_sim.planners.graph_paths import GraphPaths, slot_to
from viper_sim.pursuit import BELIEF_FREE, BELIEF_OCCUPIED
from viper_sim.pursuit.clearing import frontier_mask, frontier_points
from viper_sim.pursuit.graph import STAY_SLOT
from viper_sim.pursuit.observation import COL_UTILITY


def greedy_views(candidates: np.ndarray, gain_sets: list[np.ndarray], n_cells: int, max_views: int) -> list[int]:
    """Greedy max-coverage: repeatedly the candidate adding the most cells not yet counted.

    Returns indices into ``candidates`` (ties: the earlier candidate). Stops at
    ``max_views`` or when nothing adds a cell.
    """
    counted = np.zeros(n_cells, dtype=bool)
    chosen: list[int] = []
    remaining = list(range(len(candidates)))
    while len(chosen) < max_views and remaining:
        gains = np.array([int((~counted[gain_sets[j]]).sum()) for j in remaining])
        k = int(np.argmax(gains))
        if gains[k] <= 0:
            break
        j = remaining.pop(k)
        chosen.append(j)
        counted[gain_sets[j]] = True
    return chosen


class DurhamPlanner(Planner):
    name = "durham"
    needs_belief = True

    def __init__(self, pin_threshold: int = 1) -> None:
        # "stays put when it alone keeps MORE THAN ONE frontier point in view" (issue text)
        self.pin_threshold = int(pin_threshold)
        self.last_info: dict = {}
        self.reset(None)

    def plan(self, observations: Sequence, belief: BeliefView | None = None) -> np.ndarray:
        view = self._require_belief(belief)
        n = len(observations)
        actions = np.full(n, STAY_SLOT, dtype=np.int64)
        failed = view.failed_agents
        active = [i for i in range(n) if i not in failed]
        self.last_info = {"views": [], "guards": {}, "pinned": [], "held": []}
        if not active or not view.frontier.any():
            return actions
        self._sight = sight_for(view, getattr(self, "_sight", None))
        d = _Decision(view, observations, active, self._sight, self.pin_threshold)
        views = self._next_best_views(d)                  # rule 1
        role, guard_of = self._assign_guards(d, views)   # rule 2 (rules 4 and 5 on every move)
        self._move_followers(d, role)                     # rule 3
        held = self._hold_back_exposing_moves(d)          # rule 5 on the joint move
        o = observations[0]
        for i in range(n):
            actions[i] = slot_to(o.neighbors, int(d.cur[i]), int(d.nxt[i]))
        self.last_info = {"views": views, "guards": guard_of, "pinned": [i for i, r in role.items() if r == "pinned"],
                          "held": held, "required_cells": int(d.required.sum()), "refusals": d.refusals}
        return actions

    @staticmethod
    def _next_best_views(d: "_Decision") -> list[int]:
        """Rule 1: greedy next-best views among nodes with utility that some working agent can reach."""
        o, view = d.obs0, d.view
        reachable = np.isfinite(d.paths.dist[d.active]).any(axis=0)
        candidates = np.flatnonzero((o.features[:, COL_UTILITY] > 0) & reachable)
        if not len(candidates):
            return []
        gain_mask = ~view.cleared.ravel() & (view.belief.ravel() != BELIEF_OCCUPIED)
        fps = d.sight.optimistic(d.node_cells[candidates])
        gain_sets = [fp[gain_mask[fp]] for fp in fps]
        return [int(candidates[j]) for j in greedy_views(candidates, gain_sets, d.n_cells, len(d.active))]

    @staticmethod
    def _assign_guards(d: "_Decision", views: list[int]) -> tuple[dict[int, str], dict[int, int]]:
        """Rule 2: for each view in order, the nearest free agent (graph distance) that may move
        becomes its guard and goes one hop toward it. Returns (role per agent, view per guard)."""
        role: dict[int, str] = {}  # agent -> "guard" | "follower" | "pinned"
        guard_of: dict[int, int] = {}
        for v in views:
            for i in sorted(d.free, key=lambda a: (d.paths.dist[a, v], a)):
                if not np.isfinite(d.paths.dist[i, v]):
                    break
                hop = d.first_allowed_hop(i, v)
                if hop is None:
                    role[i] = "pinned"  # for this view; it may still guard another one
                    continue
                d.free.discard(i)
                role[i] = "guard"
                guard_of[i] = v
                d.nxt[i] = hop
                break
        return role, guard_of

    @staticmethod
    def _move_followers(d: "_Decision", role: dict[int, str]) -> None:
        """Rule 3: every other agent goes one hop toward the nearest guard (toward the node that guard goes to)."""
        guards = [i for i, r in role.items() if r == "guard"]
        for i in sorted(d.free):
            role[i] = "follower"
            if not guards:
                continue
            g = min(guards, key=lambda a: (d.paths.dist[i, d.cur[a]], a))
            goal = int(d.nxt[g])
            if goal in set(d.obs0.neighbors[d.cur[i]].tolist()):
                continue  # already next to where the guard goes: do not crowd onto its node
            hop = d.first_allowed_hop(i, goal)
            if hop is None:
                role[i] = "pinned"
                continue
            d.nxt[i] = hop

    def _hold_back_exposing_moves(self, d: "_Decision") -> list[int]:
        """Rule 5's safety net: the joint move must expose nothing and no two agents may share a
        node; movers are held back, the one exposing most first, until it passes. Returns them."""
        held: list[int] = []
        while True:
            self._resolve_conflicts(d.nxt, d.cur, len(d.cur))
            movers = [i for i in d.active if d.nxt[i] != d.cur[i]]
            if not movers:
                break
            lost = d.exposed(d.nxt)
            if not lost.any():
                break
            scores = [int(lost[d.now_sets[i]].sum()) for i in movers]
            worst = movers[int(np.argmax(scores))]
            d.nxt[worst] = d.cur[worst]
            held.append(worst)
        return held

    @staticmethod
    def _now_sets(view: BeliefView, covered_now: np.ndarray, failed) -> list[np.ndarray]:
        """Covered frontier cells each agent keeps in view now: its own end-point footprint
        as the world recorded it (what the team sensed), cut to the covered frontier."""
        empty = np.zeros(0, dtype=np.int64)
        return [empty if i in failed else np.asarray(fp, dtype=np.int64)[covered_now[fp]]
                for i, fp in enumerate(view.agent_footprints)]

    @staticmethod
    def _resolve_conflicts(nxt: np.ndarray, cur: np.ndarray, n: int) -> None:
        """Hold back (in place) any mover whose target another agent holds or also targets."""
        changed = True
        while changed:
            changed = False
            for i in range(n):
                if nxt[i] == cur[i]:
                    continue
                for j in range(n):
                    if j == i:
                        continue
                    # j stays on (or heads for) i's target; the lower index keeps a shared target
                    if (nxt[j] == nxt[i] and (nxt[j] == cur[j] or j < i)) or (cur[j] == nxt[i] and nxt[j] == cur[j]):
                        nxt[i] = cur[i]
                        changed = True
                        break


class _Decision:
    """What one Durham decision works on: the team's state now, the moves planned so far
    (``nxt``, node ids) and the checks of rules 4 and 5 against them."""

    def __init__(self, view: BeliefView, observations: Sequence, active: list[int], sight, pin_threshold: int) -> None:
        self.view, self.obs0, self.active, self.sight = view, observations[0], active, sight
        self.pin_threshold = pin_threshold
        self.cur = np.array([int(ob.current) for ob in observations], dtype=np.int64)
        self.nxt = self.cur.copy()
        self.free = set(active)  # agents without a guard role yet
        self.refusals = {"taken": 0, "alone_guards": 0, "exposes": 0}
        frontier = view.frontier
        self.n_cells = frontier.size
        # frontier cells some agent sees now: the ones a move could expose
        covered_now = frontier.ravel() & ~view.uncovered_frontier.ravel()
        self.node_cells = view.node_cells(self.obs0.node_ids)
        self.now_sets = DurhamPlanner._now_sets(view, covered_now, view.failed_agents)
        in_view = np.zeros(self.n_cells, dtype=bool)
        for i in active:
            in_view[self.now_sets[i]] = True
        # Rule 5 acts on frontier cells next to free space the team KNOWS is contaminated
        # (the belief's copy of the world's recontamination rule: unknown cells are not known free).
        self.required = frontier_mask(view.cleared, view.belief == BELIEF_FREE).ravel() & in_view
        # Rule 4 counts the world's frontier points (one per frontier_block tile, as utility does).
        pts_rc, pts_unc = frontier_points(frontier, view.uncovered_frontier, view.frontier_block)
        is_point = np.zeros(self.n_cells, dtype=bool)
        is_point[(pts_rc[:, 0] * frontier.shape[1] + pts_rc[:, 1])[~pts_unc]] = True
        self.now_pts = [s_[is_point[s_]] for s_ in self.now_sets]
        self.paths = GraphPaths(self.obs0.node_xy, self.obs0.neighbors, self.cur)

    def coverage(self, plan: np.ndarray, exclude: int | None = None) -> np.ndarray:
        """Cells the working agents (but ``exclude``) would keep in view after ``plan``."""
        cov = np.zeros(self.n_cells, dtype=bool)
        movers = [j for j in self.active if j != exclude and plan[j] != self.cur[j]]
        for j in self.active:
            if j != exclude and plan[j] == self.cur[j]:
                cov[self.now_sets[j]] = True
        if movers:
            for fp in self.sight.certain(self.node_cells[plan[movers]]):
                cov[fp] = True
        return cov

    def lost_alone(self, i: int, to: int, plan: np.ndarray) -> int:
        """Rule 4's count: frontier points agent i sees now that, after its move to ``to`` and the
        others' planned moves, no agent would keep in view (it alone keeps them)."""
        pts = self.now_pts[i]
        if len(pts) == 0:
            return 0
        keep = self.coverage(plan, exclude=i)
        keep[self.sight.certain(self.node_cells[to])[0]] = True
        return int((~keep[pts]).sum())

    def exposed(self, plan: np.ndarray) -> np.ndarray:
        """Rule 5's cells no agent would keep in view after ``plan`` (bool, flat)."""
        return self.required & ~self.coverage(plan)

    def may_move(self, i: int, hop: int) -> bool:
        """Rules 4 and 5 for one more move on top of the moves planned so far."""
        if hop == self.cur[i]:
            return True
        if any(int(self.nxt[j]) == hop for j in range(len(self.cur)) if j != i):
            self.refusals["taken"] += 1
            return False  # another agent is at or heading for that node
        if self.lost_alone(i, hop, self.nxt) > self.pin_threshold:
            self.refusals["alone_guards"] += 1
            return False
        trial = self.nxt.copy()
        trial[i] = hop
        if self.exposed(trial).any():
            self.refusals["exposes"] += 1
            return False
        return True

    def first_allowed_hop(self, i: int, target: int) -> int | None:
        """One hop toward ``target``: the first hop of a shortest path, or else the best detour
        that still gets closer, that the rules allow (None: none does)."""
        for hop in self.paths.hops_toward(int(self.cur[i]), int(target)):
            if self.may_move(i, hop):
                return hop
        return None
