"""missions/evaders.py on a hand-made world: speeds in cells, where each kind goes, when it is seen.

The world here is a stand-in with what evaders read (``free``, ``cleared``, ``agent_xy``) on a 1 x 8
corridor or a small room of 0.4 m cells, so every answer can be counted by hand.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.maps import OccupancyMap
from viper_sim.missions.evaders import SimulatedEvaders
from viper_sim.missions.spec import SimulatedEvader


def corridor(cols=8):
    return OccupancyMap(np.zeros((1, cols), np.uint8), cell_size=0.4, origin=(0.0, 0.0), name="corridor")


def world(occ, cleared_cols, agents_xy):
    cleared = np.zeros(occ.shape, bool)
    cleared[0, list(cleared_cols)] = True
    return SimpleNamespace(free=occ.cells == 0, cleared=cleared, agent_xy=np.asarray(agents_xy, float))


@pytest.mark.parametrize("speed, cells", [(0.1, 1), (0.4, 1), (0.8, 2), (0.81, 3), (1.0, 3), (8.0, 20)])
def test_a_random_walk_takes_speed_over_cell_size_moves_rounded_up(speed, cells):
    ev = SimulatedEvaders([SimulatedEvader("random_walk", 2, speed)], corridor(), seed=0)
    assert len(ev) == 2 and [e.speed_cells for e in ev.evaders] == [cells, cells]
    assert [e.index for e in ev.evaders] == [0, 1]


def test_worst_case_sits_farthest_from_every_agent_and_is_seen_only_when_nothing_is_left():
    occ = corridor()
    ev = SimulatedEvaders([SimulatedEvader("worst_case", 1)], occ, seed=0)
    w = world(occ, [0, 1], [[0.0, 0.0]])                       # agent at col 0; cols 2..7 contaminated
    ev.place(w)
    assert ev.evaders[0].cell == (0, 7)
    assert ev.positions_xy() == [(pytest.approx(2.8), pytest.approx(0.0))]
    w = world(occ, [5, 6, 7], [[2.4, 0.0]])                   # agent moved to col 6: cols 0-4 contaminated
    assert ev.update(w, step=1) == []                          # it fled during the step: not seen
    assert ev.evaders[0].cell == (0, 0)                        # farthest from col 6
    w = world(occ, [0, 1, 2, 3, 4, 5, 6], [[0.0, 0.0], [2.8, 0.0]])   # col 7 still contaminated
    assert ev.update(w, step=2) == [] and ev.evaders[0].cell == (0, 7)
    w = world(occ, range(8), [[0.4, 0.0], [2.0, 0.0]])         # everything cleared: seen, at the cell it held
    (d,) = ev.update(w, step=3)
    assert d == {"evader": 0, "kind": "worst_case", "step": 3, "x": pytest.approx(2.8), "y": 0.0, "cell": [0, 7],
                 "nearest_agent": 1}
    assert ev.positions_xy() == [None] and ev.detections == [d]
    assert ev.update(w, step=4) == []                          # seen once only


def test_a_random_walk_moves_through_contaminated_cells_only_and_is_seen_where_it_stands():
    occ = OccupancyMap(np.zeros((5, 5), np.uint8), cell_size=0.4, name="room")
    for seed in range(5):
        ev = SimulatedEvaders([SimulatedEvader("random_walk", 1, 0.8)], occ, seed=seed)  # 2 moves a step
        cleared = np.zeros((5, 5), bool)
        cleared[:, :2] = True                                  # columns 0-1 cleared
        w = SimpleNamespace(free=occ.cells == 0, cleared=cleared, agent_xy=np.array([[0.0, 0.0]]))
        ev.place(w)
        for step in range(1, 8):
            before = ev.evaders[0].cell
            assert before[1] >= 2                              # placed / kept in contaminated space
            ev.update(w, step)
            after = ev.evaders[0].cell
            assert abs(after[0] - before[0]) + abs(after[1] - before[1]) <= 2
        # now clear its cell: it is seen there, by the nearest agent
        r, c = ev.evaders[0].cell
        w.cleared[r, c] = True
        w.agent_xy = np.array([[0.0, 0.0], occ.cell_to_world(np.array([r, c])) + 0.1])
        (d,) = ev.update(w, 9)
        assert (d["cell"], d["nearest_agent"], d["step"]) == ([r, c], 1, 9)


def test_a_walker_with_nowhere_to_go_stays_and_same_seed_same_walk():
    occ = corridor()
    ev = SimulatedEvaders([SimulatedEvader("random_walk", 1, 4.0)], occ, seed=3)
    w = world(occ, [0, 1, 2, 4, 5, 6, 7], [[0.0, 0.0]])       # only col 3 contaminated
    ev.place(w)
    assert ev.evaders[0].cell == (0, 3)
    ev.update(w, 1)
    assert ev.evaders[0].cell == (0, 3)
    walks = []
    for _ in range(2):
        ev = SimulatedEvaders([SimulatedEvader("random_walk", 3, 1.2)], corridor(20), seed=11)
        w = world(corridor(20), [], [[0.0, 0.0]])
        ev.place(w)
        cells = []
        for step in range(5):
            ev.update(w, step)
            cells.append([e.cell for e in ev.evaders])
        walks.append(cells)
    assert walks[0] == walks[1]


def test_nothing_contaminated_at_the_start_places_no_evader_and_steering_is_checked():
    occ = corridor()
    ev = SimulatedEvaders([SimulatedEvader("worst_case", 1), SimulatedEvader("random_walk", 1, 1.0)], occ, seed=0)
    ev.place(world(occ, range(8), [[0.0, 0.0]]))
    assert [e.cell for e in ev.evaders] == [None, None] and ev.positions_xy() == [None, None]
    w = world(occ, [0, 1], [[0.0, 0.0]])
    ev.place(w)
    ev.steer(1, (2.0, 0.1), w)                                 # col 5: contaminated
    assert ev.evaders[1].cell == (0, 5)
    with pytest.raises(ConfigError, match=r"evader 1: \[0.4, 0.0\] is not contaminated space"):
        ev.steer(1, (0.4, 0.0), w)                             # col 1: cleared
    with pytest.raises(ConfigError, match="evader 0"):
        ev.steer(0, (9.0, 0.0), w)                             # off the map
    with pytest.raises(ConfigError):
        ev.steer(0, (-0.3, 0.0), w)


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def test_placing_again_with_nothing_contaminated_leaves_every_evader_unplaced():
    occ = corridor()
    ev = SimulatedEvaders([SimulatedEvader("random_walk", 2, 0.4), SimulatedEvader("worst_case", 1)], occ, seed=0)
    ev.place(world(occ, [], [[0.0, 0.0]]))
    assert all(e.cell is not None for e in ev.evaders)
    ev.place(world(occ, range(8), [[0.0, 0.0]]))          # a new start whose first view cleared everything
    assert [e.cell for e in ev.evaders] == [None, None, None]


def test_steering_onto_the_first_and_just_past_the_last_row_and_column():
    occ = corridor()                                        # 1 x 8, cell centres x = 0, 0.4, ..., 2.8; y = 0
    w = world(occ, [3], [[0.0, 0.0]])
    ev = SimulatedEvaders([SimulatedEvader("random_walk", 1, 0.4)], occ, seed=0)
    ev.place(w)
    ev.steer(0, (0.0, 0.0), w)                             # column 0 is contaminated
    assert ev.evaders[0].cell == (0, 0)
    for xy in [(3.2, 0.0), (0.0, 0.4)]:                    # column 8 and row 1: one cell past the map
        with pytest.raises(ConfigError, match="is not contaminated space"):
            ev.steer(0, xy, w)


def test_a_one_move_walk_goes_to_its_only_contaminated_neighbour_on_the_first_row_and_column():
    occ = corridor()
    w = world(occ, range(2, 8), [[2.8, 0.0]])              # only columns 0 and 1 contaminated
    ev = SimulatedEvaders([SimulatedEvader("random_walk", 1, 0.4)], occ, seed=0)
    ev.place(w)
    ev.steer(0, (0.4, 0.0), w)
    ev.update(w, 1)
    assert ev.evaders[0].cell == (0, 0)                     # column 0, its one way on
    room = OccupancyMap(np.zeros((5, 5), np.uint8), cell_size=0.4, name="room")
    cleared = np.ones((5, 5), bool)
    cleared[[0, 1, 4], 2] = False                           # contaminated: (0, 2), (1, 2) and (4, 2)
    w = SimpleNamespace(free=room.cells == 0, cleared=cleared, agent_xy=np.array([[0.0, 0.0]]))
    ev = SimulatedEvaders([SimulatedEvader("random_walk", 1, 0.4)], room, seed=0)
    ev.place(w)
    ev.steer(0, room.cell_to_world(np.array([1, 2])), w)
    ev.update(w, 1)
    assert ev.evaders[0].cell == (0, 2)                     # up to row 0, its one contaminated neighbour
    ev.update(w, 2)
    assert ev.evaders[0].cell == (1, 2)                     # and back: (4, 2) is not a neighbour of row 0
