"""The world's rules on hand-built grids, with outcomes worked out by hand from the paper and DESIGN.md.

Every expected set below was computed on paper from the definitions (not read off the code):

- sensing: a cell is seen when a straight line from the agent reaches it with every earlier cell
  transparent (the first opaque cell is seen too); the agent senses at points every
  ``sense_spacing`` metres along its move and at its end (en-route sensing);
- recontamination (paper eq. 1): S = F(t) AND F(t+1), the cells seen from the end points both
  before and after the move; contamination floods free cells outside S (4-connected when
  unbounded, ``evader_speed`` metres per step when bounded), then this step's swept cells are
  cleared;
- frontier: cleared cells 4-adjacent to contaminated free cells; uncovered: outside F(t+1);
- node features (pursuit/README.md): (dx, dy) / 40, utility / 30 and uncovered utility / 30
  (-1 in contaminated space), guidepost, cleared, counterfactual cleared, occupancy.

Grids use 1 m cells and a 1 m node spacing, so every free cell is a node. With a 1 m sensor an
agent knows only one cell ahead, so two-cell moves are flown with ``step_to`` (arrival points, the
same update as ``step``). Rows are listed from row 0 (the south) upwards.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.pursuit import BELIEF_FREE, BELIEF_OCCUPIED, UNKNOWN, World, WorldConfig
from viper_sim.pursuit.clearing import frontier_mask, frontier_points, spread_bounded, spread_steps, spread_unbounded
from viper_sim.pursuit.visibility import VisibilityFan, seal_diagonal_gaps, segments_clear, supercover_offsets

STAY = 12


def grid(*rows: str) -> np.ndarray:
    """'.' free, '#' obstacle; rows[0] is row 0."""
    return np.array([[ch == "." for ch in r] for r in rows], dtype=bool)


def tiny_world(free: np.ndarray, n_agents: int = 1, **cfg) -> World:
    base = dict(n_agents=n_agents, sensor_range=1.0, node_spacing=1.0, sense_spacing=1.0, utility_range=16.0,
                frontier_block=1)
    base.update(cfg)
    return World(OccupancyMap.from_free(free, cell_size=1.0, name="hand"), WorldConfig(**base), seed=0)


def node(world: World, rc: tuple[int, int]) -> int:
    hits = np.flatnonzero((world.layout.cell_rc == np.asarray(rc)).all(axis=1) & world.layout.valid)
    assert len(hits) == 1, rc
    return int(hits[0])


def slot(dr: int, dc: int) -> int:
    return (dr + 2) * 5 + (dc + 2)


def fly(world: World, *cells_rc: tuple[int, int]):
    """Every agent flies to the centre of the given cell (x = col, y = row on these 1 m grids)."""
    return world.step_to(np.array([[c, r] for r, c in cells_rc], dtype=float))


def cells(mask: np.ndarray) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in np.argwhere(mask)}


def row_cells(*cols: int, row: int = 0) -> set[tuple[int, int]]:
    return {(row, c) for c in cols}


# ----------------------------------------------------------------------------- one step

POCKET = grid(
    "###.#####",  # row 0: a one-cell pocket at (0, 3), seen only from (1, 3)
    ".........",  # row 1: the corridor
    "#########",
)


def test_one_step_clears_the_end_point_and_the_swept_corridor_and_recontaminates_behind():
    """Agent (range 1 m) at (1, 2) moves two cells east to (1, 4), sensing at (1, 3) and (1, 4).

    Reset: F(t) = {(1,1), (1,2), (1,3)}. Move: S = F(t) & F(t+1) = {(1,3)}; contamination from
    (1,0) floods (1,1), (1,2); the pocket (0,3) is contaminated but boxed in by S; then the swept
    cells (1,2), (1,3), (1,4), (1,5) and the pocket, seen only en route from (1,3), are cleared."""
    w = tiny_world(POCKET)
    w.reset(start_nodes=[node(w, (1, 2))])
    assert cells(w.cleared) == {(1, 1), (1, 2), (1, 3)}
    res = fly(w, (1, 4))
    assert cells(w.cleared) == {(1, 2), (1, 3), (1, 4), (1, 5), (0, 3)}
    assert w.metrics["newly_cleared"] == 3 and w.metrics["recontaminated"] == 1  # (1,4) (1,5) (0,3); lost (1,1)
    assert res.reward == pytest.approx(1e-3 * (3 - 1) - 2.0 / 30.0)
    assert cells(w.frontier) == {(1, 2), (1, 5)}
    assert cells(w.uncovered_frontier) == {(1, 2)}  # (1,5) is in F(t+1), (1,2) was seen only in passing
    assert w.agent_footprints[0].size and set(np.divmod(w.agent_footprints[0], 9)[1].tolist()) >= {3, 4, 5}
    assert cells(w.belief == BELIEF_FREE) == {(1, 1), (1, 2), (1, 3), (1, 4), (1, 5), (0, 3)}
    assert cells(w.belief == BELIEF_OCCUPIED) == {(0, 2), (2, 2), (2, 3), (0, 4), (2, 4)}
    assert w.metrics["trajectory_length"] == pytest.approx(2.0) and w.metrics["step_length"] == pytest.approx(2.0)
    assert w.metrics["explored_rate"] == pytest.approx(6 / 10)
    assert w.metrics["cleared_rate"] == pytest.approx(5 / 10)


def test_preview_gives_what_the_step_then_does_and_changes_nothing():
    w = tiny_world(POCKET)
    w.reset(start_nodes=[node(w, (1, 2))])
    before = w.cleared.copy()
    p = w.preview([node(w, (1, 4))])
    assert np.array_equal(w.cleared, before)
    assert (p["newly_cleared"], p["recontaminated"]) == (3, 1)
    assert p["step_length"] == pytest.approx(2.0) and p["cleared_rate"] == pytest.approx(0.5) and not p["success"]
    assert p["reward"] == pytest.approx(1e-3 * 2 - 2.0 / 30.0)
    assert fly(w, (1, 4)).reward == pytest.approx(p["reward"])


CORRIDOR = grid("...........")  # one row, cols 0..10, no walls (the map edge stops sight)


@pytest.mark.parametrize("sense_spacing, expected", [
    (2.0, {5, 6, 7}),  # end point only: (3) and (4) leave the guard and are recontaminated
    (1.0, {4, 5, 6, 7}),  # en route from (5): (4) is seen again after the flood, (3) is not
])
def test_cells_that_leave_the_guard_are_recontaminated(sense_spacing, expected):
    """Agent at 4 (sees 3..5) moves to 6 (sees 5..7): only S = {5} guards, so the contamination
    on the left floods 3 and 4 (a guard of F(t) alone, of F(t) | F(t+1), or of everything swept
    would keep them)."""
    w = tiny_world(CORRIDOR, sense_spacing=sense_spacing)
    w.reset(start_nodes=[node(w, (0, 4))])
    assert cells(w.cleared) == row_cells(3, 4, 5)
    fly(w, (0, 6))
    assert cells(w.cleared) == row_cells(*expected)
    assert w.metrics["recontaminated"] == len({3, 4, 5} - expected)


def test_cells_seen_only_in_passing_do_not_guard():
    """POCKET grid, agent at (1,3) (sees the pocket) flies to (1,5), sensing at (1,4) and (1,5).
    S = F(t) & F(t+1) = {(1,4)}: (1,3), seen again only en route, does not guard, so the flood
    from the west takes (1,2), (1,3) and the pocket (0,3); the sweep re-clears (1,3) but not the
    pocket, which (1,4) cannot see."""
    w = tiny_world(POCKET)
    w.reset(start_nodes=[node(w, (1, 3))])
    assert cells(w.cleared) == {(1, 2), (1, 3), (1, 4), (0, 3)}
    fly(w, (1, 5))
    assert cells(w.cleared) == {(1, 3), (1, 4), (1, 5), (1, 6)}
    assert w.metrics["recontaminated"] == 2  # (1,2) and the pocket


@pytest.mark.parametrize("speed, expected", [(None, {5, 6, 7}), (1.0, {4, 5, 6, 7}), (2.0, {5, 6, 7})])
def test_a_bounded_evader_gets_only_as_far_as_its_speed(speed, expected):
    """Same move, end-point sensing: a 1 m/step evader at (2) reaches (3) only; at 2 m/step (4) too."""
    w = tiny_world(CORRIDOR, sense_spacing=2.0, evader_speed=speed)
    w.reset(start_nodes=[node(w, (0, 4))])
    fly(w, (0, 6))
    assert cells(w.cleared) == row_cells(*expected)


def test_a_cell_seen_before_and_after_by_a_second_agent_holds_the_contamination_back():
    """Agent 1 stays at 2 (sees 1..3, S includes them); agent 0 moves 5 -> 7. The flood from the
    left stops at the held cells; (4) and (5), seen by agent 0 only before the move, are lost."""
    w = tiny_world(CORRIDOR, n_agents=2, sense_spacing=2.0)
    w.reset(start_nodes=[node(w, (0, 5)), node(w, (0, 2))])
    assert cells(w.cleared) == row_cells(1, 2, 3, 4, 5, 6)
    fly(w, (0, 7), (0, 2))
    # S = {1, 2, 3} | {6}; contaminated 0, 7..10; (0) cannot pass 1; (4), (5) sit between 3 and 6
    # with no contamination source (0 is held back, 7 is swept) -> they stay cleared
    assert cells(w.cleared) == row_cells(1, 2, 3, 4, 5, 6, 7, 8)
    assert w.metrics["recontaminated"] == 0


def test_failed_agent_neither_moves_nor_senses():
    from viper_sim.pursuit import AgentFailure

    w = tiny_world(CORRIDOR, n_agents=2, sense_spacing=2.0, failures=(AgentFailure(0, at_step=0),))
    w.reset(start_nodes=[node(w, (0, 4)), node(w, (0, 8))])
    fly(w, (0, 6), (0, 8))
    assert w.failed_agents.tolist() == [True, False]
    assert w.agent_nodes[0] == node(w, (0, 4)) and w.agent_footprints[0].size == 0
    # the failed agent no longer guards: (3..5) are flooded from the left, (7..9) held by agent 1
    assert cells(w.cleared) == row_cells(7, 8, 9)


def test_step_by_slot_is_the_same_update_as_flying_to_the_node():
    a, b = tiny_world(POCKET, sensor_range=2.0), tiny_world(POCKET, sensor_range=2.0)
    for w in (a, b):
        w.reset(start_nodes=[node(w, (1, 2))])
    ra = a.step([slot(0, 2)])
    rb = fly(b, (1, 4))
    assert np.array_equal(a.cleared, b.cleared) and np.array_equal(a.belief, b.belief)
    assert a.agent_nodes.tolist() == b.agent_nodes.tolist() == [node(a, (1, 4))]
    assert ra.reward == pytest.approx(rb.reward)


def test_two_agents_choosing_one_node_the_lower_index_keeps_it():
    """Agents at (2,1) and (2,3) both pick (2,2): agent 0 gets it; agent 1 takes the unclaimed
    neighbour of its own node nearest to (2,2), which is 1 m from it (several are: any will do)."""
    w = tiny_world(np.ones((5, 5), dtype=bool), n_agents=2, sensor_range=10.0)
    w.reset(start_nodes=[node(w, (2, 1)), node(w, (2, 3))])
    got = w.resolve_actions([slot(0, 1), slot(0, -1)])
    assert got[0] == node(w, (2, 2))
    other = tuple(int(x) for x in w.layout.cell_rc[got[1]])
    assert other != (2, 2) and abs(other[0] - 2) + abs(other[1] - 2) == 1
    with pytest.raises(Exception, match="no edge"):
        w.resolve_actions([slot(0, -2), STAY])  # (2,-1) is off the map


# ----------------------------------------------------------------------------- node features

def test_every_node_feature_on_a_corridor_after_one_step():
    """Corridor 0..10, agents at 2 and 7 (range 1 m); agent 0 stays, agent 1 moves to 9, sensing
    at 8 and 9. S = {1,2,3} | {8}: the flood from (4), (5) takes (6), (7); the sweep re-clears (7).
    Cleared {1,2,3,7,8,9,10}; frontier {1, 3, 7}; uncovered {7}; known free {1,2,3,6,...,10}.
    Utility (range 1.5 m: a node counts points at most 1 cell away, seen through known free cells):
    node 1: pt 1; node 2: pts 1, 3; node 3: pt 3; node 6: contaminated -> -1; nodes 7, 8: pt 7
    (uncovered); nodes 9, 10: none."""
    w = tiny_world(CORRIDOR, n_agents=2, utility_range=1.5)
    w.reset(start_nodes=[node(w, (0, 2)), node(w, (0, 7))])
    obs = fly(w, (0, 2), (0, 9)).observations
    assert cells(w.cleared) == row_cells(1, 2, 3, 7, 8, 9, 10)
    assert cells(w.frontier) == row_cells(1, 3, 7) and cells(w.uncovered_frontier) == row_cells(7)
    assert [int(x) for x in w.agent_nodes] == [node(w, (0, 2)), node(w, (0, 9))]

    o0, o1 = obs
    col = {int(n): int(w.layout.cell_rc[n][1]) for n in o0.node_ids}
    assert sorted(col.values()) == [1, 2, 3, 6, 7, 8, 9, 10]
    at = {c: k for k, c in enumerate(col[int(n)] for n in o0.node_ids)}
    util = {1: 1, 2: 2, 3: 1, 6: -1, 7: 1, 8: 1, 9: 0, 10: 0}
    unc = {1: 0, 2: 0, 3: 0, 6: -1, 7: 1, 8: 1, 9: 0, 10: 0}
    for ob in obs:
        f = ob.features
        assert f.shape == (8, 8) and f.dtype == np.float32
        assert {c: round(float(f[k, 2]) * 30) for c, k in at.items()} == util
        assert {c: round(float(f[k, 3]) * 30) for c, k in at.items()} == unc
        assert {c: float(f[k, 5]) for c, k in at.items()} == {c: float(c != 6) for c in at}
        assert not f[:, 6].any()  # unbounded evader: no counterfactual signal
        assert np.allclose(f[:, 1], 0.0)  # one row: dy = 0
    for ob, own, other in ((o0, 2, 9), (o1, 9, 2)):
        f = ob.features
        assert ob.current == at[own]
        assert np.allclose(f[:, 0], [(col[int(n)] - own) / 40.0 for n in ob.node_ids])
        assert {c for c, k in at.items() if f[k, 7]} == {other}  # occupancy by another agent
    # guidepost: agent 0 stands on utility -> only its node; agent 1 (utility 0) -> path to node 8
    assert {c for c, k in at.items() if o0.features[k, 4]} == {2}
    assert {c for c, k in at.items() if o1.features[k, 4]} == {9, 8}
    # raw counts through the public helper agree
    ids, u, uu = w.node_utility()
    assert {col[int(n)]: int(x) for n, x in zip(ids, u)} == util
    assert {col[int(n)]: int(x) for n, x in zip(ids, uu)} == unc


def test_counterfactual_cleared_with_a_bounded_evader():
    """Same step with a 1 m/step evader. Unguarded for one more step, contamination at 0, 4..6
    would move one cell: (1), (3), (7) would fall; (2), (8), (9), (10) would stay cleared."""
    w = tiny_world(CORRIDOR, n_agents=2, utility_range=1.5, evader_speed=1.0)
    w.reset(start_nodes=[node(w, (0, 2)), node(w, (0, 7))])
    obs = fly(w, (0, 2), (0, 9)).observations
    assert cells(w.cleared) == row_cells(1, 2, 3, 7, 8, 9, 10)
    f = obs[0].features
    cf = {int(w.layout.cell_rc[n][1]): float(f[k, 6]) for k, n in enumerate(obs[0].node_ids)}
    assert cf == {1: 0.0, 2: 1.0, 3: 0.0, 6: 0.0, 7: 0.0, 8: 1.0, 9: 1.0, 10: 1.0}


def test_dx_dy_follow_east_and_north():
    """A 5 x 5 open room, agent at (row 1, col 3): a node at (row r, col c) has dx = (c - 3) / 40,
    dy = (r - 1) / 40 (x east along columns, y north along rows)."""
    w = tiny_world(np.ones((5, 5), dtype=bool), sensor_range=10.0)
    ob = w.reset(start_nodes=[node(w, (1, 3))])[0]
    rc = w.layout.cell_rc[ob.node_ids]
    assert np.allclose(ob.features[:, 0], (rc[:, 1] - 3) / 40.0)
    assert np.allclose(ob.features[:, 1], (rc[:, 0] - 1) / 40.0)
    assert np.allclose(ob.node_xy, rc[:, ::-1])
    assert w.success  # the whole room is in view at once


def test_observation_fields_masks_and_a_failed_agents_single_action():
    from viper_sim.pursuit import AgentFailure

    w = tiny_world(CORRIDOR, n_agents=2, failures=(AgentFailure(1, at_step=0),))
    w.reset(start_nodes=[node(w, (0, 2)), node(w, (0, 7))])
    obs = fly(w, (0, 4), (0, 9)).observations  # agent 1 fails before moving
    idx = {int(n): k for k, n in enumerate(obs[0].node_ids)}
    for i, ob in enumerate(obs):
        assert ob.agent_index == i
        assert ob.agent_nodes.tolist() == [idx[int(x)] for x in w.agent_nodes]
        assert ob.node_xy.dtype == np.float32 and not ob.node_xy.flags.writeable
        assert np.array_equal(ob.neighbors, obs[0].neighbors) and ob.neighbors.shape == (ob.n_nodes, 25)
        others = [k for k in ob.agent_nodes.tolist() if k != ob.current]
        assert ob.features[others, 7].tolist() == [1.0] * len(others)
    assert obs[0].action_mask.tolist() == (obs[0].neighbors[obs[0].current] >= 0).tolist()
    assert obs[0].action_mask.sum() > 1 and obs[0].action_mask[STAY]
    assert np.flatnonzero(obs[1].action_mask).tolist() == [STAY]  # failed: it can only stay


def test_guidepost_leads_each_agent_to_its_nearest_node_with_utility():
    """Corridor 0..10, range 2 m, utility range 0.5 m (a node counts only a point on its own cell).
    Agents at 2 and 8 see 0..4 and 6..10: the frontier is 4 and 6, both next to the contaminated
    (5), so nodes 4 and 6 have utility 1; each agent's guidepost runs from its node to the nearer."""
    w = tiny_world(CORRIDOR, n_agents=2, sensor_range=2.0, utility_range=0.5)
    w.reset(start_nodes=[node(w, (0, 2)), node(w, (0, 8))])
    assert cells(w.frontier) == row_cells(4, 6)
    ob = w.observe()
    col = [int(w.layout.cell_rc[n][1]) for n in ob[0].node_ids]
    util = {c: round(float(f) * 30) for c, f in zip(col, ob[0].features[:, 2])}
    assert util == {0: 0, 1: 0, 2: 0, 3: 0, 4: 1, 6: 1, 7: 0, 8: 0, 9: 0, 10: 0}
    guide0 = {c for c, g in zip(col, ob[0].features[:, 4]) if g}
    guide1 = {c for c, g in zip(col, ob[1].features[:, 4]) if g}
    assert 2 in guide0 and 4 in guide0 and guide0 <= {2, 3, 4}
    assert 8 in guide1 and 6 in guide1 and guide1 <= {6, 7, 8}


