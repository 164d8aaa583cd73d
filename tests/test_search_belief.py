"""The belief search (``--planner search`` / ``search-fast`` / ``search-deep`` / ``recommended``): the world
it searches is built from what the team knows, places the known nodes where they really are, predicts no
clearing the real step would not give, and its decisions do not depend on the unknown part of the map."""

from __future__ import annotations

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.learning.search_teacher import SearchTeacher
from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.planners import BeliefView, make_planner
from viper_sim.planners.candidate_filter import PolicyCandidateFilter, split_filter_options
from viper_sim.planners.registry import RECOMMENDED_PLANNER
from viper_sim.planners.search import SHIPPED, SearchPlanner, SearchSettings, neighbor_rows_of, parse_search_options
from viper_sim.pursuit import BELIEF_OCCUPIED, UNKNOWN, World, WorldConfig
from viper_sim.pursuit.graph import STAY_SLOT, NodeLayout
from viper_sim.pursuit.world import _MapCache


def world_on(seed: int, n_agents: int = 2, tiles: int = 10, max_steps: int = 40) -> tuple[World, list]:
    w = World(generate_dungeon(seed, tiles=tiles), WorldConfig(n_agents=n_agents, max_steps=max_steps), seed=seed)
    return w, w.reset(seed=seed)


def advance(world: World, obs, planner, steps: int):
    view = BeliefView(world)
    planner.reset(0)
    for _ in range(steps):
        if world.done:
            break
        obs = world.step(planner.plan(obs, view)).observations
    return obs


def belief_map(world: World) -> OccupancyMap:
    occ = world.map
    return OccupancyMap((world.belief == BELIEF_OCCUPIED).astype(np.uint8), occ.cell_size, occ.origin, None, "b",
                        occ.sensor_range)


def test_known_nodes_keep_their_real_cells_and_the_old_placement_would_have_moved_some():
    moved_by_old_rule = 0
    for seed in range(3):
        world, obs = world_on(seed)
        advance(world, obs, make_planner("greedy"), 6)
        bw = BeliefView(world).belief_world()
        ids = world.graph.node_ids
        assert np.array_equal(bw.layout.cell_rc[ids], world.layout.cell_rc[ids])
        # what the belief map's own placement rule (unknown as free) would do to the same nodes
        old = NodeLayout(belief_map(world), world.config.node_spacing)
        moved_by_old_rule += int((old.cell_rc[ids] != world.layout.cell_rc[ids]).any(axis=1).sum())
        # lattice points not yet known are placed on the belief (unknown as free): at the lattice point itself
        unknown_ids = np.flatnonzero(bw.layout.valid & ~world.graph.exists)
        base = np.stack([bw.layout.row0 + bw.layout.lat_ij[:, 0] * bw.layout.step,
                         bw.layout.col0 + bw.layout.lat_ij[:, 1] * bw.layout.step], axis=1)
        at_base = (bw.layout.cell_rc[unknown_ids] == base[unknown_ids]).all(axis=1)
        lattice_cell_open = world.belief[base[unknown_ids, 0], base[unknown_ids, 1]] != BELIEF_OCCUPIED
        assert at_base[lattice_cell_open].all()
    assert moved_by_old_rule > 0  # the scenario holds nodes the old fork misplaced: the check above is not vacuous


def test_the_belief_world_never_predicts_clearing_that_the_real_step_would_not_give():
    """Sight through known free cells only, movement and contamination through everything not known to be
    an obstacle: for any move, what the belief world calls cleared (on truly free cells) the real world
    clears too. Every move of agent 0 from the states of a greedy episode on two generated maps."""
    moves = 0
    predicted, real = 0, 0
    for seed in (0, 1):
        world, obs = world_on(seed, max_steps=25)
        view = BeliefView(world)
        planner = make_planner("greedy")
        planner.reset(seed)
        while not world.done:
            bw = view.belief_world()
            nb = world.graph.neighbors_lattice[world.agent_nodes]
            for k in np.flatnonzero(nb[0] >= 0):
                t = world.agent_nodes.copy()
                t[0] = nb[0, k]
                if t[0] == t[1]:
                    continue
                a = bw.fork(observations=False)
                a.step_to(world.layout.xy[t])
                b = world.fork()
                b.step_to(world.layout.xy[t])
                assert not (a.cleared & world.free & ~b.cleared).any()
                predicted += np.count_nonzero(a.cleared & ~world.cleared)
                real += np.count_nonzero(b.cleared & ~world.cleared)
                moves += 1
            obs = world.step(planner.plan(obs, view)).observations
    assert moves > 100 and 0 < predicted < real


