"""The arena frame by hand (mavlink/arena.py and the ArenaFrame it re-exports from sim/arena_frame.py): map <-> arena
scaling (x, y scaled, the height not), each vehicle's local origin and heading (its north turned clockwise from the
arena's north), the NED swap on top, batches, copies, and every refusal with its message.

Expected values come from the frame definitions in sim/arena_frame.py's docstring, worked out by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.mavlink.arena import (
    ArenaFrame,
    arena_to_local_ned,
    local_ned_to_arena,
    local_ned_to_map,
    map_to_local_ned,
)


def test_map_to_arena_scales_x_and_y_only():
    f = ArenaFrame(0.04)  # a 100 m map flown in a 4 m lab
    assert f.n == 0
    assert f.map_to_arena([50.0, 100.0, 0.8]).tolist() == pytest.approx([2.0, 4.0, 0.8])   # height is physical
    assert f.arena_to_map([2.0, 4.0, 0.8]).tolist() == pytest.approx([50.0, 100.0, 0.8])
    assert f.map_to_arena([25.0, -10.0]).tolist() == pytest.approx([1.0, -0.4])            # 2D points too
    assert f.arena_to_map([1.0, -0.4]).tolist() == pytest.approx([25.0, -10.0])
    batch = np.array([[0.0, 0.0, 1.0], [10.0, 20.0, 2.0]])
    assert f.map_to_arena(batch) == pytest.approx(np.array([[0.0, 0.0, 1.0], [0.4, 0.8, 2.0]]))
    assert ArenaFrame(2.5).map_to_arena([1.0, 2.0, 3.0]).tolist() == pytest.approx([2.5, 5.0, 3.0])  # scale > 1


def test_conversions_do_not_write_into_their_input():
    f = ArenaFrame(0.5, [[1.0, 1.0, 0.0]], [0.3])
    p = np.array([4.0, 6.0, 1.0])
    f.map_to_arena(p)
    f.arena_to_map(p)
    f.arena_to_local(0, p)
    f.local_to_arena(0, p)
    map_to_local_ned(f, 0, p)
    local_ned_to_map(f, 0, p)
    assert p.tolist() == [4.0, 6.0, 1.0]
    ints = np.array([3, 4, 5])
    assert f.map_to_arena(ints).tolist() == [1.5, 2.0, 5.0]  # integer input gives float output, not truncation


def test_local_origin_offsets_without_a_heading():
    f = ArenaFrame(1.0, [[1.0, 2.0, 0.1], [-3.0, 0.0, 0.0]])
    assert f.n == 2
    # arena (2, 5, 1.1) is 1 m east, 3 m north, 1 m up of vehicle 0's origin
    assert f.arena_to_local(0, [2.0, 5.0, 1.1]) == pytest.approx([1.0, 3.0, 1.0])
    assert arena_to_local_ned(f, 0, [2.0, 5.0, 1.1]) == pytest.approx([3.0, 1.0, -1.0])   # north, east, down
    assert arena_to_local_ned(f, 1, [2.0, 5.0, 1.1]) == pytest.approx([5.0, 5.0, -1.1])
    assert local_ned_to_arena(f, 0, [3.0, 1.0, -1.0]) == pytest.approx([2.0, 5.0, 1.1])
    assert local_ned_to_arena(f, 1, [0.0, 0.0, 0.0]) == pytest.approx([-3.0, 0.0, 0.0])   # its own origin
    assert local_ned_to_arena(f, 1, [0.0, 0.0, -2.0]) == pytest.approx([-3.0, 0.0, 2.0])  # 2 m above it


def test_a_heading_turns_the_local_north_clockwise():
    # vehicle 0: heading 90 deg clockwise: its north is the arena's east, its east the arena's south
    # vehicle 1: heading -90 deg: its north is the arena's west
    # vehicle 2: heading 180 deg: its north is the arena's south
    f = ArenaFrame(1.0, [[1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [math.pi / 2, -math.pi / 2, math.pi])
    assert local_ned_to_arena(f, 0, [1.0, 0.0, 0.0]) == pytest.approx([2.0, 1.0, 0.0])   # local north: arena east
    assert local_ned_to_arena(f, 0, [0.0, 1.0, 0.0]) == pytest.approx([1.0, 0.0, 0.0])   # local east: arena south
    assert local_ned_to_arena(f, 0, [0.0, 0.0, -1.0]) == pytest.approx([1.0, 1.0, 1.0])  # up stays up
    assert arena_to_local_ned(f, 0, [1.0, 3.0, 0.5]) == pytest.approx([0.0, -2.0, -0.5])  # 2 m arena north: west
    assert local_ned_to_arena(f, 1, [1.0, 0.0, 0.0]) == pytest.approx([-1.0, 0.0, 0.0])
    assert local_ned_to_arena(f, 2, [1.0, 2.0, 0.0]) == pytest.approx([-2.0, -1.0, 0.0])
    # 30 deg clockwise: local north is (sin 30, cos 30) in arena east/north
    g = ArenaFrame(1.0, [[0.0, 0.0, 0.0]], [math.radians(30)])
    assert local_ned_to_arena(g, 0, [2.0, 0.0, 0.0]) == pytest.approx([1.0, math.sqrt(3), 0.0])
    assert local_ned_to_arena(g, 0, [0.0, 2.0, 0.0]) == pytest.approx([math.sqrt(3), -1.0, 0.0])
    assert g.arena_to_local(0, [1.0, math.sqrt(3), 0.0]) == pytest.approx([0.0, 2.0, 0.0])  # local ENU: north


def test_map_to_local_combines_scale_origin_heading_and_ned():
    # scale 0.5, vehicle at arena (1, 0, 0) with heading 90: map (4, 2, 0.7) is arena (2, 1, 0.7): 1 m east and
    # 1 m north of the origin; in the turned frame east is local north and north is local west
    f = ArenaFrame(0.5, [[1.0, 0.0, 0.0]], [math.pi / 2])
    assert map_to_local_ned(f, 0, [4.0, 2.0, 0.7]) == pytest.approx([1.0, -1.0, -0.7])
    assert local_ned_to_map(f, 0, [1.0, -1.0, -0.7]) == pytest.approx([4.0, 2.0, 0.7])
    assert f.map_to_local(0, [4.0, 2.0, 0.7]) == pytest.approx([-1.0, 1.0, 0.7])          # local ENU
    assert f.local_to_map(0, [-1.0, 1.0, 0.7]) == pytest.approx([4.0, 2.0, 0.7])
    # batches of points, each converted alone
    pts = np.array([[4.0, 2.0, 0.7], [2.0, 0.0, 0.0], [2.0, 4.0, 1.0]])
    ned = map_to_local_ned(f, 0, pts)
    assert ned.shape == (3, 3)
    assert ned == pytest.approx(np.array([[1.0, -1.0, -0.7], [0.0, 0.0, 0.0], [0.0, -2.0, -1.0]]))
    assert local_ned_to_map(f, 0, ned) == pytest.approx(pts)


def test_round_trips_for_any_heading():
    rng = np.random.default_rng(5)
    origins = rng.uniform(-5, 5, size=(4, 3))
    headings = np.array([0.0, 1.0, -2.5, 3.1])
    f = ArenaFrame(0.2, origins, headings)
    p = rng.uniform(-50, 50, size=(20, 3))
    for i in range(4):
        local = map_to_local_ned(f, i, p)
        assert local_ned_to_map(f, i, local) == pytest.approx(p, abs=1e-9)
        # a turn keeps horizontal distances (arena metres) and the vertical offset
        arena = f.map_to_arena(p)
        assert np.hypot(local[:, 0], local[:, 1]) == pytest.approx(
            np.hypot(*(arena[:, :2] - origins[i, :2]).T), abs=1e-9)
        assert -local[:, 2] == pytest.approx(arena[:, 2] - origins[i, 2], abs=1e-12)


def test_the_frame_keeps_its_own_read_only_copies():
    origins = np.array([[1.0, 2.0, 0.0]])
    headings = np.array([0.5])
    f = ArenaFrame(1.0, origins, headings)
    origins[0, 0] = 99.0
    headings[0] = 0.0
    assert f.origins_enu.tolist() == [[1.0, 2.0, 0.0]] and f.headings_rad.tolist() == [0.5]
    with pytest.raises(ValueError):
        f.origins_enu[0, 0] = 5.0
    with pytest.raises(ValueError):
        f.headings_rad[0] = 5.0
    assert isinstance(f.arena_scale, float) and ArenaFrame(2).arena_scale == 2.0
    assert ArenaFrame(1.0, [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]).headings_rad.tolist() == [0.0, 0.0]  # default


@pytest.mark.parametrize("scale", [0, 0.0, -0.5, float("inf"), float("nan"), True, "1", None])
def test_bad_scales_are_refused(scale):
    with pytest.raises(ConfigError) as err:
        ArenaFrame(scale)
    assert str(err.value) == (f"arena_scale must be a positive number (arena metres per map metre), "
                              f"got {scale!r}.")


def test_good_scales_of_every_number_type():
    for s in (1, 1e-3, np.float32(0.25), np.int64(3)):
        assert ArenaFrame(s).arena_scale == pytest.approx(float(s))


def test_bad_origins_and_headings_are_refused():
    for bad, shape in (([[0.0, 0.0]], "(1, 2)"), ([1.0, 2.0, 3.0], "(3,)"), (np.zeros((0, 3)), "(0, 3)"),
                       ([[0.0, float("nan"), 0.0]], "(1, 3)"), ([[float("inf"), 0.0, 0.0]], "(1, 3)")):
        with pytest.raises(ConfigError) as err:
            ArenaFrame(1.0, bad)
        assert str(err.value) == f"arena origins must be a finite (n, 3) array of arena ENU metres, got shape {shape}."
    for bad in ([0.0], [0.0, 0.0, 0.0], [0.0, float("nan")], [[0.0, 0.0]]):
        with pytest.raises(ConfigError) as err:
            ArenaFrame(1.0, np.zeros((2, 3)), bad)
        assert str(err.value) == f"arena headings must be 2 finite angles (rad), got {bad!r}."
    with pytest.raises(ConfigError, match="arena headings must be 0 finite angles"):
        ArenaFrame(1.0, None, [0.1])   # headings without origins


def test_repr_and_record():
    assert repr(ArenaFrame(0.25)) == "ArenaFrame(arena_scale=0.25)"
    assert repr(ArenaFrame(1.0, [[1.0, 2.12345, 0.0]])) == "ArenaFrame(arena_scale=1, origins_enu=[[1.0, 2.123, 0.0]])"
    assert repr(ArenaFrame(0.5, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [0.0, 1.23456])) == (
        "ArenaFrame(arena_scale=0.5, origins_enu=[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], headings_rad=[0.0, 1.2346])")
    d = ArenaFrame(0.5, [[1.0, 2.0, 0.123456]], [math.pi / 2]).to_dict()
    assert d["arena_scale"] == 0.5
    assert d["origins_arena_enu_m"] == [[1.0, 2.0, 0.1235]]
    assert d["headings_deg"] == [90.0]
    assert "map (x, y) = arena (x, y) / scale" in d["meaning"]
    assert ArenaFrame(2.0).to_dict()["origins_arena_enu_m"] == [] and ArenaFrame(2.0).to_dict()["headings_deg"] == []


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def test_integer_input_is_read_as_metres_and_radians_in_floats():
    """Integer origins, headings and points are numbers like any other: kept and converted as floats."""
    f = ArenaFrame(2, [[1, 2, 0]], [1])
    assert f.origins_enu.dtype == np.float64 and f.headings_rad.dtype == np.float64
    assert repr(f) == "ArenaFrame(arena_scale=2, origins_enu=[[1.0, 2.0, 0.0]], headings_rad=[1.0])"
    d = f.to_dict()
    assert d["origins_arena_enu_m"] == [[1.0, 2.0, 0.0]] and all(type(v) is float for v in d["origins_arena_enu_m"][0])
    assert f.arena_to_map([2, 4, 1]) == pytest.approx([1.0, 2.0, 1.0])      # x, y / 2; the height kept
    np.testing.assert_allclose(f.arena_to_map(np.array([[6, -8, 3]])), [[3.0, -4.0, 3.0]])


def test_the_record_gives_headings_in_degrees_to_a_thousandth_and_says_what_it_means():
    d = ArenaFrame(1.0, [[0.0, 0.0, 0.0]], [math.radians(12.34567)]).to_dict()
    assert d["headings_deg"] == [12.346]
    assert d["meaning"] == ("arena ENU = origin + R(heading) * ENU(local NED); "
                            "map (x, y) = arena (x, y) / scale")