def test_an_agent_that_cannot_reach_any_utility_has_no_guidepost_and_the_next_one_still_does():
    """Room A (0..3) is walled off from corridor B (5..10). Agent 0 at 1 sees all of A (no
    frontier there); agent 1 at 6 sees 5..9: the only utility is at node 9, out of agent 0's reach."""
    w = tiny_world(grid("....#......"), n_agents=2, sensor_range=3.0, utility_range=0.5)
    obs = w.reset(start_nodes=[node(w, (0, 1)), node(w, (0, 6))])
    assert cells(w.frontier) == row_cells(9)
    col = [int(w.layout.cell_rc[n][1]) for n in obs[0].node_ids]
    assert {c for c, f in zip(col, obs[0].features[:, 2]) if f > 0} == {9}
    assert not obs[0].features[:, 4].any()
    guide1 = {c for c, g in zip(col, obs[1].features[:, 4]) if g}
    assert {6, 9} <= guide1 <= {6, 7, 8, 9}


@pytest.mark.parametrize("seed", [2, 6])
def test_utility_matches_a_brute_force_count_on_a_dungeon(seed):
    """0.4 m cells, 4 m node lattice (offset from the map corner), 16 m utility range: for every
    node, utility = frontier points (3 x 3 tiles) closer than 16 m with a clear line through known
    free cells, counted pair by pair; -1 in contaminated space."""
    from viper_sim.maps.dungeon import generate_dungeon
    from viper_sim.pursuit.visibility import segments_clear

    w = World(generate_dungeon(seed, tiles=8), WorldConfig(n_agents=2), seed=seed)
    obs = w.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        acts = [int(rng.choice(np.flatnonzero(o.action_mask))) for o in obs]
        obs = w.step(acts).observations
    lay = w.layout
    assert lay.row0 > 0 or lay.col0 > 0
    pts, unc = frontier_points(w.frontier, w.uncovered_frontier, 3)
    known_free = (w.belief == BELIEF_FREE).ravel()
    ids, util, uu = w.node_utility()
    assert len(pts) > 3 and (util > 0).sum() > 3
    range_cells = 16.0 / 0.4
    for n, u, v in zip(ids, util, uu):
        rc = lay.cell_rc[n]
        if not w.cleared[tuple(rc)]:
            assert u == v == -1
            continue
        close = ((pts - rc) ** 2).sum(axis=1) < range_cells ** 2
        ok = np.zeros(len(pts), dtype=bool)
        if close.any():
            ok[close] = segments_clear(known_free, w.cleared.shape[1], np.repeat(rc[None], close.sum(), 0), pts[close])
        assert (u, v) == (ok.sum(), (ok & unc).sum()), int(n)


