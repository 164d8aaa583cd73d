"""The Durham baseline's rules (planners/durham.py docstring, planners/README.md), each with a case
where breaking the rule changes what the planner does.

The rules are checked from the outside, through ``plan`` and public World methods only:

- rule 5 (never a move known to recontaminate): every covered frontier cell next to free space
  the team knows is contaminated stays in some agent's footprint after the JOINT move, with
  footprints computed on the belief where only known-free cells let sight through
  (``World.belief_footprints``: pessimistic sight; optimistic sight would see through unknown
  space that may be a wall);
- rule 4 (an agent alone keeping more than one frontier point in view stays put);
- rules 1-3 on hand-built rooms: the view that adds most new area is chosen, the nearest agent
  guards it, the others follow the guard.
"""

from __future__ import annotations

import numpy as np
import pytest

from viper_sim.maps import OccupancyMap
from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.planners import BeliefView, make_planner
from viper_sim.pursuit import BELIEF_FREE, World, WorldConfig
from viper_sim.pursuit.clearing import frontier_mask, frontier_points

STAY = 12


def team_coverage(world: World, targets: np.ndarray) -> np.ndarray:
    """Flat cells the team keeps in view after moving to ``targets`` (node ids): an agent that
    stays keeps its recorded footprint, a mover gets the pessimistic footprint of its target."""
    cov = np.zeros(world.cleared.size, dtype=bool)
    for i, t in enumerate(targets):
        if world.failed_agents[i]:
            continue
        if t == world.agent_nodes[i]:
            cov[world.agent_footprints[i]] = True
        else:
            cov[world.belief_footprints(world.layout.cell_rc[[t]])[0]] = True
    return cov


def check_rules_4_and_5(world: World, targets: np.ndarray) -> dict:
    """Rule 5 on the joint move, and rule 4 for every mover; returns what was checked."""
    covered = (world.frontier & ~world.uncovered_frontier).ravel()
    in_view = np.zeros_like(covered)
    for i, fp in enumerate(world.agent_footprints):
        if not world.failed_agents[i]:
            in_view[fp] = True
    required = frontier_mask(world.cleared, world.belief == BELIEF_FREE).ravel() & covered & in_view
    after = team_coverage(world, targets)
    assert not (required & ~after).any(), "rule 5: the joint move exposes a frontier cell next to known contamination"
    pts, unc = frontier_points(world.frontier, world.uncovered_frontier, world.config.frontier_block)
    point = np.zeros_like(covered)
    point[(pts[:, 0] * world.cleared.shape[1] + pts[:, 1])[~unc]] = True
    movers = [i for i in range(len(targets)) if targets[i] != world.agent_nodes[i]]
    for i in movers:
        mine = world.agent_footprints[i][point[world.agent_footprints[i]]]
        others = team_coverage(world, np.where(np.arange(len(targets)) == i, -1, targets))  # -1: nobody
        own = world.belief_footprints(world.layout.cell_rc[[targets[i]]])[0]
        others[own] = True
        assert int((~others[mine]).sum()) <= 1, f"rule 4: agent {i} leaves more than one point it alone keeps"
    return {"required": int(required.sum()), "movers": len(movers)}


def play(occ, n, known=False, seed=0, max_steps=40, check=True):
    w = World(occ, WorldConfig(n_agents=n, known_map=known, max_steps=max_steps), seed=seed)
    obs = w.reset(seed=seed)
    planner = make_planner("durham")
    planner.reset(seed)
    view = BeliefView(w)
    checked = []
    while not w.done:
        actions = planner.plan(obs, view)
        targets = w.resolve_actions(actions)
        wanted = np.array([w.graph.neighbors_lattice[w.agent_nodes[i], a] for i, a in enumerate(actions)])
        assert np.array_equal(targets, wanted), "the planner never sends two agents to one node"
        if check:
            checked.append(check_rules_4_and_5(w, targets))
        obs = w.step(actions).observations
    return w, checked


@pytest.mark.parametrize("seed, n, known, tiles", [(5, 3, True, 8), (1, 3, False, 12), (2, 3, False, 12),
                                                   (3, 3, False, 12), (4, 4, False, 12)])
def test_rules_4_and_5_hold_for_every_joint_move(seed, n, known, tiles):
    w, checked = play(generate_dungeon(seed, tiles=tiles), n, known=known, seed=seed)
    assert sum(c["movers"] > 0 for c in checked) >= 3 and any(c["required"] > 0 for c in checked)  # rules at work


def corridor(length_cells: int = 200, width_cells: int = 10) -> OccupancyMap:
    free = np.zeros((width_cells + 2, length_cells), dtype=bool)
    free[1:-1, 1:-1] = True
    return OccupancyMap.from_free(free, cell_size=0.4, name="corridor")


def node_near(world: World, xy) -> int:
    d = np.linalg.norm(world.layout.xy - np.asarray(xy)[None, :], axis=1)
    d[~world.layout.valid] = np.inf
    return int(np.argmin(d))


def planned_targets(world: World) -> np.ndarray:
    planner = make_planner("durham")
    planner.reset(0)
    actions = planner.plan(world.observe(), BeliefView(world))
    return world.resolve_actions(actions), planner


