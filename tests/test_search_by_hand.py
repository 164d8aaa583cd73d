"""planners/search.py by hand: the settings' types and bounds at their boundaries, the spec parser's values and
refusals, the slot and neighbour-row helpers on hand-made observations, the exploration value's counting, the pull,
the graph distance to contamination on a hand-drawn path, the coordinate ascent of ``candidates`` and the beam's
ranking of first moves on a scripted world whose rewards are a table written here.

Every expected value follows from the module docstring's rules: candidates by coordinate ascent over the agents in
index order, every neighbour slot of one agent with the others at their best so far (slot 12, stay, is the start),
a joint move putting two agents on one node skipped, the ``branch`` best distinct joint moves kept, ties in
generation order; the pull ``-pull_per_metre * mean finite graph distance``; the beam keeps ``beam`` children per
level over ``depth`` levels and returns the distinct first moves best leaf first.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.planners.search import (
    SHIPPED,
    ExplorationValue,
    JointMoveSearch,
    SearchPlanner,
    SearchSettings,
    UnseenWalls,
    neighbor_rows_of,
    parse_search_options,
    parse_search_spec,
    slots_for,
)
from viper_sim.pursuit import BELIEF_FREE, BELIEF_OCCUPIED, UNKNOWN
from viper_sim.pursuit.graph import N_SLOTS, STAY_SLOT

# --- settings ---------------------------------------------------------------------------------------------


def test_the_default_settings_are_the_documented_ones():
    s = SearchSettings()
    assert (s.depth, s.beam, s.branch, s.pull_per_metre, s.explore, s.unseen_walls) == (3, 3, 3, 0.3, 0.3, 0)
    assert SHIPPED["search"] == s
    assert SHIPPED["search-fast"] == SearchSettings(depth=1, beam=1, branch=3, pull_per_metre=0.3, explore=1.0,
                                                    unseen_walls=1)
    assert SHIPPED["search-deep"] == SearchSettings(depth=2, beam=3, branch=3, pull_per_metre=0.3, explore=1.0,
                                                    unseen_walls=1)


@pytest.mark.parametrize("kwargs", [
    {"depth": 1}, {"depth": 16}, {"beam": 1}, {"beam": 16}, {"branch": 1}, {"branch": 16},
    {"pull_per_metre": 0}, {"pull_per_metre": 999.5}, {"explore": 0.0}, {"explore": 999.0},
    {"unseen_walls": 0}, {"unseen_walls": 1}, {"pull_per_metre": 2},
])
def test_settings_at_their_bounds_are_accepted(kwargs):
    s = SearchSettings(**kwargs)
    for k, v in kwargs.items():
        assert getattr(s, k) == v


@pytest.mark.parametrize("kwargs, message", [
    ({"depth": 0}, "search depth must be in [1, 16], got 0."),
    ({"depth": 17}, "search depth must be in [1, 16], got 17."),
    ({"beam": 0}, "search beam must be in [1, 16], got 0."),
    ({"branch": 17}, "search branch must be in [1, 16], got 17."),
    ({"pull_per_metre": -0.1}, "search pull_per_metre must be in [0, 1000), got -0.1."),
    ({"pull_per_metre": 1000}, "search pull_per_metre must be in [0, 1000), got 1000."),
    ({"explore": 1000.0}, "search explore must be in [0, 1000), got 1000.0."),
    ({"unseen_walls": 2}, "search unseen_walls must be in [0, 1], got 2."),
    ({"depth": 2.5}, "search depth must be an integer in [1, 16], got 2.5."),
    ({"depth": 3.0}, "search depth must be an integer in [1, 16], got 3.0."),
    ({"beam": True}, "search beam must be an integer in [1, 16], got True."),
    ({"branch": "3"}, "search branch must be an integer in [1, 16], got '3'."),
    ({"pull_per_metre": "x"}, "search pull_per_metre must be a number in [0, 1000), got 'x'."),
    ({"explore": False}, "search explore must be a number in [0, 1000), got False."),
    ({"unseen_walls": 1.0}, "search unseen_walls must be an integer in [0, 1], got 1.0."),
])
def test_settings_out_of_bounds_or_of_the_wrong_type_are_refused_in_one_sentence(kwargs, message):
    with pytest.raises(ConfigError) as e:
        SearchSettings(**kwargs)
    assert str(e.value) == message


# --- the spec parser --------------------------------------------------------------------------------------


def test_a_bare_prefix_gives_the_base_settings():
    assert parse_search_spec("search", "search") == SearchSettings()
    base = SHIPPED["search-fast"]
    assert parse_search_options("search-fast", "search-fast", base) is base


def test_every_option_name_sets_its_field_and_the_others_keep_the_base():
    s = parse_search_spec("search:depth=5,beam=4,branch=2,pull=0.25,explore=0,walls=1", "search")
    assert s == SearchSettings(depth=5, beam=4, branch=2, pull_per_metre=0.25, explore=0.0, unseen_walls=1)
    assert type(s.depth) is int and type(s.pull_per_metre) is float and type(s.explore) is float
    one = parse_search_spec("search:beam=7", "search")
    assert one == SearchSettings(beam=7)
    deep = parse_search_options("search-deep:depth=4", "search-deep", SHIPPED["search-deep"])
    assert deep == SearchSettings(depth=4, beam=3, branch=3, pull_per_metre=0.3, explore=1.0, unseen_walls=1)
    # keys and values may carry spaces
    assert parse_search_spec("search: depth = 2 ,pull= 1", "search") == SearchSettings(depth=2, pull_per_metre=1.0)


@pytest.mark.parametrize("spec, message", [
    ("searchx", "planner 'searchx': expected search or search:depth=D,beam=B,branch=K,pull=P,explore=E,walls=0|1."),
    ("search-depth=2", "planner 'search-depth=2': expected search or "
                       "search:depth=D,beam=B,branch=K,pull=P,explore=E,walls=0|1."),
    ("search:width=3", "planner 'search:width=3': 'width=3' is not one of depth=, beam=, branch=, pull=, explore=, "
                       "walls= with a value."),
    ("search:depth=", "planner 'search:depth=': 'depth=' is not one of depth=, beam=, branch=, pull=, explore=, "
                      "walls= with a value."),
    ("search:depth= ", "planner 'search:depth= ': 'depth= ' is not one of depth=, beam=, branch=, pull=, explore=, "
                       "walls= with a value."),
    ("search:pull_per_metre=1", "planner 'search:pull_per_metre=1': 'pull_per_metre=1' is not one of depth=, beam=, "
                                "branch=, pull=, explore=, walls= with a value."),
    ("search:depth=x", "planner 'search:depth=x': depth='x' is not a number."),
    ("search:depth=2.5", "planner 'search:depth=2.5': depth='2.5' is not a number."),
    ("search:pull=a", "planner 'search:pull=a': pull='a' is not a number."),
    ("search:depth=0", "search depth must be in [1, 16], got 0."),
])
def test_bad_specs_are_refused_in_one_sentence(spec, message):
    with pytest.raises(ConfigError) as e:
        parse_search_spec(spec, "search")
    assert str(e.value) == message


# --- slots and neighbour rows on hand-made observations ----------------------------------------------------


def obs(node_ids, neighbors, current):
    return SimpleNamespace(node_ids=np.asarray(node_ids, np.int64), neighbors=np.asarray(neighbors, np.int64),
                           current=current)


def two_agent_observations():
    # node indices 0..3 hold lattice ids 10, 11, 20, 21; agent 0 at index 0, agent 1 at index 3
    nb = -np.ones((4, N_SLOTS), np.int64)
    nb[0, STAY_SLOT], nb[0, 13], nb[0, 17], nb[0, 18] = 0, 1, 2, 3
    nb[3, STAY_SLOT], nb[3, 11], nb[3, 7], nb[3, 6] = 3, 2, 1, 0
    ids = [10, 11, 20, 21]
    return [obs(ids, nb, 0), obs(ids, nb, 3)]


def test_neighbor_rows_are_lattice_ids_and_minus_one_without_an_edge():
    rows = neighbor_rows_of(two_agent_observations())
    assert rows.shape == (2, N_SLOTS) and rows.dtype == np.int64
    expected = -np.ones((2, N_SLOTS), np.int64)
    expected[0, [12, 13, 17, 18]] = [10, 11, 20, 21]
    expected[1, [12, 11, 7, 6]] = [21, 20, 11, 10]
    assert np.array_equal(rows, expected)


def test_slots_for_finds_each_agents_slot_to_its_target_and_stays_otherwise():
    o = two_agent_observations()
    assert slots_for(o, np.array([21, 10])).tolist() == [18, 6]
    assert slots_for(o, np.array([11, 20])).tolist() == [13, 11]
    assert slots_for(o, np.array([10, 21])).tolist() == [12, 12]  # their own nodes: stay
    assert slots_for(o, np.array([99, 11])).tolist() == [12, 7]  # no slot leads to 99: stay
    out = slots_for(o, np.array([20, 99]))
    assert out.tolist() == [17, 12] and out.dtype == np.int64
    # a slot holding index 0 (lattice id 10) is a real edge; -1 slots are never matched, even when the target is
    # the lattice id that index 0 would give
    nb = -np.ones((2, N_SLOTS), np.int64)
    nb[1, STAY_SLOT], nb[1, 0] = 1, 0
    assert slots_for([obs([10, 11], nb, 1)], np.array([10])).tolist() == [0]
    nb[1, 0] = -1
    assert slots_for([obs([10, 11], nb, 1)], np.array([10])).tolist() == [12]


# --- exploration value and pull ------------------------------------------------------------------------------


def fake_layout(cells):
    """A layout whose node k sits at cell (0, cells[k]) of a one-row map."""
    cells = np.asarray(cells, np.int64)
    return SimpleNamespace(cell_flat=cells, cell_rc=np.stack([np.zeros_like(cells), cells], axis=1),
                           n_lattice=len(cells))


def test_exploration_value_counts_each_unknown_cell_once_along_a_path():
    # a one-row map of 10 cells, cells 4..9 unknown; the footprint of cell c is c-2..c+2 inside the map
    unknown = np.zeros(10, bool)
    unknown[4:] = True
    calls = []

    def footprints(rc):
        calls.append(rc.tolist())
        return [np.arange(max(0, int(c) - 2), min(10, int(c) + 3)) for _, c in rc]

    ev = ExplorationValue(unknown.reshape(1, 10), footprints, 0.5)
    world = SimpleNamespace(layout=fake_layout([1, 3, 5, 8]))
    value, new = ev.gain(world, np.array([0]), None)  # node 0 at cell 1: footprint 0..3, nothing unknown
    assert value == 0.0 and new.tolist() == []
    value, new = ev.gain(world, np.array([2]), None)  # node 2 at cell 5: 3..7, unknown 4..7
    assert value == 0.5 * 4 and sorted(new.tolist()) == [4, 5, 6, 7]
    value, new = ev.gain(world, np.array([2, 3]), None)  # cells 5 and 8: 4..7 and 6..9, together 4..9
    assert value == 0.5 * 6 and new.tolist() == [4, 5, 6, 7, 8, 9]
    explored = ev.counted(None, np.array([4, 5, 6, 7]))
    assert explored.tolist() == [False] * 4 + [True] * 4 + [False] * 2
    value, new = ev.gain(world, np.array([3]), explored)  # 6..9 less the counted 6, 7
    assert value == 0.5 * 2 and new.tolist() == [8, 9]
    more = ev.counted(explored, np.array([8]))
    assert more.tolist() == [False] * 4 + [True] * 5 + [False]
    assert explored.tolist() == [False] * 4 + [True] * 4 + [False] * 2  # the path's own copy is not changed
    # each origin cell's footprint is computed once
    assert sorted(map(tuple, (c[0] for c in calls))) == [(0, 1), (0, 5), (0, 8)]


def test_the_pull_is_minus_pull_per_metre_times_the_mean_finite_distance():
    s = JointMoveSearch(SearchSettings(pull_per_metre=0.5))
    dist = np.array([1.0, 3.0, np.inf, 6.0])
    assert s._pull(dist, np.array([0, 1])) == -0.5 * 2.0
    assert s._pull(dist, np.array([0, 2, 3])) == -0.5 * 3.5  # the unreachable node is left out of the mean
    assert s._pull(dist, np.array([2])) == 0.0


class PathGraph:
    """A graph of existing node ids with undirected edges (a, b, length) given in node indices."""

    def __init__(self, ids, edges):
        self.node_ids = np.asarray(ids, np.int64)
        self._edges = edges

    def edge_list(self):
        a, b, d = zip(*self._edges) if self._edges else ((), (), ())
        return np.array(a, np.int64), np.array(b, np.int64), np.array(d, float)


def test_the_distance_to_contamination_is_the_graph_distance_over_the_searched_worlds_graph():
    # lattice of 6 points, nodes at lattice ids 0, 1, 3, 4 (indices 0..3) in a path 0 -1 m- 1 -2 m- 3 -3 m- 4;
    # lattice ids 2 and 5 hold no node: infinite. Node k sits at map cell k.
    g = PathGraph([0, 1, 3, 4], [(0, 1, 1.0), (1, 2, 2.0), (2, 3, 3.0)])
    cleared = np.array([True, True, True, True, False, True])
    world = SimpleNamespace(truth_graph=g, cleared=cleared.reshape(1, 6), layout=fake_layout(range(6)))
    s = JointMoveSearch()
    d = s._distance_to_contamination(world)
    assert d.tolist() == [6.0, 5.0, np.inf, 3.0, 0.0, np.inf]
    # two contaminated nodes: the nearest counts; the edges are undirected
    world.cleared = np.array([False, True, True, True, False, True]).reshape(1, 6)
    assert s._distance_to_contamination(world).tolist() == [0.0, 1.0, np.inf, 3.0, 0.0, np.inf]
    # a graph node whose cell is cleared everywhere: every node 0, the others infinite
    world.cleared = np.ones((1, 6), bool)
    assert s._distance_to_contamination(world).tolist() == [0.0, 0.0, np.inf, 0.0, 0.0, np.inf]
    # a new graph (another map) gets its own distance matrix, the same graph reuses it
    g2 = PathGraph([0, 1, 3, 4], [(0, 1, 2.0), (1, 2, 2.0), (2, 3, 2.0)])
    world.truth_graph, world.cleared = g2, cleared.reshape(1, 6)
    assert s._distance_to_contamination(world).tolist() == [6.0, 4.0, np.inf, 2.0, 0.0, np.inf]
    assert s._edges_of[0] is g2


# --- candidates and the beam on a scripted world --------------------------------------------------------------


class ScriptedWorld:
    """A world whose preview reward of a joint move (tuple of node ids) is a table; node k sits at x = k.

    ``fork`` + ``step_to`` give a world at the stepped nodes with the same tables; ``nbrs`` maps a node to its
    (slot, node) edges; distances to contamination are all 0 (no contaminated node: no pull)."""

    def __init__(self, nodes, rewards, nbrs, n_lattice=10, failed=None, done=False):
        self.agent_nodes = np.asarray(nodes, np.int64)
        self.rewards = rewards
        self.nbrs = nbrs
        self.failed_agents = np.zeros(len(nodes), bool) if failed is None else np.asarray(failed, bool)
        self.done = done
        self.config = SimpleNamespace(reward_per_cell=1e-3)
        ids = np.arange(n_lattice)
        self.layout = SimpleNamespace(n_lattice=n_lattice, cell_flat=ids,
                                      cell_rc=np.stack([np.zeros_like(ids), ids], axis=1),
                                      xy=np.stack([ids.astype(float), np.zeros(n_lattice)], axis=1))
        self.truth_graph = PathGraph(ids, [])
        self.cleared = np.ones((1, n_lattice), bool)
        nb = -np.ones((n_lattice, N_SLOTS), np.int64)
        for node, edges in nbrs.items():
            nb[node, STAY_SLOT] = node
            for slot, other in edges:
                nb[node, slot] = other
        self.graph = SimpleNamespace(neighbors_lattice=nb)
        self.previewed = []

    def preview(self, t):
        key = tuple(int(x) for x in t)
        self.previewed.append(key)
        return {"reward": self.rewards.get(key, 0.0)}

    def fork(self, observations=True):
        assert observations is False
        twin = ScriptedWorld(self.agent_nodes, self.rewards, self.nbrs, self.layout.n_lattice, self.failed_agents,
                             self.done)
        twin.truth_graph, twin.cleared = self.truth_graph, self.cleared
        return twin

    def step_to(self, xy):
        self.agent_nodes = np.asarray(np.round(np.asarray(xy)[:, 0]), np.int64)


def rows(world):
    return world.graph.neighbors_lattice[world.agent_nodes]


def test_candidates_are_found_by_coordinate_ascent_in_agent_and_slot_order():
    # agent 0 at node 0 (slots 13 -> 1, 17 -> 2), agent 1 at node 5 (slots 11 -> 4, 13 -> 6, 7 -> 1)
    nbrs = {0: [(13, 1), (17, 2)], 5: [(11, 4), (13, 6), (7, 1)]}
    rewards = {(0, 5): 0.1, (1, 5): 0.3, (2, 5): 0.2, (1, 4): 0.25, (1, 6): 0.5, (1, 1): 9.0}
    w = ScriptedWorld([0, 5], rewards, nbrs)
    search = JointMoveSearch(SearchSettings(branch=16, pull_per_metre=0.0))
    out = search.candidates(w, rows(w))
    # agent 0: (1, 5) 0.3 beats (0, 5) 0.1, then (2, 5) 0.2 does not; agent 1 with agent 0 at 1: slot 7 -> (1, 1)
    # puts both on node 1 (skipped, never previewed), slot 11 -> (1, 4) 0.25, slot 13 -> (1, 6) 0.5
    assert w.previewed == [(0, 5), (1, 5), (2, 5), (1, 4), (1, 6)] and search.previews == 5
    assert [tuple(t.tolist()) for _, _, t, _ in out] == [(1, 6), (1, 5), (1, 4), (2, 5), (0, 5)]
    assert [v for v, _, _, _ in out] == [0.5, 0.3, 0.25, 0.2, 0.1]
    assert [r for _, r, _, _ in out] == [0.5, 0.3, 0.25, 0.2, 0.1]
    assert all(n is None for _, _, _, n in out)
    # branch keeps the best few
    assert [tuple(t.tolist()) for _, _, t, _ in JointMoveSearch(SearchSettings(branch=2, pull_per_metre=0.0))
            .candidates(w, rows(w))] == [(1, 6), (1, 5)]


def test_candidates_need_a_gain_above_a_nanounit_and_keep_ties_in_generation_order():
    nbrs = {0: [(13, 1), (17, 2)], 5: [(13, 6)]}
    # (1, 5) beats the start by exactly 1e-9: not taken as better, so agent 1 moves from (0, 5); (2, 5) ties
    # (0, 5) and comes later
    w = ScriptedWorld([0, 5], {(0, 5): 0.1, (1, 5): 0.1 + 1e-9, (2, 5): 0.1}, nbrs)
    out = JointMoveSearch(SearchSettings(branch=3, pull_per_metre=0.0)).candidates(w, rows(w))
    assert w.previewed == [(0, 5), (1, 5), (2, 5), (0, 6)]
    assert [tuple(t.tolist()) for _, _, t, _ in out] == [(1, 5), (0, 5), (2, 5)]
    # with a clear gain, agent 1's moves start from agent 0's better node
    nbrs = {0: [(13, 1)], 5: [(13, 6)]}
    w = ScriptedWorld([0, 5], {(1, 5): 0.2, (0, 6): 5.0, (1, 6): 0.3}, nbrs)
    out = JointMoveSearch(SearchSettings(branch=5, pull_per_metre=0.0)).candidates(w, rows(w))
    assert w.previewed == [(0, 5), (1, 5), (1, 6)]  # (0, 6) is never tried: agent 0 moved first
    assert [tuple(t.tolist()) for _, _, t, _ in out] == [(1, 6), (1, 5), (0, 5)]


def test_a_failed_agent_never_moves_and_the_explorer_adds_its_value_to_the_reward():
    nbrs = {0: [(13, 1)], 5: [(13, 6)]}
    w = ScriptedWorld([0, 5], {(1, 5): 0.2, (0, 6): 0.3}, nbrs, failed=[True, False])
    out = JointMoveSearch(SearchSettings(branch=5, pull_per_metre=0.0)).candidates(w, rows(w))
    assert w.previewed == [(0, 5), (0, 6)]
    assert [tuple(t.tolist()) for _, _, t, _ in out] == [(0, 6), (0, 5)]
    # explorer: node 6's footprint holds 3 unknown cells, each worth per_cell = 2 shares of reward_per_cell 1e-3
    unknown = np.zeros(10, bool)
    unknown[7:10] = True
    ev = ExplorationValue(unknown, lambda rc: [np.arange(max(0, int(c) - 1), min(10, int(c) + 4)) for _, c in rc], 2.0)
    w = ScriptedWorld([0, 5], {(0, 6): 0.3}, nbrs, failed=[True, False])
    out = JointMoveSearch(SearchSettings(branch=5, pull_per_metre=0.0)).candidates(w, rows(w), ev, None)
    # (0, 5): footprints 0..3 and 4..8 -> unknown 7, 8; (0, 6): 0..3 and 5..9 -> 7, 8, 9
    (v1, r1, t1, n1), (v2, r2, t2, n2) = out
    assert tuple(t1.tolist()) == (0, 6) and r1 == pytest.approx(0.3 + 1e-3 * 2.0 * 3) and v1 == r1
    assert n1.tolist() == [7, 8, 9]
    assert tuple(t2.tolist()) == (0, 5) and r2 == pytest.approx(1e-3 * 2.0 * 2) and n2.tolist() == [7, 8]


def test_the_pull_enters_the_value_but_not_the_reward():
    # node 1 is 2 m from the contaminated node 3 along 1 -2 m- 3, node 0 is 1 m from it along 0 -1 m- 3
    nbrs = {0: [(13, 1)]}
    w = ScriptedWorld([0], {(0,): 0.0, (1,): 0.2}, nbrs, n_lattice=4)
    w.truth_graph = PathGraph([0, 1, 2, 3], [(0, 3, 1.0), (1, 3, 2.0)])
    w.cleared = np.array([[True, True, True, False]])
    out = JointMoveSearch(SearchSettings(branch=5, pull_per_metre=0.25)).candidates(w, rows(w))
    # staying: 0 - 0.25 * 1; to 1: 0.2 - 0.25 * 2, lower, so staying ranks first
    assert [(tuple(t.tolist()), v, r) for v, r, t, _ in out] == [((0,), -0.25, 0.0), ((1,), 0.2 - 0.5, 0.2)]


def test_depth_one_ranks_the_first_moves_by_their_one_step_value():
    nbrs = {0: [(13, 1), (17, 2)]}
    w = ScriptedWorld([0], {(1,): 0.3, (2,): 0.2}, nbrs)
    search = JointMoveSearch(SearchSettings(depth=1, branch=3, pull_per_metre=0.0))
    ranked = search.ranked_first_moves(w)
    assert [r.tolist() for r in ranked] == [[1], [2], [0]]
    assert search.plan_nodes(w).tolist() == [1]
    # the root neighbours passed in replace the world's own at the first level
    allowed = -np.ones((1, N_SLOTS), np.int64)
    allowed[0, 17] = 2
    assert [r.tolist() for r in search.ranked_first_moves(w, root_neighbors=allowed)] == [[2], [0]]
    # a finished world: no move, stay put
    done = ScriptedWorld([4], {}, {4: [(13, 5)]}, done=True)
    assert [r.tolist() for r in search.ranked_first_moves(done)] == [[4]]


def test_a_deeper_search_prefers_the_first_move_whose_future_is_worth_more():
    # from 0: to 1 pays 0.3 now, and 1 leads nowhere; to 2 pays 0.1, and from 2 the move to 3 pays 1.0
    nbrs = {0: [(13, 1), (17, 2)], 1: [], 2: [(13, 3)], 3: []}
    rewards = {(1,): 0.3, (2,): 0.1, (3,): 1.0}
    w = ScriptedWorld([0], rewards, nbrs)
    one = JointMoveSearch(SearchSettings(depth=1, branch=3, pull_per_metre=0.0))
    assert one.plan_nodes(w).tolist() == [1]
    two = JointMoveSearch(SearchSettings(depth=2, beam=3, branch=3, pull_per_metre=0.0))
    # (the table pays by the end node, staying included) leaves: 0 -> 2 -> 3: 0.1 + 1.0; 0 -> 1 -> 1: 0.3 + 0.3;
    # 0 -> 0 -> 1: 0 + 0.3; 0 -> 2 -> 2: 0.1 + 0.1; ...: the distinct first moves 2, 1, 0
    assert [r.tolist() for r in two.ranked_first_moves(w)] == [[2], [1], [0]]
    assert w.agent_nodes.tolist() == [0]  # the searched world itself is never stepped
    # a beam of one keeps only the best child after level 1 (to 1, 0.3): its leaf only
    narrow = JointMoveSearch(SearchSettings(depth=2, beam=1, branch=3, pull_per_metre=0.0))
    assert [r.tolist() for r in narrow.ranked_first_moves(w)] == [[1]]
    # three levels: 0 -> 2 -> 3 -> 3 is worth 0.1 + 1.0 + 1.0, 0 -> 1 -> 1 -> 1 only 0.9
    three = JointMoveSearch(SearchSettings(depth=3, beam=3, branch=3, pull_per_metre=0.0))
    assert three.plan_nodes(w).tolist() == [2]


# --- fifth session: the survivors of the first mutation run (issue 27) -----------------------------------------


def test_plan_nodes_passes_the_root_neighbours_on():
    nbrs = {0: [(13, 1), (17, 2)]}
    w = ScriptedWorld([0], {(1,): 0.3, (2,): 0.2}, nbrs)
    allowed = -np.ones((1, N_SLOTS), np.int64)
    allowed[0, 17] = 2
    search = JointMoveSearch(SearchSettings(depth=1, branch=3, pull_per_metre=0.0))
    assert search.plan_nodes(w).tolist() == [1]
    assert search.plan_nodes(w, root_neighbors=allowed).tolist() == [2]


def test_a_leaf_is_worth_the_reward_collected_plus_its_pull():
    # the contaminated node 3 lies 2 m from node 0, 6 m from node 1 and 1 m from node 2; 0.1 per metre:
    # stay 0 - 0.2; to 1: 0.3 - 0.6 = -0.3; to 2: 0 - 0.1. The pull counts once, the reward once
    nbrs = {0: [(13, 1), (17, 2)]}
    w = ScriptedWorld([0], {(1,): 0.3}, nbrs, n_lattice=4)
    w.truth_graph = PathGraph([0, 1, 2, 3], [(1, 3, 6.0), (2, 3, 1.0), (0, 3, 2.0)])
    w.cleared = np.array([[True, True, True, False]])
    one = JointMoveSearch(SearchSettings(depth=1, branch=3, pull_per_metre=0.1))
    assert [r.tolist() for r in one.ranked_first_moves(w)] == [[2], [0], [1]]
    # two levels (nodes 1 and 2 have no edge: they stay): to 1 then stay is worth 0.3 + 0.3 - 0.6 = 0 (the table
    # pays by the end node), to 2 then stay 0 + 0 - 0.1, stay then to 2 also -0.1 but generated after it
    two = JointMoveSearch(SearchSettings(depth=2, beam=3, branch=3, pull_per_metre=0.1))
    assert [r.tolist() for r in two.ranked_first_moves(w)] == [[1], [2], [0]]


def test_unknown_cells_count_once_along_a_path_of_the_beam():
    # node 1 looks into the unknown cells 7, 8; node 3 into nothing, node 4 (one move past 3) into 5, 6, 9.
    # Depth 2: 0 -> 1 -> 1 is worth 2 cells (staying at 1 sees 7, 8 again: counted already), 0 -> 3 -> 4 is
    # worth 3: the search goes to 3 first. Counting 7, 8 twice would make 0 -> 1 -> 1 worth 4.
    nbrs = {0: [(13, 1), (17, 3)], 1: [], 3: [(13, 4)], 4: []}
    w = ScriptedWorld([0], {}, nbrs)
    sees = {0: [], 1: [7, 8], 3: [], 4: [5, 6, 9]}
    unknown = np.zeros(10, bool)
    unknown[5:] = True
    ev = ExplorationValue(unknown, lambda rc: [np.array(sees[int(c)], np.int64) for _, c in rc], 1.0)
    search = JointMoveSearch(SearchSettings(depth=2, beam=3, branch=3, pull_per_metre=0.0))
    assert [r.tolist() for r in search.ranked_first_moves(w, explorer=ev)] == [[3], [1], [0]]
    one = JointMoveSearch(SearchSettings(depth=1, branch=3, pull_per_metre=0.0))  # one step: 1 is worth the most
    assert one.ranked_first_moves(w, explorer=ev)[0].tolist() == [1]


def test_the_loop_breakers_alternatives_are_the_16_best_then_every_one_agent_change():
    # agent 0 at 0 (slot 13 -> 1), agent 1 at 5 (slot 11 -> 1, slot 13 -> 6)
    nbrs = {0: [(13, 1)], 5: [(11, 1), (13, 6)]}
    w = ScriptedWorld([0, 5], {(1, 5): 0.2, (1, 6): 0.1}, nbrs)
    allowed = rows(w)
    planner = SearchPlanner(SearchSettings(depth=1, branch=2, pull_per_metre=0.0))
    out = planner._alternatives(w, allowed, None, np.array([1, 5]))
    # the one-step candidates by value, all of them (branch 16, not 2): (1, 5), (1, 6), (0, 5); then from (1, 5)
    # each agent's every slot in slot order: agent 0 slot 12 (0) and 13 (1); agent 1 slot 11 (1: both on node 1,
    # skipped), 12 (5), 13 (6)
    assert [tuple(m.tolist()) for m in out] == [(1, 5), (1, 6), (0, 5), (0, 5), (1, 5), (1, 5), (1, 6)]
    assert all(m.dtype == np.int64 for m in out)
    # the exploration value ranks the candidates: node 6 looks into 3 unknown cells worth 100 shares of 1e-3 each
    unknown = np.zeros(10, bool)
    unknown[7:] = True
    ev = ExplorationValue(unknown, lambda rc: [np.arange(7, 10) if int(c) == 6 else np.zeros(0, np.int64)
                                               for _, c in rc], 100.0)
    out = planner._alternatives(w, allowed, ev, np.array([1, 5]))
    assert [tuple(m.tolist()) for m in out[:3]] == [(1, 6), (1, 5), (0, 5)]


class WallView:
    """What UnseenWalls reads of a BeliefView: a 5 x 12 grid, row 2 a cleared corridor of known free cells,
    rows 1 and 3 unknown, rows 0 and 4 known walls; cells 1 m, cell (r, c) holds x in [c, c + 1), y in [r, r + 1)."""

    def __init__(self, step, x):
        self.step_count = step
        self.agent_xy = np.array([[x, 2.5]])
        self.belief = np.full((5, 12), BELIEF_OCCUPIED, np.uint8)
        self.belief[2] = BELIEF_FREE
        self.belief[[1, 3]] = UNKNOWN
        self.cleared = np.zeros((5, 12), bool)
        self.cleared[2] = True
        self.sense_spacing = 2.0
        self.grid = SimpleNamespace(world_to_cell=lambda p: np.stack([np.floor(p[:, 1]), np.floor(p[:, 0])],
                                                                     axis=1).astype(np.int64))


def only_the_cell(cells):
    """A stand-in for the certain sight: each sensing point sees its own cell (UnseenWalls widens it by one)."""
    return [np.array([r * 12 + c], np.int64) for r, c in cells]


def test_unseen_walls_take_the_sensing_points_every_sense_spacing_along_the_move():
    uw = UnseenWalls()
    assert uw.update(WallView(1, 1.5), only_the_cell) is False  # the first decision: nothing to compare yet
    # from x = 1.5 to 7.5: 6 m at 2 m spacing, sensing at x = 3.5, 5.5, 7.5 (columns 3, 5, 7), seen widened by one
    # cell: columns 2..8. The corridor cells kept cleared and unseen, 0, 1, 9, 10, 11, prove their unknown
    # neighbours in rows 1 and 3 walls
    assert uw.update(WallView(2, 7.5), only_the_cell) is True
    cols = [0, 1, 9, 10, 11]
    expected = np.zeros((5, 12), bool)
    expected[1, cols] = expected[3, cols] = True
    assert np.array_equal(uw.walls, expected)
    # the next step, 7.5 to 9.5 (one sensing point, column 9; seen 8..10): columns 0..7 and 11 prove theirs; the
    # walls found before stay
    assert uw.update(WallView(3, 9.5), only_the_cell) is True
    expected[1, :] = expected[3, :] = True
    expected[1, 8] = expected[3, 8] = False
    assert np.array_equal(uw.walls, expected)
    # the same step again adds nothing
    assert uw.update(WallView(3, 9.5), only_the_cell) is False


def _belief_planner_setup(monkeypatch):
    """A real world after three greedy steps, a belief search with walls=1 whose belief world and exploration value
    are recorded when built."""
    from viper_sim.maps.dungeon import generate_dungeon
    from viper_sim.planners import BeliefView, make_planner
    from viper_sim.planners import search as search_mod
    from viper_sim.pursuit import World, WorldConfig

    world = World(generate_dungeon(3, tiles=10), WorldConfig(n_agents=2, max_steps=40), seed=3)
    obs = world.reset(seed=3)
    view = BeliefView(world)
    greedy = make_planner("greedy")
    greedy.reset(0)
    for _ in range(3):
        obs = world.step(greedy.plan(obs, view)).observations
    got = {}
    real_belief_world = BeliefView.belief_world

    def recording_belief_world(self, footprints=None, belief=None):
        got["belief"] = None if belief is None else np.array(belief)
        return real_belief_world(self, footprints=footprints, belief=belief)

    class RecordingValue(search_mod.ExplorationValue):
        def __init__(self, unknown, footprints, per_cell):
            got["unknown"], got["optimistic"] = np.array(unknown), footprints
            super().__init__(unknown, footprints, per_cell)

    monkeypatch.setattr(BeliefView, "belief_world", recording_belief_world)
    monkeypatch.setattr(search_mod, "ExplorationValue", RecordingValue)
    planner = SearchPlanner(SearchSettings(depth=1, beam=1, branch=2, explore=1.0, unseen_walls=1), break_loops=False)
    planner.reset(0)
    # walls "proven" in the upper half of the map's unknown cells (the test decides them; UnseenWalls' own proofs
    # are pinned above)
    unknown = world.belief == UNKNOWN
    walls = unknown.copy()
    walls[walls.shape[0] // 2:] = False
    planned = np.array(world.belief)
    planned[walls] = BELIEF_OCCUPIED
    assert walls.any() and (unknown & ~walls).any()
    return world, obs, view, planner, got, walls, planned


def test_walls_proven_before_are_planned_as_walls_at_every_decision(monkeypatch):
    world, obs, view, planner, got, walls, planned = _belief_planner_setup(monkeypatch)
    planner._unseen_walls.walls = walls.copy()  # proven at earlier decisions; nothing new to prove at this one
    planner.plan(obs, view)
    assert np.array_equal(got["belief"], planned)  # exactly the unknown walls turned occupied, nothing else
    assert np.array_equal(got["unknown"].reshape(planned.shape), planned == UNKNOWN)


def test_walls_proven_at_this_decision_are_planned_as_walls_and_block_the_optimistic_sight(monkeypatch):
    from viper_sim.planners.belief_sight import BeliefSight, sight_for

    world, obs, view, planner, got, walls, planned = _belief_planner_setup(monkeypatch)

    class ProvesNow:
        """Stands in for UnseenWalls: nothing known before, the walls above proven at this decision."""

        def __init__(self):
            self.walls = None

        def update(self, view, certain):
            self.walls = walls.copy()
            return True

    planner._unseen_walls = ProvesNow()
    planner.plan(obs, view)
    assert np.array_equal(got["belief"], planned)  # only unknown cells that are proven walls turn occupied
    # the exploration value looks through the planned belief: the new walls block its optimistic sight
    cells = world.layout.cell_rc[world.graph.node_ids]
    on_planned = sight_for(view, BeliefSight(), belief=planned).optimistic(cells)
    on_belief = sight_for(view, BeliefSight()).optimistic(cells)
    assert any(len(a) != len(b) for a, b in zip(on_planned, on_belief))  # the walls do change some footprints
    for a, b in zip(got["optimistic"](cells), on_planned):
        assert np.array_equal(np.sort(a), np.sort(b))