# ----------------------------------------------------------------------------- sight

def open_room_footprint(radius: float, size: int = 11) -> set[tuple[int, int]]:
    fan = VisibilityFan(radius, (size, size))
    fp = fan.footprints(fan.padded(np.ones((size, size), dtype=bool)), np.array([[size // 2, size // 2]]))[0]
    return {divmod(int(i), size) for i in fp}


@pytest.mark.parametrize("radius", [1.0, 2.5, 4.0, 5.0])
def test_in_an_open_room_sight_is_exactly_the_disc(radius):
    c = 5
    disc = {(r, q) for r in range(11) for q in range(11) if (r - c) ** 2 + (q - c) ** 2 <= radius * radius}
    assert open_room_footprint(radius) == disc


WALLS = {
    "horizontal": lambda r, c: r == 4,
    "vertical": lambda r, c: c == 4,
    "diagonal": lambda r, c: r == c,
    "anti-diagonal": lambda r, c: r + c == 8,
}


@pytest.mark.parametrize("orientation", sorted(WALLS))
def test_no_sight_through_a_wall_of_any_orientation(orientation):
    """A one-cell wall across a 9 x 9 room (the diagonals touch only at corners). From every free
    cell, nothing beyond the wall is seen, except, for a diagonal wall, the free cell of a corner
    gap (4-adjacent to two wall cells) that sealing turned opaque: it is seen as the first opaque
    cell of a line. No cell farther from the wall is ever seen from the other side."""
    n = 9
    rr, cc = np.mgrid[0:n, 0:n]
    wall = WALLS[orientation](rr, cc)
    free = ~wall
    side, _ = ndimage.label(free)
    touches = ndimage.convolve(wall.astype(int), np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]]), mode="constant")
    gap_cells = free & (touches >= 2)
    fan = VisibilityFan(12.0, (n, n))
    sight = fan.padded(seal_diagonal_gaps(free))
    # from every free cell that still lets sight through (an agent standing on a sealed gap cell
    # sees through the corner it sits in: a known limitation, see tests/README.md)
    origins = np.argwhere(seal_diagonal_gaps(free))
    for o, fp in zip(origins, fan.footprints(sight, origins)):
        seen = np.zeros(n * n, dtype=bool)
        seen[fp] = True
        far = seen.reshape(n, n) & free & (side != side[tuple(o)])
        assert not (far & ~gap_cells).any(), (orientation, tuple(o), cells(far & ~gap_cells))
        if orientation in ("horizontal", "vertical"):
            assert not far.any()
        # the wall itself faces the observer: some wall cells are seen (that is how obstacles are found)
        assert (seen.reshape(n, n) & wall).any()


def test_sealing_closes_both_diagonal_gaps_and_leaves_everything_else():
    # main diagonal gap: opaque (0,0), (1,1) -> the upper-row transparent cell (0,1) is sealed
    t = seal_diagonal_gaps(grid("#.", ".#"))
    assert cells(~t) == {(0, 0), (1, 1), (0, 1)}
    # anti-diagonal gap: opaque (0,1), (1,0) -> (0,0) is sealed
    t = seal_diagonal_gaps(grid(".#", "#."))
    assert cells(~t) == {(0, 1), (1, 0), (0, 0)}
    # no gap: unchanged
    g = grid("..#", ".##", "...")
    assert np.array_equal(seal_diagonal_gaps(g), g)


def test_a_world_across_an_anti_diagonal_wall_clears_nothing_deep_on_the_far_side():
    n = 9
    rr, cc = np.mgrid[0:n, 0:n]
    free = rr + cc != n - 1
    w = tiny_world(free, sensor_range=12.0)
    w.reset(start_nodes=[node(w, (1, 1))])
    far = free & (rr + cc > n - 1)
    assert not (w.cleared & far & (rr + cc > n)).any()  # at most the gap cells next to the wall
    assert not ((w.belief == BELIEF_FREE) & far & (rr + cc > n)).any()
    assert (w.belief[far & (rr + cc > n)] == UNKNOWN).all()


def test_segment_lines_and_supercover():
    free = grid(".....", "..#..", ".....").ravel()
    assert segments_clear(free, 5, np.array([[0, 0], [0, 0], [2, 0]]), np.array([[0, 4], [2, 4], [0, 4]])).tolist() == [
        True, False, False]
    # supercover: a diagonal through a corner touches both side cells; symmetric in its ends
    assert {tuple(x) for x in supercover_offsets(1, 1)} == {(0, 0), (0, 1), (1, 0), (1, 1)}
    assert {tuple(x) for x in supercover_offsets(1, 2)} == {(0, 0), (0, 1), (1, 1), (1, 2)}
    assert {tuple(-x) for x in supercover_offsets(-1, -2)} == {tuple(x) for x in supercover_offsets(1, 2)}


# ----------------------------------------------------------------------------- spread

def reference_bounded_spread(contaminated: np.ndarray, passable: np.ndarray, steps: int) -> np.ndarray:
    """Independent reference: `steps` rounds over the whole set; every round takes cross steps,
    every second round (the 2nd, 4th, ...) also diagonal steps, a diagonal step needing at least
    one of its two side cells passable."""
    rows, cols = contaminated.shape
    reached = {(r, c) for r, c in np.argwhere(contaminated)}

    def ok(r, c):
        return 0 <= r < rows and 0 <= c < cols and bool(passable[r, c])

    for k in range(steps):
        new = set()
        for r, c in reached:
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                if ok(r + dr, c + dc):
                    new.add((r + dr, c + dc))
            if k % 2 == 1:
                for dr, dc in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                    if ok(r + dr, c + dc) and (ok(r + dr, c) or ok(r, c + dc)):
                        new.add((r + dr, c + dc))
        reached |= new
    out = np.zeros_like(contaminated)
    for r, c in reached:
        out[r, c] = True
    return out


def test_bounded_spread_around_a_corner_by_hand():
    """From (0,0) with (2,0) blocked, two rounds (cross, then cross + diagonal): the diagonal
    (1,0) -> (2,1) is allowed because its side (1,1) is free, though (2,0) is not."""
    passable = grid("...", "...", "#..")
    start = np.zeros((3, 3), dtype=bool)
    start[0, 0] = True
    got = spread_bounded(start, passable, 2)
    assert cells(got) == {(0, 0), (1, 0), (0, 1), (1, 1), (0, 2), (2, 1), (1, 2)}
    assert cells(spread_bounded(start, passable, 1)) == {(0, 0), (1, 0), (0, 1)}
    assert cells(spread_bounded(start, passable, 3)) == cells(passable)


def test_bounded_spread_never_slips_through_a_diagonal_gap():
    passable = grid(".#", "#.")
    start = np.zeros((2, 2), dtype=bool)
    start[0, 0] = True
    assert cells(spread_bounded(start, passable, 10)) == {(0, 0)}
    assert cells(spread_unbounded(start, passable)) == {(0, 0)}


@pytest.mark.parametrize("seed", range(6))
def test_bounded_spread_matches_the_reference_on_random_rooms(seed):
    rng = np.random.default_rng(seed)
    passable = rng.random((14, 17)) > 0.3
    start = passable & (rng.random(passable.shape) < 0.03)
    start[0, 0] = passable[0, 0]
    for steps in (1, 2, 3, 4, 7):
        expected = reference_bounded_spread(start, passable, steps)
        assert np.array_equal(spread_bounded(start, passable, steps), expected), steps
    # unbounded: every 4-connected region of passable cells holding contamination
    labels, _ = ndimage.label(passable)
    expected = np.isin(labels, np.unique(labels[start])) & (labels > 0) | start
    assert np.array_equal(spread_unbounded(start, passable), expected)


def test_spread_keeps_contamination_where_it_already_is_and_counts_steps():
    contaminated = grid("#.", "..")  # (0,0) 'contaminated' although not passable: it stays
    contaminated[0, 0] = True
    contaminated[0, 1] = contaminated[1, 0] = contaminated[1, 1] = False
    passable = grid("#.", "..")
    assert spread_bounded(contaminated, passable, 1)[0, 0] and spread_unbounded(contaminated, passable)[0, 0]
    assert spread_steps(20.0, 0.4) == 50 and spread_steps(1.0, 0.4) == 3 and spread_steps(0.8, 0.4) == 2
    assert spread_steps(2.0, 1.0) == 2


def test_frontier_is_cleared_cells_next_to_contaminated_free_space_not_obstacles():
    free = grid("....#", "....#")
    cleared = grid("..###", "..###") & free
    assert cells(frontier_mask(cleared, free)) == {(0, 1), (1, 1)}
    cleared_all = free.copy()
    assert not frontier_mask(cleared_all, free).any()  # next to obstacles only: no frontier


def reference_frontier(cleared: np.ndarray, free: np.ndarray) -> np.ndarray:
    rows, cols = free.shape
    out = np.zeros_like(cleared)
    for r, c in np.argwhere(cleared):
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            q, k = r + dr, c + dc
            if 0 <= q < rows and 0 <= k < cols and free[q, k] and not cleared[q, k]:
                out[r, c] = True
    return out


def reference_unbounded(contaminated: np.ndarray, passable: np.ndarray) -> np.ndarray:
    """Flood fill from every contaminated cell into 4-adjacent passable cells, repeatedly."""
    rows, cols = passable.shape
    out = contaminated.copy()
    todo = [tuple(x) for x in np.argwhere(contaminated)]
    while todo:
        r, c = todo.pop()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            q, k = r + dr, c + dc
            if 0 <= q < rows and 0 <= k < cols and passable[q, k] and not out[q, k]:
                out[q, k] = True
                todo.append((q, k))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_frontier_and_unbounded_spread_match_references_in_every_direction(seed):
    rng = np.random.default_rng(100 + seed)
    free = rng.random((12, 13)) > 0.25
    cleared = free & (rng.random(free.shape) > 0.4)
    assert np.array_equal(frontier_mask(cleared, free), reference_frontier(cleared, free))
    # contamination may also sit outside the passable cells (next to them): it reaches the regions it touches
    passable = rng.random((12, 13)) > 0.35
    contaminated = rng.random((12, 13)) < 0.04
    assert np.array_equal(spread_unbounded(contaminated, passable), reference_unbounded(contaminated, passable))
    for steps in (1, 2, 5):
        assert np.array_equal(spread_bounded(contaminated & passable, passable, steps),
                              reference_bounded_spread(contaminated & passable, passable, steps))


def test_contamination_next_to_one_region_from_each_side_floods_it():
    passable = np.ones((5, 5), dtype=bool)  # a single region
    for r, c in ((0, 2), (4, 2), (2, 0), (2, 4)):
        start = np.zeros((5, 5), dtype=bool)
        start[r, c] = True
        holes = passable.copy()
        holes[r, c] = False  # the source is not passable itself, only next to the region
        assert spread_unbounded(start, holes).sum() == 25
        assert cells(spread_bounded(start, passable, 1)) == {(r, c)} | {
            (r + dr, c + dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)) if 0 <= r + dr < 5 and 0 <= c + dc < 5}


