"""The greedy baseline (planners/greedy.py) against the rule its docstring states, worked out by hand
on one-row corridors and checked move by move against an independent reference on small rooms.

The rule: each agent in turn (index order) moves to the neighbouring node whose view would newly clear
the most area (cells not cleared and not known obstacles, seen with only known obstacles blocking
sight), not counting cells that agents earlier in the turn already claimed; ties go to the shorter
move, then to the lower slot. When no neighbour adds anything it heads one hop toward the nearest node
(graph distance) that does; failing that it follows the guidepost feature. A node another agent of
the turn already chose, or where a failed agent sits, is never chosen. Failed agents stay; with no
frontier left everybody stays.

Grids use 1 m cells and a 1 m node spacing (every free cell is a node, neighbours are up to two cells
away in each axis); rows are listed from row 0 upwards. On a one-row corridor the footprint from
column c with a range of R metres is the columns c - R .. c + R inside the map (the map edge stops
sight; the disc of test_rules_by_hand.py cut to one row).
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.planners import BeliefView, make_planner
from viper_sim.pursuit import BELIEF_OCCUPIED, AgentFailure, World, WorldConfig
from viper_sim.pursuit.graph import STAY_SLOT
from viper_sim.pursuit.observation import COL_GUIDEPOST, COL_UTILITY


def grid(*rows: str) -> np.ndarray:
    """'.' free, '#' obstacle; rows[0] is row 0."""
    return np.array([[ch == "." for ch in r] for r in rows], dtype=bool)


def slot(dr: int, dc: int) -> int:
    return (dr + 2) * 5 + (dc + 2)


def world(free: np.ndarray, n_agents: int, sensor_range: float, **cfg) -> World:
    base = dict(n_agents=n_agents, sensor_range=sensor_range, node_spacing=1.0, sense_spacing=1.0,
                utility_range=16.0, frontier_block=1)
    base.update(cfg)
    return World(OccupancyMap.from_free(free, cell_size=1.0, name="hand"), WorldConfig(**base), seed=0)


def node(w: World, rc: tuple[int, int]) -> int:
    hits = np.flatnonzero((w.layout.cell_rc == np.asarray(rc)).all(axis=1) & w.layout.valid)
    assert len(hits) == 1, rc
    return int(hits[0])


def greedy_plan(w: World, obs) -> np.ndarray:
    p = make_planner("greedy")
    p.reset(0)
    a = p.plan(obs, BeliefView(w))
    assert a.dtype == np.int64 and a.shape == (len(obs),)
    return a


def target_col(obs, i: int, k: int, w: World) -> int:
    ob = obs[i]
    return int(w.layout.cell_rc[ob.node_ids[ob.neighbors[ob.current, k]]][1])


# ----------------------------------------------------------------------------- by hand, one row


def test_the_move_that_clears_most_wins():
    """Corridor 0..14, range 2, agent at 2: it has seen 0..4. Moving to 3 would add {5}, to 4 {5, 6},
    to 1 or 0 nothing: it moves two cells east (slot 14)."""
    w = world(grid("..............."), 1, 2.0)
    obs = w.reset(start_nodes=[node(w, (0, 2))])
    assert greedy_plan(w, obs).tolist() == [slot(0, 2)]


def test_equal_gain_and_length_go_to_the_lower_slot():
    """Agent at 7 of 0..14, range 2, has seen 5..9: two cells west adds {3, 4}, two cells east {10, 11}
    (one cell either way adds one). Equal gain, equal length: the lower slot, 10 (west), not 14."""
    w = world(grid("..............."), 1, 2.0)
    obs = w.reset(start_nodes=[node(w, (0, 7))])
    assert greedy_plan(w, obs).tolist() == [slot(0, -2)]


def test_equal_gain_goes_to_the_shorter_move_before_the_lower_slot():
    """Corridor 0..5 then a wall at 6; range 2, agent at 3 has seen 1..5 (not the wall: 3 m away).
    West: to 2 sees 0..4, to 1 sees 0..3: each adds {0}. East: to 4 sees 2..6, to 5 sees 3..6: each adds
    the unknown wall cell 6 (unknown space counts as if free). Four moves of gain 1: the two one-cell
    moves are shorter, and of those the lower slot is 11 (west). Without the length rule: slot 10."""
    w = world(grid("......#"), 1, 2.0)
    obs = w.reset(start_nodes=[node(w, (0, 3))])
    assert greedy_plan(w, obs).tolist() == [slot(0, -1)]


def test_known_obstacles_add_nothing_and_block_sight():
    """Same corridor with the map known: the wall at 6 is a known obstacle, so east adds nothing
    (to 5 sees 3..6, all cleared or a wall). West still adds {0}: one cell (slot 11)."""
    w = world(grid("......#"), 1, 2.0, known_map=True)
    obs = w.reset(start_nodes=[node(w, (0, 3))])
    assert greedy_plan(w, obs).tolist() == [slot(0, -1)]


def test_each_agent_takes_its_own_side():
    """Corridor 0..14, range 2, agents 0 at 9 and 1 at 7: cleared 5..11. Agent 0 goes first: to 11 adds
    {12, 13}, to 10 {12}, to 8 or 7 nothing: slot 14 (east 2). Agent 1 at 7: to 9 or 8 nothing, to 5
    adds {3, 4}, to 6 {4}: slot 10 (west 2). With the agents swapped, agent 0 (at 7) goes west and
    agent 1 (at 9) east."""
    w = world(grid("..............."), 2, 2.0)
    obs = w.reset(start_nodes=[node(w, (0, 9)), node(w, (0, 7))])
    assert greedy_plan(w, obs).tolist() == [slot(0, 2), slot(0, -2)]
    w = world(grid("..............."), 2, 2.0)
    obs = w.reset(start_nodes=[node(w, (0, 7)), node(w, (0, 9))])
    assert greedy_plan(w, obs).tolist() == [slot(0, -2), slot(0, 2)]


def test_cells_an_earlier_agent_claimed_add_nothing():
    """Corridor 0..14, range 2, agents 0 at 3 and 1 at 2: cleared 0..5, frontier {5}. Agent 0: to 5 adds
    {6, 7}, to 4 {6}: slot 14, claiming 6, 7 and node 5. Agent 1 at 2: to 4 would add {6}, claimed, so
    nothing; 3, 1, 0 add nothing. No node it knows (0..5) adds an unclaimed cell (node 5 sees 3..7, node
    4 2..6), and its own node has utility (it sees the frontier), so its guidepost leads nowhere: it
    stays. Counting claimed cells it would go to 4 (slot 14)."""
    w = world(grid("..............."), 2, 2.0)
    obs = w.reset(start_nodes=[node(w, (0, 3)), node(w, (0, 2))])
    assert greedy_plan(w, obs).tolist() == [slot(0, 2), STAY_SLOT]


def test_with_no_gain_next_door_it_heads_for_the_nearest_node_that_adds():
    """Corridor 0..14, range 3, agents 0 at 3 and 1 at 0: cleared 0..6, frontier {6}. Agent 0: to 5 adds
    {7, 8}, to 4 {7}: slot 14, claiming 7, 8 and node 5. Agent 1 at 0: to 1 or 2 nothing. Node 6 (sees
    3..9) still adds {9}, the only known node that does: agent 1 heads for it, one hop east (to 1 or to 2:
    0-1-2 and 0-2 are both 2 m). Its guidepost would keep it in place (its own node sees the frontier)."""
    w = world(grid("..............."), 2, 3.0)
    obs = w.reset(start_nodes=[node(w, (0, 3)), node(w, (0, 0))])
    a = greedy_plan(w, obs)
    assert a[0] == slot(0, 2)
    assert a[1] in (slot(0, 1), slot(0, 2))


def test_nothing_to_gain_anywhere_follows_the_guidepost():
    """Corridor 0..14, range 2, utility range 0.5 m (a node counts only a frontier point on its own
    cell): agents 0 at 2 and 1 at 0 see 0..4; the only frontier is 4, the only node with utility is 4.
    Agent 0 goes to 4 (adds {5, 6}). Agent 1 at 0: to 1 and 2 add nothing, node 4's gain {5, 6} is all
    claimed, so there is no node to head for: it follows its guidepost (the A* path to node 4, east)
    onto an unclaimed neighbour, never staying while its guidepost leads on."""
    w = world(grid("..............."), 2, 2.0, utility_range=0.5)
    obs = w.reset(start_nodes=[node(w, (0, 2)), node(w, (0, 0))])
    utility_nodes = np.flatnonzero(obs[0].features[:, COL_UTILITY] > 0)
    assert obs[0].node_ids[utility_nodes].tolist() == [node(w, (0, 4))]
    a = greedy_plan(w, obs)
    assert a[0] == slot(0, 2)
    ob = obs[1]
    guide = [k for k in range(25) if k != STAY_SLOT and ob.neighbors[ob.current, k] >= 0
             and ob.features[ob.neighbors[ob.current, k], COL_GUIDEPOST] > 0]
    assert guide, "the guidepost leads east from 0"
    assert a[1] == guide[0] and target_col(obs, 1, int(a[1]), w) in (1, 2)


def test_without_a_frontier_everybody_stays():
    """A 3 x 3 room seen whole from its centre (range 3): nothing is left to clear, no frontier."""
    w = world(grid("...", "...", "..."), 2, 3.0)
    obs = w.reset(start_nodes=[node(w, (1, 1)), node(w, (0, 0))])
    assert not w.frontier.any()
    assert greedy_plan(w, obs).tolist() == [STAY_SLOT, STAY_SLOT]


def test_without_a_frontier_it_stays_even_with_unknown_space_in_view():
    """Row "..#...", range 1, agent at 0: it has seen 0 and 1; the wall at 2 is still unknown, so node 1's
    optimistic view would add it (unknown counts as free). But cleared 1 touches no contaminated free
    cell (2 is a wall): no frontier, nothing to do, it stays."""
    w = world(grid("..#..."), 1, 1.0)
    obs = w.reset(start_nodes=[node(w, (0, 0))])
    assert not w.frontier.any() and w.belief[0, 2] == 0
    assert greedy_plan(w, obs).tolist() == [STAY_SLOT]


def test_it_needs_the_belief_view():
    w = world(grid("..............."), 1, 2.0)
    obs = w.reset(start_nodes=[node(w, (0, 2))])
    p = make_planner("greedy")
    assert p.needs_belief
    with pytest.raises(ConfigError, match="greedy planner needs the team's belief view"):
        p.plan(obs)


def test_a_failed_agent_stays_and_its_node_is_never_chosen():
    """Corridor 0..14, range 2; agents 0 at 1 and 1 at 3, agent 1 fails at the first step. Reset clears
    0..5; in the step (both stay) agent 1 stops sensing, so 4 and 5 leave the guard and are lost:
    cleared 0..3. Then agent 0 at 1: to 3 would add {4, 5}, but agent 1 holds 3; to 2 adds {4}: slot 13.
    Agent 1 stays."""
    w = world(grid("..............."), 2, 2.0, failures=(AgentFailure(1, at_step=0),))
    obs = w.reset(start_nodes=[node(w, (0, 1)), node(w, (0, 3))])
    obs = w.step([STAY_SLOT, STAY_SLOT]).observations
    assert w.failed_agents[1]
    assert np.flatnonzero(w.cleared[0]).tolist() == [0, 1, 2, 3]
    assert greedy_plan(w, obs).tolist() == [slot(0, 1), STAY_SLOT]


# ----------------------------------------------------------------------------- the reference on rooms


def _dijkstra(node_xy: np.ndarray, neighbors: np.ndarray, source: int) -> np.ndarray:
    dist = np.full(len(node_xy), np.inf)
    dist[source] = 0.0
    heap = [(0.0, source)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        for v in neighbors[u]:
            v = int(v)
            if v < 0 or v == u:
                continue
            nd = d + float(np.hypot(*(node_xy[v] - node_xy[u])))
            if nd < dist[v] - 1e-12:
                dist[v] = nd
                heapq.heappush(heap, (nd, v))
    return dist


def check_against_the_rule(w: World, obs, actions: np.ndarray) -> dict:
    """Agent by agent, given the earlier agents' (checked) choices, the move the rule allows; returns
    which branch each agent took, so the test can see each was exercised."""
    belief, cleared = w.belief, w.cleared
    failed = set(np.flatnonzero(w.failed_agents).tolist())
    n = len(obs)
    branches = {"gain": 0, "toward": 0, "guide": 0, "stay": 0}
    if not w.frontier.any():
        assert actions.tolist() == [STAY_SLOT] * n
        branches["stay"] += n
        return branches
    transparent = belief != BELIEF_OCCUPIED
    gainable = (~cleared & (belief != BELIEF_OCCUPIED)).ravel()
    o = obs[0]
    node_xy = np.asarray(o.node_xy, dtype=float)
    cells_rc = w.layout.cell_rc[o.node_ids]
    fps = w.belief_footprints(cells_rc, transparent=transparent)
    gain_sets = [set(np.asarray(fp)[gainable[fp]].tolist()) for fp in fps]
    utility_nodes = np.flatnonzero(o.features[:, COL_UTILITY] > 0).tolist()
    claimed: set[int] = set()
    taken = {int(obs[i].current) for i in failed}
    for i in range(n):
        ob = obs[i]
        c = int(ob.current)
        if i in failed:
            assert actions[i] == STAY_SLOT, f"failed agent {i} moved"
            branches["stay"] += 1
            continue
        slots = [k for k in range(25) if k != STAY_SLOT and ob.neighbors[c, k] >= 0
                 and int(ob.neighbors[c, k]) not in taken]
        if not slots:
            assert actions[i] == STAY_SLOT
            branches["stay"] += 1
            continue
        k = int(actions[i])
        assert k in slots or k == STAY_SLOT, f"agent {i}: slot {k} is no free neighbour"

        def key(s):
            t = int(ob.neighbors[c, s])
            return (-len(gain_sets[t] - claimed), float(np.hypot(*(node_xy[t] - node_xy[c]))), s)

        best = min(slots, key=key)
        if key(best)[0] < 0:
            assert k == best, f"agent {i}: slot {k} {key(k)}, the rule gives {best} {key(best)}"
            branches["gain"] += 1
        else:
            dist = _dijkstra(node_xy, ob.neighbors, c)
            goals = [u for u in utility_nodes if gain_sets[u] - claimed and np.isfinite(dist[u])]
            hop_ok = set()
            if goals:
                dmin = min(dist[u] for u in goals)
                nearest = [u for u in goals if dist[u] <= dmin + 1e-9]
                for u in nearest:
                    du = _dijkstra(node_xy, ob.neighbors, u)
                    for s in range(25):
                        t = int(ob.neighbors[c, s])
                        if s != STAY_SLOT and t >= 0 and abs(np.hypot(*(node_xy[t] - node_xy[c])) + du[t]
                                                             - dist[u]) < 1e-6:
                            hop_ok.add(s)
            guide = [s for s in slots if ob.features[ob.neighbors[c, s], COL_GUIDEPOST] > 0]
            if hop_ok and hop_ok <= set(slots):
                assert k in hop_ok, f"agent {i}: slot {k} is no first hop toward {nearest}"
                branches["toward"] += 1
            elif hop_ok and k in hop_ok:
                branches["toward"] += 1
            else:
                assert k == (guide[0] if guide else STAY_SLOT), f"agent {i}: slot {k}, guidepost slots {guide}"
                branches["guide" if guide else "stay"] += 1
        t = int(ob.neighbors[c, k])
        taken.add(t)
        claimed |= gain_sets[t]
    return branches


ROOMS = {
    "two rooms and a door": grid(
        "..........#.........",
        "..........#.........",
        "....##....#....##...",
        "....##..............",
        "..........#.........",
        "..........#.........",
        "######.####.........",
        "..........#...###...",
        "..........#.........",
        "....................",
    ),
    "pillars": grid(
        "................",
        "..#....#....#...",
        "................",
        "....#....#......",
        "................",
        "..#....#....#...",
        "................",
        "....#....#......",
    ),
}


@pytest.mark.parametrize("name, n_agents, known, fail", [
    ("two rooms and a door", 3, False, None),
    ("two rooms and a door", 2, True, None),
    ("pillars", 3, False, AgentFailure(1, at_step=4)),
    ("two rooms and a door", 5, True, None),  # bigger teams: later agents want nodes earlier ones took
    ("pillars", 6, True, None),
])
def test_every_move_of_an_episode_follows_the_rule(name, n_agents, known, fail):
    free = ROOMS[name]
    w = world(free, n_agents, 3.0, node_spacing=2.0, utility_range=6.0, known_map=known,
              failures=(fail,) if fail else (), max_steps=30)
    obs = w.reset(seed=1)
    p = make_planner("greedy")
    p.reset(1)
    view = BeliefView(w)
    seen = dict.fromkeys(("gain", "toward", "guide", "stay"), 0)
    steps = 0
    while not w.done and steps < 30:
        a = p.plan(obs, view)
        for b, v in check_against_the_rule(w, obs, a).items():
            seen[b] += v
        obs = w.step(a).observations
        steps += 1
    assert seen["gain"] > 0 and steps > 3
    if fail is not None:
        assert seen["stay"] > 0


def test_the_reference_sees_a_wrong_choice():
    """The checker above can fail: it refuses every other move of an agent that has a gaining one."""
    w = world(grid("..............."), 1, 2.0)
    obs = w.reset(start_nodes=[node(w, (0, 2))])
    for k in itertools.chain(range(STAY_SLOT), range(STAY_SLOT + 1, 25)):
        if obs[0].neighbors[obs[0].current, k] >= 0 and k != slot(0, 2):
            with pytest.raises(AssertionError):
                check_against_the_rule(w, obs, np.array([k]))
    check_against_the_rule(w, obs, np.array([slot(0, 2)]))