def truth_replaced(world: World, rng: np.random.Generator) -> World:
    """A copy of ``world`` whose true map differs in every unknown cell (a random wall or free cell there),
    the team's knowledge (belief, cleared area, footprints, graph) unchanged."""
    unknown = world.belief == UNKNOWN
    cells = world.map.cells.copy()
    cells[unknown] = rng.random(int(unknown.sum())) < 0.5
    occ = world.map
    other = OccupancyMap(cells.astype(np.uint8), occ.cell_size, occ.origin, occ.start, occ.name, occ.sensor_range)
    twin = world.fork()
    cache = _MapCache(other, world.config)
    cache.layout = world.layout  # where the known nodes sit is the team's knowledge (its own observations)
    twin._cache = cache
    return twin


@pytest.mark.parametrize("spec", ["search-fast", "search:depth=2,beam=2,branch=2"])
def test_decisions_do_not_change_when_the_unknown_part_of_the_true_map_is_replaced(spec):
    rng = np.random.default_rng(7)
    world, obs = world_on(2, n_agents=3, max_steps=12)
    planner = make_planner(spec, break_loops=False)
    planner.reset(0)
    view = BeliefView(world)
    teacher_changed = 0
    while not world.done:
        other = truth_replaced(world, rng)
        assert (other.map.cells != world.map.cells).any()
        mine = planner.plan(obs, view)
        assert np.array_equal(mine, planner.plan(obs, BeliefView(other)))
        # the privileged teacher reads the truth: the replacement is real enough to change its choices
        teacher_changed += int(not np.array_equal(SearchTeacher(world, SearchSettings(depth=1)).plan(obs),
                                                  SearchTeacher(other, SearchSettings(depth=1)).plan(obs)))
        obs = world.step(mine).observations
    assert teacher_changed > 0


def test_the_loop_breaker_takes_the_next_ranked_move_at_a_repeated_observation():
    world, obs = world_on(3, n_agents=2)
    obs = advance(world, obs, make_planner("greedy"), 3)
    view = BeliefView(world)
    planner = SearchPlanner(SearchSettings(depth=1, branch=3))
    first = planner.plan(obs, view)
    again = planner.plan(obs, view)  # the same observation: a deterministic planner would loop
    assert planner.loops_broken == 1 and not np.array_equal(first, again)
    plain = SearchPlanner(SearchSettings(depth=1, branch=3), break_loops=False)
    assert np.array_equal(plain.plan(obs, view), plain.plan(obs, view)) and plain.loops_broken == 0
    planner.reset(0)
    assert np.array_equal(planner.plan(obs, view), first)  # reset forgets the observations met
    # once the search's own ranking (3 moves here) is used up, the wider alternatives follow: met 10 times,
    # the same observation gets 10 different joint moves, never a stall for good
    moves = {tuple(planner.plan(obs, view).tolist()) for _ in range(9)} | {tuple(first.tolist())}
    assert len(moves) == 10 and planner.loops_broken == 9