def test_bounded_spread_from_blocks_and_on_a_large_grid_matches_the_reference():
    passable = np.ones((20, 20), dtype=bool)
    passable[5:15, 9] = False
    start = np.zeros_like(passable)
    start[2:8, 2:8] = True  # a block: its edge cells meet clean cells on one side only
    start[12:18, 12:16] = True
    for steps in (1, 2, 3, 6):
        assert np.array_equal(spread_bounded(start, passable, steps), reference_bounded_spread(start, passable, steps))
    rng = np.random.default_rng(7)
    big = rng.random((300, 300)) > 0.1
    seeds = big & (rng.random(big.shape) < 0.06)  # a front of thousands of cells (past any preallocated buffer)
    assert np.array_equal(spread_bounded(seeds, big, 2), reference_bounded_spread(seeds, big, 2))


def test_frontier_points_one_per_tile_uncovered_first():
    frontier = np.zeros((7, 10), dtype=bool)
    uncovered = np.zeros_like(frontier)
    assert [a.dtype for a in frontier_points(frontier, uncovered, 3)] == [np.int64, np.bool_]
    assert frontier_points(frontier, uncovered, 3)[0].shape == (0, 2)
    frontier[4, 4] = True  # a single frontier cell is a point
    pts, unc = frontier_points(frontier, uncovered, 3)
    assert pts.tolist() == [[4, 4]] and unc.tolist() == [False]
    # 3 x 3 tiles on 10 columns (4 tiles a row): (0, 9) is tile 3, (3, 0) tile 4; (3, 1) and (4, 2)
    # share tile 4, whose uncovered cell (4, 2) is its point; (4, 4) is tile 5
    for rc in ((0, 9), (3, 0), (3, 1), (4, 2)):
        frontier[rc] = True
    uncovered[4, 2] = True
    pts, unc = frontier_points(frontier, uncovered, 3)
    assert pts.tolist() == [[0, 9], [4, 2], [4, 4]] and unc.tolist() == [False, True, False]
    frontier[6, 9] = True  # tile (2, 3) = 11
    assert frontier_points(frontier, uncovered, 3)[0].tolist() == [[0, 9], [4, 2], [4, 4], [6, 9]]


