"""Footprints on the team's belief (planners/belief_sight.py): what each kind lets through, by hand,
and the footprint memory, which must give what a fresh computation gives after any belief change.

Belief values: 0 unknown, 1 known free, 2 known occupied (pursuit's UNKNOWN, BELIEF_FREE,
BELIEF_OCCUPIED). 'certain': only known free cells let sight through; 'optimistic': only known
occupied cells block. Either way the first opaque cell on a line is seen (test_rules_by_hand.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.planners import BeliefView
from viper_sim.planners.belief_sight import KINDS, BeliefSight, sight_for
from viper_sim.pursuit import BELIEF_FREE, BELIEF_OCCUPIED, UNKNOWN, World, WorldConfig

F, OCC, U = BELIEF_FREE, BELIEF_OCCUPIED, UNKNOWN


def sight(belief, radius) -> BeliefSight:
    return BeliefSight().update(np.asarray(belief, np.uint8), radius, F, OCC)


def cols(fp, width) -> list[int]:
    return sorted(int(i) % width for i in fp)


def test_certain_stops_at_unknown_and_optimistic_only_at_known_obstacles():
    """One row F F U F O F (O: known occupied), range 5 cells, from column 0: certain sight sees 0, 1 and the unknown 2
    (the first opaque cell), nothing beyond; optimistic sight passes the unknown and stops at the
    obstacle at 4, seen, so 0..4. From column 5 both see 5 and the obstacle 4 only."""
    s = sight([[F, F, U, F, OCC, F]], 5.0)
    assert KINDS == ("certain", "optimistic")
    assert cols(s.certain([(0, 0)])[0], 6) == [0, 1, 2]
    assert cols(s.optimistic([(0, 0)])[0], 6) == [0, 1, 2, 3, 4]
    assert cols(s.footprints("certain", [(0, 0)])[0], 6) == [0, 1, 2]
    assert cols(s.certain([(0, 5)])[0], 6) == cols(s.optimistic([(0, 5)])[0], 6) == [4, 5]


def test_range_cuts_sight_and_requests_keep_their_order():
    s = sight([[F] * 9], 2.0)
    fps = s.optimistic([(0, 4), (0, 0), (0, 4), (0, 8)])
    assert [cols(fp, 9) for fp in fps] == [[2, 3, 4, 5, 6], [0, 1, 2], [2, 3, 4, 5, 6], [6, 7, 8]]
    assert all(not fp.flags.writeable for fp in fps)  # remembered arrays cannot be changed by a caller
    assert cols(s.optimistic(np.array([[0, 4]]))[0], 9) == [2, 3, 4, 5, 6]  # the memory gives the same


def test_sight_for_uses_the_sensor_range_in_cells_and_reuses_the_given_memory():
    """Cells of 0.5 m, sensor 1 m: a radius of 2 cells. In an open known 9 x 9 room the footprint from
    the centre is the disc of radius 2 cells (13 cells)."""
    free = np.ones((9, 9), bool)
    w = World(OccupancyMap.from_free(free, cell_size=0.5, name="open", sensor_range=1.0),
              WorldConfig(n_agents=1, known_map=True, node_spacing=0.5, sense_spacing=0.5), seed=0)
    w.reset(seed=0)
    view = BeliefView(w)
    s = sight_for(view)
    fp = s.certain([(4, 4)])[0]
    disc = {(r, c) for r in range(9) for c in range(9) if (r - 4) ** 2 + (c - 4) ** 2 <= 4}
    assert {divmod(int(i), 9) for i in fp} == disc
    assert sight_for(view, s) is s


def test_memory_keeps_far_footprints_and_recomputes_near_ones():
    """The docstring's promise: footprints depend on the belief within R + 2 cells of their origin, so
    a change farther away keeps a remembered footprint (the same array), a change next to it gives the
    fresh one."""
    b = np.full((12, 30), F, np.uint8)
    s = sight(b, 2.0)
    far, near = s.optimistic([(5, 2)])[0], s.optimistic([(5, 20)])[0]
    assert s.update(b, 2.0, F, OCC).optimistic([(5, 2)])[0] is far  # nothing changed: nothing recomputed
    b2 = b.copy()
    b2[5, 21] = OCC  # next to (5, 20), 19 columns from (5, 2)
    s.update(b2, 2.0, F, OCC)
    assert s.optimistic([(5, 2)])[0] is far
    got = s.optimistic([(5, 20)])[0]
    assert got is not near
    np.testing.assert_array_equal(np.sort(got), np.sort(sight(b2, 2.0).optimistic([(5, 20)])[0]))
    assert 5 * 30 + 22 in near and 5 * 30 + 22 not in got  # the new obstacle hides the cell behind it


def test_a_new_map_shape_starts_the_memory_over():
    b = np.full((7, 7), F, np.uint8)
    s = sight(b, 2.0)
    assert len(s.certain([(3, 3)])[0]) == 13  # the radius-2 disc
    s.update(np.full((7, 9), F, np.uint8), 2.0, F, OCC)
    fp = s.certain([(3, 3)])[0]
    assert {divmod(int(i), 9) for i in fp} == {(r, c) for r in range(7) for c in range(9)
                                               if (r - 3) ** 2 + (c - 3) ** 2 <= 4}  # flat indices of a 9-wide map


def test_a_new_range_on_another_belief_starts_the_memory_over():
    b = np.full((7, 7), F, np.uint8)
    s = sight(b, 1.0)
    assert len(s.certain([(3, 3)])[0]) == 5
    b2 = b.copy()
    b2[0, 0] = OCC
    s.update(b2, 2.0, F, OCC)
    assert len(s.certain([(3, 3)])[0]) == 13  # radius 2, not the remembered radius-1 disc


def test_a_new_range_on_the_same_belief_starts_the_memory_over():
    b = np.full((7, 7), F, np.uint8)
    s = sight(b, 1.0)
    assert len(s.certain([(3, 3)])[0]) == 5
    s.update(b, 2.0, F, OCC)
    assert len(s.certain([(3, 3)])[0]) == 13


def _compare(kept: BeliefSight, belief, radius, cells):
    fresh = sight(belief, radius)
    for kind in KINDS:
        for rc, a, b in zip(cells.tolist(), kept.footprints(kind, cells), fresh.footprints(kind, cells)):
            assert np.array_equal(np.sort(a), np.sort(b)), f"{kind} footprint from {rc} is stale"


# 6 cells: a change invalidates footprints up to a radius plus two cells away, on both sides (a window of twice
# that); with only radius-sized windows the small radii still pass, 6 does not (a hand-planted bug, sixth session)
@pytest.mark.parametrize("radius", [1.5, 2.0, 3.0, 6.0])
def test_memory_equals_fresh_footprints_as_a_belief_is_discovered(radius):
    """A belief discovered the way the world discovers it: unknown cells become known free or known
    occupied, a few blobs at a time, on a map with walls and pillars. After every change the remembered
    footprints of every cell equal fresh ones, in both kinds."""
    rng = np.random.default_rng(int(radius * 10))
    rows, cols_ = 14, 22
    truth = np.full((rows, cols_), F, np.uint8)
    truth[6, 3:18] = OCC
    truth[2:12:3, 19] = OCC
    truth[rng.random((rows, cols_)) < 0.12] = OCC
    belief = np.full((rows, cols_), U, np.uint8)
    cells = np.argwhere(np.ones((rows, cols_), bool))
    kept = sight(belief, radius)
    for step in range(10):
        r, c = rng.integers(rows), rng.integers(cols_)
        blob = (slice(max(r - 2, 0), r + 3), slice(max(c - 3, 0), c + 4))
        belief[blob] = truth[blob]
        kept.certain(cells), kept.optimistic(cells)  # fill the memory before the next change
        kept.update(belief, radius, F, OCC)
        _compare(kept, belief, radius, cells)


def _staircase(height: int = 10):
    """Obstacles alternating between columns 1 and 3 up a strip of ``height`` rows, one at
    (height - 1, 2), and (height - 1, 3) unknown: every 2 x 2 block up column 2 is a diagonal gap in
    turn, so sealing closes column 2 from row height - 2 down to row 0, one cell after the other
    (optimistic sight: unknown lets sight through). When (height - 1, 3) turns out occupied, the top
    gap is gone and with it every seal."""
    b = np.full((height, 5), F, np.uint8)
    b[height - 1, 2] = OCC
    b[height - 1, 3] = U
    for r in range(height - 1):
        b[r, 1 if (height - 1 - r) % 2 == 0 else 3] = OCC
    after = b.copy()
    after[height - 1, 3] = OCC
    return b, after


def test_memory_sees_a_short_chain_unsealed_within_its_reach():
    """Five rows, radius 2 cells: (4, 3) found occupied unseals (3, 2), (2, 2), (1, 2), (0, 2). From
    (0, 2) optimistic sight then reaches (2, 2) (by hand: straight up an open column). Every cell of
    the strip is within R + 2 = 4 cells of the change, so the memory must give the fresh footprints."""
    before, after = _staircase(5)
    assert 2 * 5 + 2 not in sight(before, 2.0).optimistic([(0, 2)])[0]
    assert 2 * 5 + 2 in sight(after, 2.0).optimistic([(0, 2)])[0]
    cells = np.argwhere(np.ones(before.shape, bool))
    kept = sight(before, 2.0)
    kept.optimistic(cells), kept.certain(cells)
    kept.update(after, 2.0, F, OCC)
    _compare(kept, after, 2.0, cells)


def test_memory_equals_fresh_footprints_after_a_change_that_unseals_a_chain():
    """Ten rows: (9, 3) found occupied unseals all of column 2, and from (0, 2), 9 rows from the change,
    optimistic sight reaches (2, 2) through the now open column; the memory must not keep the footprint
    that stopped at (1, 2) (before 3d39e2a it did: it forgot only footprints within R + 2 of the change)."""
    before, after = _staircase(10)
    cells = np.argwhere(np.ones(before.shape, bool))
    assert 2 * 5 + 2 in sight(after, 2.0).optimistic([(0, 2)])[0]  # (2, 2): the open column, by hand
    assert 2 * 5 + 2 not in sight(before, 2.0).optimistic([(0, 2)])[0]  # sealed before the change
    kept = sight(before, 2.0)
    kept.optimistic(cells)
    kept.update(after, 2.0, F, OCC)
    _compare(kept, after, 2.0, cells)


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def test_sight_for_a_planning_copy_of_the_belief_uses_that_copy():
    """The same open known 9 x 9 room (radius 2 cells): a planning copy with column 5 proven a wall hides
    (4, 6) from (4, 4), which the view's own belief shows; the memory then follows whichever it is given."""
    free = np.ones((9, 9), bool)
    w = World(OccupancyMap.from_free(free, cell_size=0.5, name="open", sensor_range=1.0),
              WorldConfig(n_agents=1, known_map=True, node_spacing=0.5, sense_spacing=0.5), seed=0)
    w.reset(seed=0)
    view = BeliefView(w)
    walled = np.asarray(view.belief).copy()
    walled[:, 5] = BELIEF_OCCUPIED
    seen = {divmod(int(i), 9) for i in sight_for(view, belief=walled).certain([(4, 4)])[0]}
    assert (4, 6) not in seen and (4, 3) in seen and (4, 2) in seen
    assert (4, 6) in {divmod(int(i), 9) for i in sight_for(view).certain([(4, 4)])[0]}


def test_a_belief_that_changes_in_every_cell_is_seen_afresh():
    """One row, range 3 cells: all unknown, certain sight from column 0 sees 0 and the unknown 1 (the first
    opaque cell); once every cell is known free it sees 0..3. The memory must not keep the first answer."""
    s = sight([[U] * 6], 3.0)
    assert cols(s.certain([(0, 0)])[0], 6) == [0, 1]
    s.update(np.full((1, 6), F, np.uint8), 3.0, F, OCC)
    assert cols(s.certain([(0, 0)])[0], 6) == [0, 1, 2, 3]


def test_cells_given_as_whole_floats_are_the_same_cells():
    """(4.0, 4.0) is the cell (4, 4): the same footprint as the integer request."""
    s = sight([[F] * 9], 2.0)
    assert cols(s.optimistic(np.array([[0.0, 4.0]]))[0], 9) == [2, 3, 4, 5, 6]
    fresh = sight([[F] * 9], 2.0)
    assert cols(fresh.certain([(0.0, 8.0), (0.0, 0.0)])[1], 9) == [0, 1, 2]
