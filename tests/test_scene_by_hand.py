"""The scene builder by hand (sim/scene.py): walls exactly where the map's occupied cells are (at the arena
scale), the floor's extent, the options' checks, and the default start points worked out on a small room.

Cell convention (maps/occupancy.py): cell (r, c) is centred at origin + (c, r) x cell_size, so a cell covers
centre +- cell_size / 2; arena (x, y) = map (x, y) x arena_scale.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import viper_sim  # noqa: F401  (headless GL before mujoco)
from viper_sim.errors import ConfigError
from viper_sim.maps import OccupancyMap
from viper_sim.sim.arena_frame import ArenaFrame
from viper_sim.sim.scene import build_scene, default_starts


def _room(rows=10, cols=12, cell=0.4, origin=(0.2, 0.2), start=None):
    free = np.ones((rows, cols), bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    free[3:5, 4:9] = False  # a 2 x 5 block
    free[5:7, 8] = False  # and a tail below its east end: an L
    return OccupancyMap.from_free(free, cell_size=cell, origin=origin, start=start)


def _boxes(scene):
    m = scene.model
    ids = scene.wall_geom_ids
    return m.geom_pos[ids], m.geom_size[ids]


@pytest.mark.parametrize("scale", [1.0, 0.5, 0.04])
def test_walls_cover_exactly_the_occupied_cells_at_the_arena_scale(scale):
    occ = _room()
    scene = build_scene(occ, 1, starts=[[1.2 * scale, 1.0 * scale, 0.5]], frame=ArenaFrame(scale), wall_height=0.4)
    pos, size = _boxes(scene)
    assert scene.n_walls == len(scene.wall_geom_ids) > 0
    assert all(mujoco.mj_id2name(scene.model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) == f"wall{j}"
               for j, g in enumerate(scene.wall_geom_ids))
    cs = occ.cell_size
    for r in range(occ.rows):
        for c in range(occ.cols):
            centre = occ.cell_to_world((r, c)) * scale
            inside = np.all(np.abs(centre - pos[:, :2]) < size[:, :2], axis=1)
            assert inside.sum() == (0 if occ.free[r, c] else 1), (r, c)  # one box per wall cell, none on free
    # the boxes' edges lie on cell edges, and their areas add up to the wall cells' (no overlap, nothing extra)
    area = float(np.sum(4 * size[:, 0] * size[:, 1]))
    assert area == pytest.approx((~occ.free).sum() * (cs * scale) ** 2)
    edges = (pos[:, :2] - size[:, :2]) / (cs * scale)  # origin 0.2 = half a cell: edges on whole cells
    np.testing.assert_allclose(edges, np.round(edges), atol=1e-4)
    # 0.4 m high standing on the floor
    np.testing.assert_allclose(pos[:, 2], 0.2)
    np.testing.assert_allclose(size[:, 2], 0.2)


def test_the_l_shaped_block_is_where_its_cells_are():
    occ = _room()
    scene = build_scene(occ, 1, starts=[[1.2, 1.0, 0.5]], wall_height=0.5)
    pos, size = _boxes(scene)

    def wall_at(x, y):
        return bool(np.any(np.all(np.abs(np.array([x, y]) - pos[:, :2]) < size[:, :2], axis=1)))

    # rows 3-4, cols 4-8: x from 0.2 + 4 x 0.4 - 0.2 = 1.6 to 0.2 + 8 x 0.4 + 0.2 = 3.6, y from 1.2 to 2.0
    assert wall_at(1.61, 1.21) and wall_at(3.59, 1.99) and not wall_at(1.59, 1.5) and not wall_at(2.5, 2.01)
    # the tail, rows 5-6 at col 8: x 3.2 .. 3.6, y 2.0 .. 2.8
    assert wall_at(3.4, 2.7) and not wall_at(3.1, 2.7) and not wall_at(3.4, 2.81)


def test_the_floor_spans_the_map_plus_its_margin():
    occ = _room()  # 12 x 10 cells of 0.4 m from cell edges (0, 0) to (4.8, 4.0)
    scene = build_scene(occ, 1, starts=[[0.6, 0.5, 0.5]], frame=ArenaFrame(0.5), floor_margin=0.25)
    m = scene.model
    f = scene.floor_geom_id
    # arena: (0, 0) .. (2.4, 2.0), plus 0.25 m: (-0.25, -0.25) .. (2.65, 2.25)
    np.testing.assert_allclose(m.geom_pos[f], [1.2, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(m.geom_size[f, :2], [1.45, 1.25], atol=1e-6)
    open_floor = build_scene(None, 2, starts=[[0.0, 0.0, 1.0], [3.0, 1.0, 1.0]], floor_margin=0.5)
    # without a map: 2 m around the starts, plus the margin
    np.testing.assert_allclose(open_floor.model.geom_pos[open_floor.floor_geom_id, :2], [1.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(open_floor.model.geom_size[open_floor.floor_geom_id, :2], [4.0, 3.0], atol=1e-6)


def test_model_options_timestep_gravity_and_texture_repeat():
    scene = build_scene(None, 1, timestep=0.001, texture_metres=4.0)
    m = scene.model
    assert m.opt.timestep == pytest.approx(0.001)
    np.testing.assert_allclose(m.opt.gravity, [0.0, 0.0, -9.81])
    mat = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, "floor_mat")
    np.testing.assert_allclose(m.mat_texrepeat[mat], [0.25, 0.25])  # one 512-texel repeat per 4 m
    assert (m.vis.global_.offwidth, m.vis.global_.offheight) == (640, 480)
    assert scene.wall_height == 0.5 and scene.n_walls == 0 and scene.occ_map is None


@pytest.mark.parametrize("kw, words", [
    (dict(n_drones=0), "n_drones must be a positive integer"), (dict(n_drones=1.5), "n_drones"),
    (dict(wall_height=0.0), "wall_height must be positive"), (dict(timestep=0.0), "timestep must be positive"),
    (dict(frame=0.04), "frame must be an ArenaFrame"), (dict(floor_texture="checker"), "floor_texture"),
])
def test_bad_options_are_refused_naming_them(kw, words):
    kw = {"n_drones": 1, **kw}
    n = kw.pop("n_drones")
    with pytest.raises(ConfigError, match=words):
        build_scene(None, n, **kw)


def test_given_starts_two_or_three_columns():
    scene = build_scene(None, 2, starts=[[0.0, 0.0], [1.0, 0.5]])
    rest = scene.airframe.hull_half_height + 0.002  # resting on the floor, 2 mm clear
    np.testing.assert_allclose(scene.starts, [[0.0, 0.0, rest], [1.0, 0.5, rest]])
    scene = build_scene(None, 1, starts=[[0.3, -0.2, 1.5]])
    np.testing.assert_allclose(scene.starts, [[0.3, -0.2, 1.5]])
    qa = int(scene.qpos_adr[0])
    np.testing.assert_allclose(scene.data.qpos[qa:qa + 3], [0.3, -0.2, 1.5])
    with pytest.raises(ConfigError, match=r"shape \(2, 2\) or \(2, 3\)"):
        build_scene(None, 2, starts=[[0.0, 0.0, 1.0, 2.0], [1.0, 0.0, 1.0, 2.0]])


def test_a_start_in_a_wall_cell_is_refused_at_the_arena_scale():
    occ = _room()
    with pytest.raises(ConfigError, match="not in free cells"):
        build_scene(occ, 1, starts=[[2.0 * 0.5, 1.4 * 0.5, 1.0]], frame=ArenaFrame(0.5))  # map (2.0, 1.4): block
    build_scene(occ, 1, starts=[[0.6 * 0.5, 0.6 * 0.5, 1.0]], frame=ArenaFrame(0.5))  # map (0.6, 0.6): free


# ---------------------------------------------------------------- default start points
def _open_room(n=11, cell=1.0, start=(5, 5)):
    free = np.ones((n, n), bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    return OccupancyMap.from_free(free, cell_size=cell, origin=(0.0, 0.0), start=start)


def test_default_starts_without_a_map_are_a_row_along_x():
    np.testing.assert_allclose(default_starts(None, 3, 0.4), [[0.0, 0.0], [0.4, 0.0], [0.8, 0.0]])


def test_default_starts_are_the_nearest_free_cells_spaced_apart():
    occ = _open_room()
    pts = default_starts(occ, 3, spacing_map_m=1.5)
    # the start cell (5, 5) first; its 4 neighbours (1 m) and diagonals (1.41 m) are too close; of the cells 2 away
    # in row-major order, (3, 5) comes first, then (5, 3) (2.83 m from (3, 5))
    np.testing.assert_allclose(pts, [[5.0, 5.0], [5.0, 3.0], [3.0, 5.0]])
    d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    assert d[np.triu_indices(3, 1)].min() >= 1.5


def test_default_starts_keep_the_clearance_from_walls():
    occ = _open_room(start=(2, 2))
    # clearance: the distance to the nearest wall cell's centre less half a cell. The border walls are rows and
    # cols 0 and 10, so 2.6 m needs 3.1 m between centres: cells 4 .. 6 from both ends. The nearest to (2, 2) is
    # (4, 4), at (x, y) = (4, 4) m
    np.testing.assert_allclose(default_starts(occ, 1, spacing_map_m=1.0, clearance_map_m=2.6), [[4.0, 4.0]])
    # exactly 3.5 m (cells 4 from the walls) still qualifies: >=
    np.testing.assert_allclose(default_starts(occ, 1, spacing_map_m=1.0, clearance_map_m=3.5), [[4.0, 4.0]])
    # 3.6 m leaves the centre cell only (5 from every wall)
    np.testing.assert_allclose(default_starts(occ, 1, spacing_map_m=1.0, clearance_map_m=3.6), [[5.0, 5.0]])
    with pytest.raises(ConfigError, match="no free cell is 4.6 m"):
        default_starts(occ, 1, spacing_map_m=1.0, clearance_map_m=4.6)
    with pytest.raises(ConfigError, match="only 1 start points"):
        default_starts(occ, 2, spacing_map_m=1.0, clearance_map_m=3.6)


def test_without_a_start_cell_the_most_open_cell_comes_first():
    occ = _open_room(start=None)
    np.testing.assert_allclose(default_starts(occ, 1, spacing_map_m=1.0), [[5.0, 5.0]])


def test_build_scene_default_starts_are_spaced_and_clear_at_the_arena_scale():
    occ = _open_room(start=(2, 2))
    scale = 0.1  # an 11 m room flown in 1.1 m
    scene = build_scene(occ, 2, frame=ArenaFrame(scale), start_spacing=0.3)
    # spacing 0.3 arena m = 3 map m; clearance of the rotor tips plus 3 cm: hypot(32.5, 32.5) mm + 30 mm = 76 mm
    # arena = 0.76 map m, which every free cell has (1 m to the wall centre less 0.5): the start cell, then the
    # first cell 3 map m away in row-major order of distance, (2, 5)
    np.testing.assert_allclose(scene.starts[:, :2], [[0.2, 0.2], [0.5, 0.2]], atol=1e-9)
    rest = scene.airframe.hull_half_height + 0.002
    np.testing.assert_allclose(scene.starts[:, 2], rest)
    hull = math.hypot(0.0325, 0.0325) + 0.03
    assert hull == pytest.approx(0.076, abs=1e-3)


def test_default_start_spacing_and_distance_are_euclidean_and_inclusive():
    occ = _open_room()
    # exactly 2 m apart is far enough: (3, 5), 2 cells north of the start cell, comes next
    np.testing.assert_allclose(default_starts(occ, 2, spacing_map_m=2.0), [[5.0, 5.0], [5.0, 3.0]])
    # 2.2 m: the nearest by straight-line distance is (3, 4) at 2.24 m (not (2, 5), 3 cells away in a row)
    np.testing.assert_allclose(default_starts(occ, 2, spacing_map_m=2.2), [[5.0, 5.0], [4.0, 3.0]])


def test_build_scene_default_start_keeps_the_rotor_tips_clear_at_a_small_scale():
    occ = _open_room(start=(2, 2))
    # at scale 0.04 the 76 mm clearance is 1.9 map m: 2.4 m between cell centres, cells 3 or more from the walls;
    # the start cell (2, 2) is 2 from them, so the nearest clear cell, (3, 3), is taken
    scene = build_scene(occ, 1, frame=ArenaFrame(0.04))
    np.testing.assert_allclose(scene.starts[0, :2], [0.12, 0.12], atol=1e-9)


# --- fifth session (issue 27 mutation survivors) ----------------------------------------------------------------

def test_the_refusals_in_full_and_each_drones_addresses():
    occ = _room()
    occ.name = "room"
    with pytest.raises(ConfigError) as e:
        build_scene(occ, 1, starts=[[2.0, 1.4, 1.0]])  # map (2.0, 1.4): the block
    assert str(e.value) == "room: start points [[2.0, 1.4]] (map metres) are not in free cells."
    scene = build_scene(occ, 2, starts=[[0.6, 0.6, 1.0], [1.4, 0.6, 1.0]])
    with pytest.raises(ConfigError) as e:
        scene.sensor_adr("gyro", 2)
    assert str(e.value) == "scene has no sensor gyro2."
    # two free-joint drones: qpos 7 apart, qvel 6 apart, and one hull geom each
    assert scene.qvel_adr.tolist() == [0, 6] and scene.qpos_adr.tolist() == [0, 7]
    assert len(scene.hull_geom_ids) == 2
    assert [mujoco.mj_id2name(scene.model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in scene.hull_geom_ids] == \
        ["hull0", "hull1"]