# ----------------------------------------------------------------------------- coordinates

def test_cell_to_world_and_back_off_centre_and_at_boundaries():
    """Cell (r, c) is centred at x = ox + c * s, y = oy + r * s and spans half a cell either way."""
    m = OccupancyMap.from_free(np.ones((4, 6), dtype=bool), cell_size=0.5, origin=(10.0, -5.0))
    assert np.allclose(m.cell_to_world((2, 3)), [11.5, -4.0])
    assert np.allclose(m.cell_to_world(np.array([[0, 0], [3, 5]])), [[10.0, -5.0], [12.5, -3.5]])
    rng = np.random.default_rng(0)
    rc = np.stack([rng.integers(0, 4, 200), rng.integers(0, 6, 200)], axis=1)
    off = rng.uniform(-0.2499, 0.2499, size=(200, 2))  # strictly inside the cell
    assert np.array_equal(m.world_to_cell(m.cell_to_world(rc) + off), rc)
    # a boundary belongs to the cell above it (floor(x + 1/2)): x = 11.25 is between columns 2 and 3
    assert m.world_to_cell((11.25, -4.0)).tolist() == [2, 3]
    assert m.world_to_cell((11.2499, -4.2501)).tolist() == [1, 2]
    # outside the map: still an integer cell (negative, or past the last), and not in bounds
    out = m.world_to_cell(np.array([[9.7, -5.3], [13.3, -1.7]]))
    assert out.tolist() == [[-1, -1], [7, 7]] and not m.in_bounds(out).any()
    assert m.is_free_world(np.array([[10.0, -5.0], [9.7, -5.0]])).tolist() == [True, False]
    assert m.size_m == (3.0, 2.0) and m.start_xy is None