def test_exploration_value_draws_a_lone_agent_into_unknown_space():
    """With nothing to clear in sight and no contamination close, only the exploration value tells moves
    apart: with it the agent moves toward the most unknown space its optimistic footprint reaches."""
    world, obs = world_on(4, n_agents=1)
    view = BeliefView(world)
    explore = SearchPlanner(SearchSettings(depth=1, branch=3, pull_per_metre=0.0, explore=1.0), break_loops=False)
    blind = SearchPlanner(SearchSettings(depth=1, branch=3, pull_per_metre=0.0, explore=0.0), break_loops=False)
    for p in (explore, blind):
        p.reset(0)
    bw = view.belief_world()
    from viper_sim.planners.belief_sight import sight_for

    sight = sight_for(view)
    unknown = world.belief.ravel() == UNKNOWN
    row = obs[0].neighbors[obs[0].current]
    ids = obs[0].node_ids[np.maximum(row, 0)]
    reach = [int(unknown[np.asarray(sight.optimistic(bw.layout.cell_rc[[i]])[0])].sum()) if r >= 0 else -1
             for i, r in zip(ids, row)]
    def unknown_seen(planner) -> int:
        node = obs[0].node_ids[row[int(planner.plan(obs, view)[0])]]
        return int(unknown[np.asarray(sight.optimistic(bw.layout.cell_rc[[node]])[0])].sum())

    # measured on this map: 1,779 unknown cells in reach at best; without the value the agent stays (0)
    assert max(reach) > 0 and unknown_seen(explore) == max(reach)
    assert unknown_seen(blind) < max(reach)


def test_shipped_settings_and_the_recommended_planner_are_registered():
    assert RECOMMENDED_PLANNER in ("search-fast", "search-deep", "greedy", "durham") or \
        RECOMMENDED_PLANNER.startswith("policy:")
    rec = make_planner("recommended")
    assert rec.name == make_planner(RECOMMENDED_PLANNER).name
    assert make_planner("search-fast").search.settings == SHIPPED["search-fast"]
    deep = make_planner("search-deep:depth=4").search.settings
    assert deep.depth == 4 and deep.beam == SHIPPED["search-deep"].beam
    assert parse_search_options("search-fast:explore=0", "search-fast", SHIPPED["search-fast"]).explore == 0.0
    with pytest.raises(ConfigError, match="takes no argument"):
        make_planner("recommended:fast")
    with pytest.raises(ConfigError, match="explore"):
        make_planner("search-fast:explore=-1")
    with pytest.raises(ConfigError, match="not one of"):
        make_planner("search-fast:width=3")


def test_a_candidate_filter_keeps_each_agents_top_k_moves_and_the_search_picks_among_them():
    world, obs = world_on(5, n_agents=3, max_steps=20)
    obs = advance(world, obs, make_planner("greedy"), 2)
    view = BeliefView(world)
    cf = PolicyCandidateFilter("policies/cpu_small", top_k=3)
    probs = cf.policy.action_probabilities(obs)
    allowed = neighbor_rows_of(obs)
    kept = cf.restrict(obs, allowed)
    for i in range(len(obs)):
        moves = np.flatnonzero(kept[i] >= 0)
        assert len(moves) == min(3, int((probs[i] > 0).sum()))
        # each kept slot is at least as likely as every dropped one, and the filter never adds a move
        dropped = np.flatnonzero((allowed[i] >= 0) & (kept[i] < 0))
        assert probs[i, moves].min() >= probs[i, dropped].max(initial=0.0)
        assert np.array_equal(kept[i, moves], allowed[i, moves])
    filtered = make_planner("search-fast:filter=policies/cpu_small,topk=3", break_loops=False)
    filtered.reset(0)
    slots = filtered.plan(obs, view)
    assert all(s == STAY_SLOT or kept[i, s] >= 0 for i, s in enumerate(slots))
    # topk=25 keeps every move: the same decision as the search without a filter
    full = make_planner("search-fast:filter=policies/cpu_small,topk=25", break_loops=False)
    plain = make_planner("search-fast", break_loops=False)
    assert np.array_equal(full.plan(obs, view), plain.plan(obs, view))
    assert split_filter_options("search-fast:explore=0,filter=p,topk=2", "search-fast") == \
        ("search-fast:explore=0", "p", 2)
    with pytest.raises(ConfigError, match="topk= needs filter"):
        make_planner("search-fast:topk=3")
    with pytest.raises(ConfigError, match="topk = 0"):
        make_planner("search-fast:filter=policies/cpu_small,topk=0")