def test_the_nearest_agent_guards_the_view_and_the_other_follows_it():
    """An 80 m corridor, agents at x = 20, 4 and 12 m, nothing behind them. Rule 1 finds two views
    ahead (the best one at x = 41.6 m, one by the wall adding a sliver); rule 2: the agent nearest
    to each becomes its guard and goes one hop east (agents 0 and 2); rule 3: agent 1, left over,
    follows one hop east toward the node its nearest guard goes to."""
    w = World(corridor(), WorldConfig(n_agents=3), seed=0)
    start = [node_near(w, (x, 2.4)) for x in (20.0, 4.0, 12.0)]
    w.reset(start_nodes=start)
    targets, planner = planned_targets(w)
    x_before = w.layout.xy[start, 0]
    x_after = w.layout.xy[targets, 0]
    info = planner.last_info
    assert sorted(info["guards"]) == [0, 2] and info["pinned"] == [] and info["held"] == []
    assert (x_after - x_before).tolist() == pytest.approx([8.0, 8.0, 8.0])  # one 8 m hop east each
    assert x_after[1] == pytest.approx(x_before[2])  # the follower closes up to where its guard was


def test_a_lone_agent_between_two_contaminated_ends_stays_put():
    """Rule 4/5: one agent in the middle of a corridor longer than its view sees two frontier
    ends, both next to unknown (possibly contaminated) space; any move abandons one of them, so
    it stays. With two agents, each end gets its own agent and both may advance outward."""
    w = World(corridor(length_cells=260), WorldConfig(n_agents=1), seed=0)
    w.reset(start_nodes=[node_near(w, (52.0, 2.4))])
    assert w.frontier[:, :100].any() and w.frontier[:, 160:].any()
    targets, planner = planned_targets(w)
    assert targets.tolist() == w.agent_nodes.tolist()
    assert planner.last_info["refusals"]["alone_guards"] + planner.last_info["refusals"]["exposes"] > 0


def test_a_lone_agent_with_everything_behind_it_cleared_advances():
    """Known corridor, agent at x = 18 m: everything west of it is in view (cleared, no frontier
    there), so no move can expose anything and it heads for the one view, east, a full 8 m hop."""
    w = World(corridor(), WorldConfig(n_agents=1, known_map=True), seed=0)
    w.reset(start_nodes=[node_near(w, (18.0, 2.4))])
    assert not w.frontier[:, :40].any()
    targets, planner = planned_targets(w)
    assert w.layout.xy[targets[0], 0] - w.layout.xy[w.agent_nodes[0], 0] == pytest.approx(8.0)
    assert len(planner.last_info["views"]) == 1


def test_in_a_known_corridor_one_agent_cannot_leave_either_contaminated_end():
    """Known map, agent at x = 26 m sees 6..46 m: both ends beyond are known free and
    contaminated, so every move would expose a frontier next to known contamination (rule 5)."""
    w = World(corridor(), WorldConfig(n_agents=1, known_map=True), seed=0)
    w.reset(start_nodes=[node_near(w, (26.0, 2.4))])
    targets, planner = planned_targets(w)
    assert targets.tolist() == w.agent_nodes.tolist()
    refusals = planner.last_info["refusals"]
    # every hop toward the view leaves more than one frontier point it alone keeps: rule 4 refuses them
    assert planner.last_info["required_cells"] == 20 and refusals == {"taken": 0, "alone_guards": 4, "exposes": 0}
    assert planner.last_info["held"] == []  # refused move by move, not left to the joint check


def test_rule_5_refuses_a_move_that_rule_4_would_allow():
    """A known corridor one cell wide: each contaminated end is a single frontier point, so leaving
    one is allowed by rule 4 (at most one point), but it lies next to known contamination: rule 5
    refuses every move, move by move (nothing is left for the joint check to hold back)."""
    w = World(corridor(width_cells=1), WorldConfig(n_agents=1, known_map=True), seed=0)
    w.reset(start_nodes=[node_near(w, (26.0, 0.4))])
    targets, planner = planned_targets(w)
    assert targets.tolist() == w.agent_nodes.tolist()
    info = planner.last_info
    assert info["refusals"] == {"taken": 0, "alone_guards": 0, "exposes": 2} and info["held"] == []  # both hops
    assert info["required_cells"] == 2


def test_a_frontier_next_to_unknown_space_may_be_left_when_it_is_a_single_point():
    """The same one-cell corridor, unknown: the frontier cells beyond the view border unknown space,
    not space known to be contaminated, so rule 5 does not hold them; each end is one point, so
    rule 4 lets the agent give one up. It goes one 8 m hop toward the view."""
    w = World(corridor(width_cells=1), WorldConfig(n_agents=1), seed=0)
    w.reset(start_nodes=[node_near(w, (26.0, 0.4))])
    targets, planner = planned_targets(w)
    assert abs(w.layout.xy[targets[0], 0] - w.layout.xy[w.agent_nodes[0], 0]) == pytest.approx(8.0)
    info = planner.last_info
    assert info["required_cells"] == 0 and info["guards"] == {0: info["views"][0]}