def test_world_to_cell_is_used_for_arrival_points_in_step_to():
    """An arrival point 0.4 m off a cell centre senses from that cell: on the POCKET grid, stopping at
    x = 3.4 (cell (1,3)) sees the pocket, stopping at 3.6 (cell (1,4)) does not."""
    for x, pocket_seen in ((3.4, True), (3.6, False)):
        w = tiny_world(POCKET, sense_spacing=100.0)
        w.reset(start_nodes=[node(w, (1, 6))])
        w.step_to(np.array([[x, 1.0]]))
        assert bool(w.cleared[0, 3]) == pocket_seen
        assert np.allclose(w.agent_xy, [[x, 1.0]])


def test_occupancy_map_refuses_bad_input_with_one_sentence_and_accepts_its_edges():
    from viper_sim.errors import MapError

    with pytest.raises(MapError, match=r"^m: cells must be a 2D array, got shape \(3,\)\.$"):
        OccupancyMap(np.zeros(3, dtype=np.uint8), name="m")
    bool_message = r"^m: cells must be uint8 .* got a bool array; use OccupancyMap\.from_free\(\)\.$"
    with pytest.raises(MapError, match=bool_message):
        OccupancyMap(np.zeros((2, 2), dtype=bool), name="m")
    with pytest.raises(MapError, match=r"^m: cells must hold only 0 \(free\) and 1 \(occupied\)\.$"):
        OccupancyMap(np.full((2, 2), 2, dtype=np.uint8), name="m")
    with pytest.raises(MapError, match=r"^m: cell_size must be positive, got 0\.0\.$"):
        OccupancyMap(np.zeros((2, 2), dtype=np.uint8), cell_size=0.0, name="m")
    cells = np.zeros((3, 4), dtype=np.int64)
    cells[1, 2] = 1
    for start in ((-1, 0), (0, -1), (3, 0), (0, 4)):
        with pytest.raises(MapError, match=rf"^m: start cell \({start[0]}, {start[1]}\) lies outside the 3 x 4 map\.$"):
            OccupancyMap(cells, start=start, name="m")
    with pytest.raises(MapError, match=r"^m: start cell \(1, 2\) is inside an obstacle\.$"):
        OccupancyMap(cells, start=(1, 2), name="m")
    for start in ((0, 0), (2, 3), (0, 3), (2, 0)):
        m = OccupancyMap(cells, start=np.array(start), name="m")
        assert m.start == start and all(type(x) is int for x in m.start)
    assert m.cells.dtype == np.uint8 and m.cells.flags["C_CONTIGUOUS"] and m.cells[1, 2] == 1
    assert OccupancyMap.from_free(np.array([[1, 0]])).cells.tolist() == [[0, 1]]
    assert OccupancyMap.from_free(np.array([[1, 0]])).cells.dtype == np.uint8


def test_in_bounds_and_is_free_world_at_every_edge():
    cells = np.zeros((3, 4), dtype=np.uint8)
    cells[0, 3] = cells[2, 0] = 1
    m = OccupancyMap(cells, cell_size=1.0, origin=(0.0, 0.0), name="m")
    rc = np.array([[-1, 0], [0, -1], [3, 0], [0, 4], [2, 3], [0, 0], [3, 4], [-1, -1]])
    assert m.in_bounds(rc).tolist() == [False, False, False, False, True, True, False, False]
    xy = np.array([[3.0, 2.0], [0.0, 2.0], [3.0, 0.0], [0.0, 0.0], [1.0, 1.0], [4.0, 0.0], [0.0, 3.0],
                   [-1.0, 0.0], [0.0, -1.0], [3.4, 2.4]])
    free = m.is_free_world(xy)
    assert free.dtype == bool
    assert free.tolist() == [True, False, False, True, True, False, False, False, False, True]
    m = OccupancyMap(cells, cell_size=1.0, origin=(2.0, 3.0), start=(1, 1), name="m", sensor_range=7.5)
    dup = m.copy()
    assert np.array_equal(dup.cells, m.cells)
    assert (dup.cell_size, dup.origin, dup.start, dup.name, dup.sensor_range) == (1.0, (2.0, 3.0), (1, 1), "m", 7.5)
    dup.cells[0, 0] = 1
    assert m.cells[0, 0] == 0


# ----------------------------------------------------------------------------- the world's contract