# --------------------------------------------------------------------------- unseen walls (walls=1)
class _View:
    """Just what UnseenWalls reads from a BeliefView, set by hand: 1 m cells, origin 0, range 3 m."""

    def __init__(self, belief, cleared, xy, step):
        self.belief, self.cleared, self.agent_xy, self.step_count = belief, cleared, np.asarray(xy, float), step
        self.grid = OccupancyMap(np.zeros(belief.shape, np.uint8), 1.0, (0.0, 0.0), None, "t", 3.0)
        self.sensor_range, self.sense_spacing = 3.0, 2.0


def _disc_sight(shape, radius=3.0):
    """Footprints as plain discs (an upper bound of any sight): every cell within radius of the origin."""
    rr, cc = np.mgrid[: shape[0], : shape[1]]

    def certain(cells):
        return [np.flatnonzero(np.hypot(rr - r, cc - c).ravel() <= radius) for r, c in np.asarray(cells)]
    return certain


def _room():
    """A 12 x 30 belief: a known room (rows 1-10, cols 1-28) in known walls, the wall cell (0, 5) unknown
    and the wall cell (5, 29) unknown; all of the room cleared."""
    belief = np.full((12, 30), BELIEF_OCCUPIED, np.uint8)
    belief[1:11, 1:29] = 1
    belief[0, 5] = UNKNOWN
    belief[5, 29] = UNKNOWN
    cleared = belief == 1
    return belief, cleared


def test_unseen_walls_are_unknown_neighbours_of_cleared_cells_that_survived_unseen():
    from viper_sim.planners.search import UnseenWalls

    belief, cleared = _room()
    walls = UnseenWalls()
    sight = _disc_sight(belief.shape)
    # the agent stays near (5, 26): (5, 28) beside the unknown (5, 29) is within its sight, (1, 5) is not
    assert not walls.update(_View(belief, cleared, [(26.0, 5.0)], 3), sight)  # first call: no evidence yet
    assert walls.update(_View(belief, cleared, [(26.0, 5.0)], 4), sight)
    assert walls.walls[0, 5] and not walls.walls[5, 29]  # (5, 28) was seen: it proves nothing
    assert int(walls.walls.sum()) == 1
    # the same step again adds nothing; a step skipped gives no evidence either
    assert not walls.update(_View(belief, cleared, [(26.0, 5.0)], 4), sight)
    far = _View(belief, cleared, [(10.0, 8.0)], 6)
    assert not walls.update(far, sight) and not walls.walls[5, 29]
    # consecutive again, the agent far away now: (5, 28) survived unseen, so (5, 29) is a wall
    assert walls.update(_View(belief, cleared, [(10.0, 8.0)], 7), sight) and walls.walls[5, 29]


def test_a_cell_recontaminated_or_swept_on_the_way_proves_nothing():
    from viper_sim.planners.search import UnseenWalls

    belief, cleared = _room()
    sight = _disc_sight(belief.shape)
    lost = cleared.copy()
    lost[1, 5] = False  # recontaminated during the step: (0, 5) may be open space
    walls = UnseenWalls()
    walls.update(_View(belief, cleared, [(26.0, 5.0)], 0), sight)
    walls.update(_View(belief, lost, [(26.0, 5.0)], 1), sight)
    assert not walls.walls[0, 5]
    # a move from (2, 5) to (26, 5) senses every 2 m on the way: (1, 5) was in sight at its start
    walls = UnseenWalls()
    walls.update(_View(belief, cleared, [(2.0, 5.0)], 0), sight)
    walls.update(_View(belief, cleared, [(26.0, 5.0)], 1), sight)
    assert not walls.walls[0, 5] and not walls.walls[5, 29]


def test_every_wall_the_search_proves_is_a_wall_of_the_true_map():
    world, obs = world_on(0, n_agents=3, tiles=20, max_steps=40)  # 31 steps; 16 walls proven on this map
    planner = make_planner("search-fast:walls=1")
    planner.reset(0)
    view = BeliefView(world)
    proven = 0
    while not world.done:
        obs = world.step(planner.plan(obs, view)).observations
        w = planner._unseen_walls.walls
        if w is not None:
            assert not (w & world.map.free).any()  # the truth, read by the test only
            proven = max(proven, int(w.sum()))
    assert proven > 0
