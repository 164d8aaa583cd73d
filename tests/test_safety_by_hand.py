"""mavlink/safety.py by hand: the boundary of every rule (margin and altitude closed, the map's edge a wall, off the
map by a hair), the order the rules are judged in, the exact sentences, plans of every shape, the drone-size check
(check_fits) with its airframe radii, and the exact segment-to-square distances on hand-made cases.

The map: 8 x 8 cells of 0.5 m, cell (r, c) centred on (0.25 + 0.5 c, 0.25 + 0.5 r), so the map spans [0, 4] m in x
and y and every cell edge is a multiple of 0.5 (exact in binary); one pillar, rows 3-4 of column 4, the square
x in [2.0, 2.5], y in [1.5, 2.5]. No border walls: the map's edge is what bounds the arena.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from viper_sim.errors import ConfigError, PlanRefused
from viper_sim.maps import OccupancyMap
from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.safety import (
    SafetyLimits,
    _segment_box_distance,
    airframe_radius_m,
    as_plan,
    check_fits,
    check_plan,
    wall_name,
)
from viper_sim.sim.airframe import load_airframe
from viper_sim.typed_config import from_dict


def pillar_map() -> OccupancyMap:
    cells = np.zeros((8, 8), np.uint8)
    cells[3:5, 4] = 1
    return OccupancyMap(cells, cell_size=0.5, origin=(0.25, 0.25), name="pillar")


def one(p, margin=0.25, lo=0.5, hi=1.5, scale=1.0, starts=None):
    """check_plan for one agent, one or more waypoints."""
    return check_plan([np.atleast_2d(p)], pillar_map(), ArenaFrame(scale, np.zeros((1, 3))),
                      SafetyLimits(margin_m=margin, alt_min_m=lo, alt_max_m=hi), starts_map_enu=starts)


def refused(p, **kw) -> str:
    with pytest.raises(PlanRefused) as err:
        one(p, **kw)
    return str(err.value)


# --- SafetyLimits -------------------------------------------------------------------------------------------------
def test_limits_defaults_and_bounds():
    d = SafetyLimits()
    assert (d.margin_m, d.alt_min_m, d.alt_max_m) == (0.05, 0.1, 2.0)
    assert SafetyLimits(alt_min_m=1.0, alt_max_m=1.0).alt_min_m == 1.0     # an empty band of one height is fine
    with pytest.raises(ConfigError) as err:
        SafetyLimits(alt_min_m=1.5, alt_max_m=1.25)
    assert str(err.value) == "safety.alt_min_m (1.5) must not exceed safety.alt_max_m (1.25)."
    assert from_dict(SafetyLimits, {"margin_m": 0.0, "alt_max_m": 1000.0}, "safety").margin_m == 0.0
    with pytest.raises(ConfigError, match=r"safety.margin_m must be in \[0, 100\]"):
        from_dict(SafetyLimits, {"margin_m": 100.5}, "safety")
    with pytest.raises(ConfigError, match=r"safety.alt_max_m must be in \[0, 1000\]"):
        from_dict(SafetyLimits, {"alt_max_m": 1000.5}, "safety")


# --- rule 3: the margin, closed, exact, in arena metres ------------------------------------------------------------
def test_a_waypoint_exactly_at_the_margin_passes_and_a_hair_closer_is_refused():
    assert len(one([1.75, 2.0, 1.0])) == 1                     # 0.25 m from the pillar's west face x = 2.0
    msg = refused([1.76, 2.0, 1.0])
    assert msg == ("plan refused: agent 0, waypoint 0 at (1.76, 2.00, 1.00) map m: 0.240 m from a wall, closer "
                   "than the margin 0.25 m.")
    assert one([2.75, 2.0, 1.0])                                # east face x = 2.5
    assert "0.240 m from a wall" in refused([2.74, 2.0, 1.0])
    assert one([2.25, 1.25, 1.0]) and one([2.25, 2.75, 1.0])    # south face y = 1.5, north face y = 2.5
    assert "0.200 m from a wall" in refused([2.25, 1.3, 1.0])
    assert "0.150 m from a wall" in refused([2.25, 2.65, 1.0])


def test_the_maps_edge_is_a_wall():
    assert one([0.25, 1.0, 1.0]) and one([3.75, 3.75, 1.0])
    assert "0.200 m from a wall" in refused([0.2, 1.0, 1.0])     # west edge x = 0
    assert "0.100 m from a wall" in refused([3.9, 1.0, 1.0])     # east edge x = 4
    assert "0.050 m from a wall" in refused([1.0, 0.05, 1.0])    # south edge y = 0
    assert "0.000 m from a wall" in refused([0.0, 1.0, 1.0])     # on the west edge: on the map, no clearance
    assert "outside the arena" in refused([1.0, 4.0, 1.0])       # cells are half-open: y = 4 is off the map
    assert one([0.05, 1.0, 1.0], margin=0.0)                     # no margin: anywhere on a free cell


def test_clearance_to_a_corner_is_euclidean():
    # (1.7, 1.1) is 0.3 m west and 0.4 m south of the pillar's corner (2.0, 1.5): 0.5 m away (not 0.4, not 0.7)
    assert one([1.7, 1.1, 1.0], margin=0.49)
    assert "0.500 m from a wall, closer than the margin 0.51 m" in refused([1.7, 1.1, 1.0], margin=0.51)


def test_margins_are_arena_metres_at_any_scale():
    # at scale 0.5, 0.25 map m from the pillar is 0.125 arena m
    assert one([1.75, 2.0, 1.0], margin=0.125, scale=0.5)
    assert "0.125 m from a wall, closer than the margin 0.13 m" in refused([1.75, 2.0, 1.0], margin=0.13, scale=0.5)
    # at scale 2, 0.25 map m is 0.5 arena m
    assert one([1.75, 2.0, 1.0], margin=0.5, scale=2.0)
    assert "0.500 m from a wall, closer than the margin 0.6 m" in refused([1.75, 2.0, 1.0], margin=0.6, scale=2.0)
    # no frame: the map is the arena
    lim = SafetyLimits(margin_m=0.25, alt_min_m=0.5, alt_max_m=1.5)
    assert check_plan([[[1.75, 2.0, 1.0]]], pillar_map(), None, lim)
    with pytest.raises(PlanRefused, match="0.240 m from a wall"):
        check_plan([[[1.76, 2.0, 1.0]]], pillar_map(), None, lim)


# --- rule 4: altitude, closed band, physical metres -----------------------------------------------------------------
def test_altitude_band_is_closed_and_not_scaled():
    assert one([1.0, 1.0, 0.5]) and one([1.0, 1.0, 1.5])
    assert refused([1.0, 1.0, 0.49]) == ("plan refused: agent 0, waypoint 0 at (1.00, 1.00, 0.49) map m: altitude "
                                         "0.49 m outside [0.5, 1.5] m.")
    assert "altitude 1.51 m outside [0.5, 1.5] m" in refused([1.0, 1.0, 1.51])
    assert "altitude -1.00 m" in refused([1.0, 1.0, -1.0])
    assert one([1.0, 1.0, 1.5], scale=0.1, margin=0.0)          # the height is arena metres at any scale
    assert "altitude 1.60 m" in refused([1.0, 1.0, 1.6], scale=0.1, margin=0.0)


# --- rules 1 and 2, and the order of the rules -----------------------------------------------------------------------
def test_off_the_map_by_a_hair_and_inside_a_wall():
    assert "outside the arena (off the map)" in refused([-0.01, 1.0, 1.0], margin=0.0)
    assert "outside the arena (off the map)" in refused([1.0, 4.01, 1.0], margin=0.0)
    assert "outside the arena (off the map)" in refused([8.0, 8.0, 1.0], margin=0.0)
    assert refused([2.25, 1.75, 1.0]) == ("plan refused: agent 0, waypoint 0 at (2.25, 1.75, 1.00) map m: inside a "
                                          "wall (cell row 3, col 4).")
    assert "inside a wall (cell row 4, col 4)" in refused([2.4, 2.3, 1.0])


def test_rules_are_judged_in_order_first_failure_named():
    # off the map and too high: off the map; in a wall and too high: in the wall; too close and too high: too close
    assert "outside the arena" in refused([-1.0, 1.0, 5.0])
    assert "inside a wall" in refused([2.25, 1.75, 5.0])
    assert "0.100 m from a wall" in refused([1.9, 2.0, 5.0])
    # the first bad waypoint of the first bad agent is named, later ones are not looked at
    msg = refused([[1.0, 1.0, 1.0], [1.0, 1.2, 0.0], [2.25, 1.75, 1.0]])
    assert "waypoint 1 at (1.00, 1.20, 0.00)" in msg and "altitude" in msg
    frame, lim = ArenaFrame(1.0, np.zeros((3, 3))), SafetyLimits(margin_m=0.25, alt_min_m=0.5, alt_max_m=1.5)
    with pytest.raises(PlanRefused, match="agent 1, waypoint 0"):
        check_plan([[[1.0, 1.0, 1.0]], [[1.0, 1.0, 2.0]], [[-1.0, 1.0, 1.0]]], pillar_map(), frame, lim)


# --- rule 5: segments ------------------------------------------------------------------------------------------------
def test_a_segment_exactly_at_the_margin_passes_and_closer_is_refused():
    # along x = 1.75 from y 0.5 to 3.5: 0.25 m from the pillar's west face all along y in [1.5, 2.5]
    assert one([[1.75, 0.5, 1.0], [1.75, 3.5, 1.0]])
    msg = refused([[1.75, 0.5, 1.0], [1.75, 3.5, 1.0]], margin=0.125, scale=0.25)  # 0.25 map m = 0.0625 arena m
    assert msg == ("plan refused: agent 0, waypoint 1 at (1.75, 3.50, 1.00) map m: the straight segment from "
                   "(1.75, 0.50) passes 0.062 m from a wall, closer than the margin 0.125 m.")
    # diagonal past the pillar's south-east corner (2.5, 1.5): the line x - y = 1.7 passes 0.7 / sqrt 2 = 0.495 m
    # from it; its ends (2.2, 0.5) and (3.5, 1.8) are 0.5 m from the map's south and east edges
    diag = [[2.2, 0.5, 1.0], [3.5, 1.8, 1.0]]
    assert one(diag, margin=0.49)
    assert refused(diag, margin=0.5).endswith("waypoint 1 at (3.50, 1.80, 1.00) map m: the straight segment from "
                                              "(2.20, 0.50) passes 0.495 m from a wall, closer than the margin 0.5 m.")


def test_a_segment_is_refused_when_it_passes_closer_than_either_end():
    # both ends 0.7 m from the pillar, the segment straight through it
    assert refused([[1.5, 1.0, 1.0], [3.0, 3.0, 1.0]], margin=0.1).endswith(
        "waypoint 1 at (3.00, 3.00, 1.00) map m: the straight segment from (1.50, 1.00) passes through a wall.")
    # the pillar lies where x + y >= 3.5 (its south-west corner (2.0, 1.5) on x + y = 3.5); the line
    # x + y = 3.5 - 0.1 sqrt 2 passes 0.1 m from that corner, its ends 0.75 m or more from every wall
    c = 3.5 - 0.1 * math.sqrt(2)
    msg = refused([[c - 2.75, 2.75, 1.0], [c - 0.75, 0.75, 1.0]], margin=0.25)
    assert "passes 0.100 m from a wall, closer than the margin 0.25 m" in msg
    assert one([[c - 2.75, 2.75, 1.0], [c - 0.75, 0.75, 1.0]], margin=0.099)
    # the second leg of three is the bad one: it is named by its end waypoint
    msg = refused([[1.0, 1.0, 1.0], [1.0, 3.0, 1.0], [3.0, 2.0, 1.0], [3.5, 3.5, 1.0]], margin=0.1)
    assert "waypoint 2 at (3.00, 2.00, 1.00) map m: the straight segment from (1.00, 3.00) passes through a wall" \
        in msg


def test_the_first_segment_from_the_start_may_leave_a_wall_but_not_run_along_one():
    # start 0.05 m from the pillar, flying straight away: allowed (the segment is no closer than its start)
    assert one([1.0, 2.0, 1.0], starts=[[1.95, 2.0, 0.0]])
    # start 0.1 m west of the pillar's corner row, flying north along its face 0.1 m off: refused, named waypoint 0
    msg = refused([1.9, 3.0, 1.0], starts=[[1.9, 1.0, 0.0]])
    assert msg == ("plan refused: agent 0, waypoint 0 at (1.90, 3.00, 1.00) map m: the straight segment from "
                   "(1.90, 1.00) passes 0.100 m from a wall, closer than the margin 0.25 m.")
    # through the pillar from the start: refused as waypoint 0
    assert "waypoint 0 at (3.00, 2.00, 1.00) map m: the straight segment from (1.00, 2.00) passes through a wall" in \
        refused([3.0, 2.0, 1.0], starts=[[1.0, 2.0, 0.0]])
    # without the start the same single waypoint is fine
    assert one([3.0, 2.0, 1.0])
    # the start's altitude is not judged (a drone on the floor may take off)
    assert one([1.0, 1.0, 1.0], starts=[[1.0, 1.0, 0.0]])


# --- plan shapes ---------------------------------------------------------------------------------------------------
def test_plan_shapes_and_their_sentences():
    out = as_plan(np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 1.0]]), 2)           # (n, 3): one waypoint each
    assert [w.tolist() for w in out] == [[[1.0, 1.0, 1.0]], [[2.0, 2.0, 1.0]]]
    out = as_plan([[1, 1, 1], [[2, 2, 1], [3, 3, 1]]], None)                  # a 1-D waypoint, a (2, 3) list
    assert out[0].shape == (1, 3) and out[1].shape == (2, 3) and out[0].dtype == np.float64
    for bad in ([], (), {"a": 1}, "plan", np.zeros(3)):
        with pytest.raises(PlanRefused) as err:
            as_plan(bad, None)
        assert str(err.value) == ("plan refused: a plan must be a list with one (k, 3) array of map-ENU waypoints "
                                  "per agent.")
    with pytest.raises(PlanRefused) as err:
        as_plan([[[1.0, 1.0, 1.0]]] * 3, 2)
    assert str(err.value) == "plan refused: it has 3 agents, the arena frame has 2 vehicles."
    for bad, shape in (([[1.0, 1.0]], "(1, 2)"), (np.zeros((0, 3)), "(0, 3)"), (np.zeros((1, 2, 3)), "(1, 2, 3)")):
        with pytest.raises(PlanRefused) as err:
            as_plan([[[1.0, 1.0, 1.0]], bad], None)
        assert str(err.value) == (f"plan refused: agent 1's waypoints must be a (k, 3) array with k >= 1, got shape "
                                  f"{shape}.")
    with pytest.raises(PlanRefused) as err:
        as_plan([[[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, math.inf, 1.0], [np.nan, 0, 0]]], 1)
    assert str(err.value) == "plan refused: agent 0, waypoint 2 is not a finite point: [1.0, inf, 1.0]."
    # check_plan returns the plan as arrays, unchanged
    got = one([[1.0, 1.0, 1.0], [1.0, 3.0, 1.25]])
    assert got[0].tolist() == [[1.0, 1.0, 1.0], [1.0, 3.0, 1.25]]


# --- drone size: check_fits -------------------------------------------------------------------------------------------
def test_airframe_radius_is_rotor_axis_plus_propeller():
    # x500: rotors at (+-0.174, +-0.174) m, 0.127 m propellers; crazyflie2: (+-0.0325, +-0.0325), 0.0225 m
    x500 = load_airframe("x500").rotor_xy
    assert np.abs(x500).max() == pytest.approx(0.174)
    assert airframe_radius_m("x500") == pytest.approx(0.174 * math.sqrt(2) + 0.127)
    assert airframe_radius_m("crazyflie2") == pytest.approx(0.0325 * math.sqrt(2) + 0.0225)


def test_check_fits_names_the_drone_the_wall_and_the_need():
    occ = pillar_map()
    r_cf = 0.0325 * math.sqrt(2) + 0.0225                      # 0.068 m
    check_fits(occ, [[1.9, 1.75], [1.0, 1.0]], 1.0, "crazyflie2", 0.0)            # 0.1 m clear: fits
    with pytest.raises(ConfigError) as err:
        check_fits(occ, [[1.0, 1.0], [1.95, 1.75]], 1.0, "crazyflie2", 0.0)
    assert str(err.value) == ("agent 1's start at map (1.95, 1.75) m is 0.050 m (arena) from the wall at cell row 3, "
                              "col 4; a crazyflie2 needs 0.068 m (its rotor tips) at arena scale 1.")
    with pytest.raises(ConfigError) as err:                                        # the margin adds to the radius
        check_fits(occ, [[1.9, 1.75]], 1.0, "crazyflie2", 0.1, who="vehicle")
    assert str(err.value) == ("vehicle 0's start at map (1.90, 1.75) m is 0.100 m (arena) from the wall at cell row 3, "
                              "col 4; a crazyflie2 needs 0.168 m (its rotor tips and the 0.1 m margin) at arena "
                              "scale 1.")
    # arena metres: at scale 0.5, 0.1 map m is 0.05 arena m
    with pytest.raises(ConfigError, match=r"is 0.050 m \(arena\) from the wall .* at arena scale 0.5\."):
        check_fits(occ, [[1.9, 1.75]], 0.5, "crazyflie2", 0.0)
    check_fits(occ, [[1.9, 1.75]], 2.0, "crazyflie2", 0.0)                         # 0.2 arena m: fits
    # the map's edge
    with pytest.raises(ConfigError, match=r"is 0.050 m \(arena\) from the map's edge; a crazyflie2"):
        check_fits(occ, [[0.05, 1.0]], 1.0, "crazyflie2", 0.0)
    # an x500 needs 0.373 m
    check_fits(occ, [[1.6, 1.75]], 1.0, "x500", 0.0)
    with pytest.raises(ConfigError, match="is 0.300 m .* a x500 needs 0.373 m"):
        check_fits(occ, [[1.7, 1.75]], 1.0, "x500", 0.0)
    # just outside and just inside the need
    check_fits(occ, [[2.0 - r_cf - 1e-6, 1.75]], 1.0, "crazyflie2", 0.0)
    with pytest.raises(ConfigError):
        check_fits(occ, [[2.0 - r_cf + 1e-6, 1.75]], 1.0, "crazyflie2", 0.0)


def test_check_fits_judges_whole_legs_when_given_their_ends():
    occ = pillar_map()
    check_fits(occ, [[1.0, 1.75]], 1.0, "crazyflie2", 0.0, ends_map_xy=[[1.9, 1.75]])
    with pytest.raises(ConfigError) as err:
        check_fits(occ, [[1.0, 1.75]], 1.0, "crazyflie2", 0.0, who="vehicle", what="first leg",
                   ends_map_xy=[[1.95, 1.75]])
    assert str(err.value).startswith("vehicle 0's first leg from map (1.00, 1.75) to (1.95, 1.75) m is 0.050 m "
                                     "(arena) from the wall at cell row 3, col 4;")
    # both ends clear, the leg through the pillar: 0 m, and the wall it hits is named
    with pytest.raises(ConfigError, match=r"from map \(1.00, 2.25\) to \(3.00, 2.25\) m is 0.000 m \(arena\) from "
                                          r"the wall at cell row 4, col 4"):
        check_fits(occ, [[1.0, 2.25]], 1.0, "crazyflie2", 0.0, ends_map_xy=[[3.0, 2.25]])


def test_wall_names():
    occ = pillar_map()
    assert wall_name(occ, None) == "no wall"
    assert wall_name(occ, (3, 4)) == "the wall at cell row 3, col 4"
    assert wall_name(occ, (0, 0)) == "the wall at cell row 0, col 0"
    assert wall_name(occ, (7, 7)) == "the wall at cell row 7, col 7"
    for edge in ((-1, 3), (8, 0), (2, -1), (2, 8)):
        assert wall_name(occ, edge) == "the map's edge"


# --- exact segment to square distances ------------------------------------------------------------------------------
@pytest.mark.parametrize("a,b,want", [
    ((2.0, 0.5), (3.0, 0.5), 1.0),                  # east of the box, parallel to its face
    ((2.0, -1.0), (2.0, 2.0), 1.0),                 # vertical, beside it
    ((-1.0, 2.0), (2.0, 2.0), 1.0),                 # horizontal, above it
    ((-0.5, -1.0), (-0.5, 2.0), 0.5),               # vertical, west of it (the box's x range not entered)
    ((0.5, -1.0), (0.5, 2.0), 0.0),                 # vertical, through it
    ((-1.0, 0.5), (2.0, 0.5), 0.0),                 # horizontal, through it
    ((2.0, 0.5), (1.0, 0.5), 0.0),                  # ending on its face: touching is 0
    ((2.0, 1.0), (1.0, 2.0), math.sqrt(0.5)),       # diagonal past the corner (1, 1): line x + y = 3
    ((-0.5, 0.6), (0.6, -0.5), 0.0),                # clipping the corner (0, 0): line x + y = 0.1
    ((3.0, 4.0), (3.0, 4.0), math.hypot(2.0, 3.0)),  # a point, off the corner (1, 1)
    ((0.25, 0.25), (0.25, 0.25), 0.0),              # a point inside
    ((1.5, -3.0), (1.5, -2.0), math.hypot(0.5, 2.0)),  # short segment, nearest end to corner (1, 0)
    ((-2.0, 3.0), (3.0, -2.0), 0.0),                # long diagonal x + y = 1 through the corners' diagonal
    ((-3.0, 3.0), (3.0, -3.0), 0.0),                # x + y = 0 through the corner (0, 0)
    ((-2.0, 0.0), (0.0, -2.0), math.sqrt(2.0)),     # x + y = -2: sqrt 2 from (0, 0)
])
def test_segment_to_unit_square(a, b, want):
    got = _segment_box_distance(np.array(a), np.array(b), np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]))
    assert got.shape == (1,)
    assert got[0] == pytest.approx(want, abs=1e-12)
    back = _segment_box_distance(np.array(b), np.array(a), np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]))
    assert back[0] == pytest.approx(want, abs=1e-12)  # direction does not matter


def test_segment_to_several_boxes_at_once():
    lo = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    hi = lo + 1.0
    got = _segment_box_distance(np.array([1.5, 0.5]), np.array([2.5, 0.5]), lo, hi)
    assert got == pytest.approx([0.5, 0.5, math.hypot(0.5, 2.5)])  # the last: from (1.5, 0.5) to (1, 3)


def test_the_wall_named_is_the_nearest_in_every_direction():
    # an x500 at scale 0.25 needs 0.373 arena m = 1.49 map m: the search for the nearest wall reaches far
    occ = pillar_map()
    for point, wall in (((2.7, 1.75), "the wall at cell row 3, col 4"),     # the pillar to the west
                        ((1.8, 1.75), "the wall at cell row 3, col 4"),     # to the east
                        ((2.25, 2.7), "the wall at cell row 4, col 4"),     # to the south
                        ((2.25, 1.3), "the wall at cell row 3, col 4")):    # to the north
        with pytest.raises(ConfigError, match=f"from {wall}; a x500"):
            check_fits(occ, [point], 0.25, "x500", 0.0)
    cells = np.zeros((8, 8), np.uint8)
    cells[3:5, 4] = 1
    cells[0, 7] = 1                                                          # a wall in the south-east corner
    corner = OccupancyMap(cells, cell_size=0.5, origin=(0.25, 0.25))
    with pytest.raises(ConfigError, match="from the wall at cell row 0, col 7; a x500"):
        check_fits(corner, [(3.25, 0.75)], 0.25, "x500", 0.0)


# --- fifth session (issue 27's mutation run) -----------------------------------------------------------------------
# Written for survivors of the run of 18 December 15:03 (3dd7757), each checked against its mutant in the kept copy.

def _two_walls() -> OccupancyMap:
    """1 m cells, origin (0, 0): walls at row 4, columns 2 (x 1.5 .. 2.5) and 6 (x 5.5 .. 6.5), y 3.5 .. 4.5."""
    cells = np.zeros((9, 9), np.uint8)
    cells[4, 2] = cells[4, 6] = 1
    return OccupancyMap(cells, cell_size=1.0, origin=(0.0, 0.0), name="two")


def test_the_wall_named_is_the_nearest_by_its_full_cell():
    # (4.05, 4): 1.55 m from the west wall's east face, 1.45 m from the east wall's west face -> the east wall
    with pytest.raises(ConfigError, match=r"is 0\.145 m \(arena\) from the wall at cell row 4, col 6;"):
        check_fits(_two_walls(), [[4.05, 4.0]], 0.1, "crazyflie2", 0.1)


def test_the_wall_named_for_a_segment_is_the_one_nearest_its_closest_point():
    # from (3, 4), 0.5 m east of the west wall, to (4.05, 6.5): closest at its start, to the west wall, though its
    # end is nearer the east one (1.45 m across, 2 m up: 2.47 m against 2.56 m)
    with pytest.raises(ConfigError, match=r"is 0\.050 m \(arena\) from the wall at cell row 4, col 2;"):
        check_fits(_two_walls(), [[3.0, 4.0]], 0.1, "crazyflie2", 0.1, ends_map_xy=[[4.05, 6.5]])


def test_a_point_beyond_the_padded_map_has_no_clearance():
    from viper_sim.mavlink.safety import _Walls
    walls = _Walls(_two_walls(), 0.5)  # pad = ceil(0.5 / 1) + 2 = 3 cells: padded columns -3 .. 11
    # x = 13.5: the window's first column, (13.5 - 0.5 - 1) + 0.5 -> 12 + 3 = 15, is one past the padded map
    for x in (13.5, 20.0):
        assert walls.clearance((x, 4.0)) == 0.0
        assert walls.clearance((x, 4.0), (x + 1.0, 4.0)) == 0.0