def test_episode_limits_and_the_success_bonus():
    # max_steps: the second step ends a two-step episode, truncated
    w = tiny_world(CORRIDOR, max_steps=2, sense_spacing=2.0)
    w.reset(start_nodes=[node(w, (0, 4))])
    assert not fly(w, (0, 5)).done
    res = fly(w, (0, 6))
    assert res.done and not res.success and res.info["truncated"] and w.metrics["steps"] == 2
    # max_length: 2 m + 2 m passes 3 m
    w = tiny_world(CORRIDOR, max_length=3.0, sense_spacing=2.0)
    w.reset(start_nodes=[node(w, (0, 4))])
    assert not fly(w, (0, 6)).done
    assert fly(w, (0, 8)).done and w.metrics["trajectory_length"] == pytest.approx(4.0)
    # success: the last contaminated cells are cleared by this step, with the bonus and no truncation
    w = tiny_world(grid("....."), sensor_range=2.0)
    w.reset(start_nodes=[node(w, (0, 1))])
    assert cells(w.cleared) == row_cells(0, 1, 2, 3)
    res = fly(w, (0, 2))
    assert res.done and res.success and not res.info["truncated"] and w.metrics["success"]
    assert res.reward == pytest.approx(1e-3 * 1 - 1.0 / 30.0 + 30.0)


def test_bad_calls_are_refused_with_one_sentence():
    from viper_sim.errors import ViperError

    with pytest.raises(ViperError, match="no free cell"):
        tiny_world(np.zeros((2, 2), dtype=bool))
    w = tiny_world(CORRIDOR, n_agents=2)
    with pytest.raises(ViperError, match="call reset"):
        w.step([STAY, STAY])
    with pytest.raises(ViperError, match="call reset"):
        w.observe()
    with pytest.raises(ViperError, match="expected 2 node ids, got 1"):
        w.reset(start_nodes=[node(w, (0, 1))])
    with pytest.raises(ViperError, match="must be distinct"):
        w.reset(start_nodes=[node(w, (0, 1))] * 2)
    with pytest.raises(ViperError, match=r"\[999\] are not nodes"):
        w.reset(start_nodes=[node(w, (0, 1)), 999])
    w.reset(start_nodes=[node(w, (0, 1)), node(w, (0, 5))])
    with pytest.raises(ViperError, match="expected 2 integer slots"):
        w.step([STAY])
    with pytest.raises(ViperError, match="expected 2 integer slots"):
        w.step([1.5, 2.5])
    with pytest.raises(ViperError, match=r"agent 1 chose slot 25"):
        w.step([STAY, 25])
    with pytest.raises(ViperError, match="finite"):
        w.step_to(np.array([[np.nan, 0.0], [1.0, 0.0]]))
    with pytest.raises(ViperError, match="finite"):
        w.step_to(np.zeros((3, 2)))
    with pytest.raises(ViperError, match="expected 2 node ids of this map"):
        w.preview([node(w, (0, 1))])
    with pytest.raises(ViperError, match="shape"):
        w.belief_footprints([[0, 0]], transparent=np.ones((2, 2), dtype=bool))
    with pytest.raises(ViperError, match="outside"):
        w.belief_footprints([[0, 11]])
    w2 = tiny_world(CORRIDOR, max_steps=1)
    w2.reset(start_nodes=[node(w2, (0, 1))])
    w2.step([STAY])
    with pytest.raises(ViperError, match="episode is over"):
        w2.step([STAY])


def test_start_nodes_are_drawn_near_the_marker_from_the_seed():
    free = np.ones((9, 9), dtype=bool)
    free[:, 4] = False  # two rooms; the marker is in the east one
    m = OccupancyMap.from_free(free, cell_size=1.0, start=(4, 7), name="rooms")
    w = World(m, WorldConfig(n_agents=3, sensor_range=1.0, node_spacing=1.0), seed=5)
    a = w.reset(seed=11) and w.agent_nodes.tolist()
    b = w.reset(seed=11) and w.agent_nodes.tolist()
    assert a == b and len(set(a)) == 3 and a == sorted(a)
    rc = w.layout.cell_rc[a]
    assert (rc[:, 1] > 4).all()  # the marker's room
    # among the 2n = 6 nodes nearest the marker (all within 1 m of it, the farthest of the six sqrt 2)
    assert (np.linalg.norm(rc - np.array([4, 7]), axis=1) <= np.sqrt(2) + 1e-9).all()
    draws = {tuple(w.reset(seed=s) and w.agent_nodes.tolist()) for s in range(12)}
    assert len(draws) > 1
    # no marker: the largest free component; too few nodes for the team: refused
    free2 = np.zeros((5, 9), dtype=bool)
    free2[:, :2] = True
    free2[:, 3:] = True  # the east part is larger
    w = World(OccupancyMap.from_free(free2, cell_size=1.0), WorldConfig(n_agents=2, sensor_range=1.0,
                                                                         node_spacing=1.0), seed=0)
    for s in range(5):
        w.reset(seed=s)
        assert (w.layout.cell_rc[w.agent_nodes][:, 1] >= 3).all()
    from viper_sim.errors import ViperError

    tiny = World(OccupancyMap.from_free(grid(".#."), cell_size=1.0), WorldConfig(n_agents=2, node_spacing=1.0))
    with pytest.raises(ViperError, match="holds 1 nodes, fewer than the 2 agents"):
        tiny.reset(seed=0)


def test_privileged_observations_use_the_whole_ground_truth():
    w = tiny_world(POCKET, utility_range=16.0)
    obs = w.reset(start_nodes=[node(w, (1, 2))])
    priv = w.observe_privileged()
    assert len(priv[0].node_ids) == int(POCKET.sum()) > len(obs[0].node_ids)
    col = {int(n): tuple(w.layout.cell_rc[n]) for n in priv[0].node_ids}
    util = {col[int(n)]: round(float(f) * 30) for n, f in zip(priv[0].node_ids, priv[0].features[:, 2])}
    # the frontier cells (1,1) and (1,3) are seen through the true free space from every cleared node
    assert util[(1, 2)] == 2 and util[(1, 5)] == -1
    assert w.observe_privileged() is priv  # built once per step


def test_failures_trigger_on_cleared_and_explored_rates():
    from viper_sim.pursuit import AgentFailure

    for failure in (AgentFailure(1, at_cleared=0.5), AgentFailure(1, at_explored=0.5)):
        w = tiny_world(CORRIDOR, n_agents=2, sense_spacing=2.0, failures=(failure,))
        w.reset(start_nodes=[node(w, (0, 1)), node(w, (0, 9))])  # 6 of 11 cells seen: rates 0.545
        fly(w, (0, 2), (0, 8))
        assert w.failed_agents.tolist() == [False, True] and w.agent_nodes[1] == node(w, (0, 9))
    w = tiny_world(CORRIDOR, n_agents=2, sense_spacing=2.0, failures=(AgentFailure(1, at_cleared=0.6),))
    w.reset(start_nodes=[node(w, (0, 1)), node(w, (0, 9))])
    fly(w, (0, 2), (0, 8))
    assert w.failed_agents.tolist() == [False, False]


def test_the_footprint_cache_changes_nothing_and_set_map_starts_over():
    from viper_sim.maps.dungeon import generate_dungeon

    occ = generate_dungeon(3, tiles=8)
    runs = []
    for cache in (0, 2, 4096):
        w = World(occ, WorldConfig(n_agents=2, footprint_cache=cache), seed=1)
        obs = w.reset(seed=1)
        for k in range(4):
            obs = w.step([int(np.flatnonzero(o.action_mask)[k % int(o.action_mask.sum())]) for o in obs]).observations
        runs.append((w.cleared.copy(), w.belief.copy(), w.agent_nodes.tolist()))
    for other in runs[1:]:
        assert np.array_equal(other[0], runs[0][0]) and np.array_equal(other[1], runs[0][1]) and other[2] == runs[0][2]
    w = tiny_world(CORRIDOR)
    w.reset(start_nodes=[node(w, (0, 1))])
    w.set_map(OccupancyMap.from_free(POCKET, cell_size=1.0, name="pocket"))
    from viper_sim.errors import ViperError

    with pytest.raises(ViperError, match="call reset"):
        w.step([STAY])
    w.reset(start_nodes=[node(w, (1, 3))])
    assert w.free_cells == 10 and w.map.name == "pocket" and (0, 3) in cells(w.cleared)


def test_fork_is_an_independent_copy_and_a_fork_on_another_map_plays_it_as_known():
    from viper_sim.errors import ViperError

    w = tiny_world(CORRIDOR, n_agents=2, sense_spacing=2.0)
    with pytest.raises(ViperError, match="call reset"):
        w.fork()
    w.reset(start_nodes=[node(w, (0, 4)), node(w, (0, 8))])
    before = (w.cleared.copy(), w.belief.copy(), w.agent_nodes.copy(), dict(w.metrics), w.graph.node_ids.copy())
    twin = w.fork()
    twin.step_to(np.array([[6.0, 0.0], [10.0, 0.0]]))
    assert twin.step_count == 1 and w.step_count == 0
    assert np.array_equal(w.cleared, before[0]) and np.array_equal(w.belief, before[1])
    assert w.agent_nodes.tolist() == before[2].tolist() and w.metrics["steps"] == before[3]["steps"]
    assert np.array_equal(w.graph.node_ids, before[4]) and len(twin.graph.node_ids) > len(before[4])
    # the same step on the original gives what the fork got
    w.step_to(np.array([[6.0, 0.0], [10.0, 0.0]]))
    assert np.array_equal(w.cleared, twin.cleared)
    # on another map of the same shape: known there, no failures; it must keep the cleared cells free
    w.reset(start_nodes=[node(w, (0, 4)), node(w, (0, 8))])
    blocked = CORRIDOR.copy()
    blocked[0, 4] = False
    with pytest.raises(ViperError, match="blocks cells this world has cleared"):
        w.fork(OccupancyMap.from_free(blocked, cell_size=1.0, name="blocked"))
    with pytest.raises(ViperError, match="must have this world's shape"):
        w.fork(OccupancyMap.from_free(np.ones((2, 11), dtype=bool), cell_size=1.0, name="other"))
    other = CORRIDOR.copy()
    other[0, 0] = False
    twin = w.fork(OccupancyMap.from_free(other, cell_size=1.0, name="other"))
    assert twin.config.known_map and (twin.belief == BELIEF_FREE).sum() == 10
    assert np.array_equal(twin.cleared, w.cleared) and twin.agent_nodes.tolist() == w.agent_nodes.tolist()


def test_apply_failures_marks_triggered_and_flagged_agents():
    from viper_sim.pursuit import AgentFailure

    w = tiny_world(CORRIDOR, n_agents=3, failures=(AgentFailure(2, at_step=0),))
    w.reset(start_nodes=[node(w, (0, 1)), node(w, (0, 5)), node(w, (0, 9))])
    assert w.apply_failures().tolist() == [False, False, True]
    assert w.apply_failures(also=np.array([True, False, False])).tolist() == [True, False, True]
    fly(w, (0, 2), (0, 6), (0, 10))
    assert w.agent_nodes[0] == node(w, (0, 1)) and w.agent_nodes[1] == node(w, (0, 6))


def test_utility_edge_cases_a_single_node_lattice_column_zero_and_the_strict_range():
    from viper_sim.pursuit.observation import node_utilities

    # one node (1 x 5 map, 5 m lattice: the node sits at col 2); it sees the frontier cells 1 and 3
    w = tiny_world(grid("....."), node_spacing=5.0)
    ob = w.reset(start_nodes=[int(np.flatnonzero(w.layout.valid)[0])])[0]
    assert ob.n_nodes == 1 and round(float(ob.features[0, 2]) * 30) == 2
    # a node in lattice column 0 counts its points; a point exactly at the utility range does not
    w = tiny_world(CORRIDOR, sensor_range=2.0, utility_range=2.0)
    ob = w.reset(start_nodes=[node(w, (0, 0))])[0]
    assert cells(w.frontier) == row_cells(2)
    util = {int(w.layout.cell_rc[n][1]): round(float(f) * 30) for n, f in zip(ob.node_ids, ob.features[:, 2])}
    assert util == {0: 0, 1: 1, 2: 1}  # node 0 is 2 m from the point: not closer than 2 m
    w2 = tiny_world(CORRIDOR, sensor_range=2.0, utility_range=2.5)
    ob2 = w2.reset(start_nodes=[node(w2, (0, 0))])[0]
    assert round(float(ob2.features[0, 2]) * 30) == 1
    # the helper builds its own line table when none is given, with the same result
    pts, unc = frontier_points(w2.frontier, w2.uncovered_frontier, 1)
    u, uu = node_utilities(w2.layout, w2.graph, pts, unc, (w2.belief == BELIEF_FREE).ravel(), 2.5)
    assert u.tolist() == [1.0, 1.0, 1.0] and uu.tolist() == [0.0, 0.0, 0.0]


def test_action_masks_are_bool_and_include_a_neighbour_at_index_zero():
    from viper_sim.pursuit import AgentFailure

    w = tiny_world(np.ones((5, 5), dtype=bool), n_agents=2, sensor_range=10.0,
                   failures=(AgentFailure(1, at_step=0),))
    w.reset(start_nodes=[node(w, (1, 1)), node(w, (3, 3))])
    obs = w.step([STAY, STAY]).observations
    ob = obs[0]
    assert ob.action_mask.dtype == bool and obs[1].action_mask.dtype == bool
    assert ob.action_mask.tolist() == (ob.neighbors[ob.current] >= 0).tolist()
    assert 0 in ob.neighbors[ob.current][ob.action_mask].tolist()  # node (0, 0), index 0, is a neighbour
