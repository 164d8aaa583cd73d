"""Scene builder: wall merging, names, textures, arena scale, XML round trip."""

from __future__ import annotations

import io
import os
from pathlib import Path

import viper_sim  # noqa: F401  (first: picks the headless EGL backend before mujoco is imported)

# isort: split
import mujoco
import numpy as np
import pytest
from PIL import Image

from viper_sim.errors import ConfigError
from viper_sim.maps import OccupancyMap, generate_dungeon
from viper_sim.sim.arena_frame import ArenaFrame
from viper_sim.sim.scene import build_scene
from viper_sim.sim.walls import wall_rectangles

# the shared maps: env VIPER_SHARED_MAPS, else ../shared/maps beside the repo (as tests/test_maps_io.py)
SHARED_MAPS = Path(os.environ.get("VIPER_SHARED_MAPS") or Path(__file__).resolve().parents[2] / "shared" / "maps")
VIPER_MAP = SHARED_MAPS / "viper_train" / "1.png"


def _room(n=30, cell=0.4, pillar=True):
    free = np.ones((n, n), bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    if pillar:
        free[10:20, 14:16] = False
    return OccupancyMap.from_free(free, cell_size=cell, origin=(cell / 2, cell / 2), start=(5, 5))


@pytest.mark.parametrize("seed", range(5))
def test_wall_rectangles_cover_occupied_cells_exactly_once(seed):
    occ = np.random.default_rng(seed).random((40, 37)) < 0.4
    rects = wall_rectangles(occ)
    paint = np.zeros(occ.shape, int)
    for r0, c0, r1, c1 in rects:
        paint[r0 : r1 + 1, c0 : c1 + 1] += 1
    assert np.array_equal(paint, occ.astype(int))          # covered, never twice, nothing extra


def test_dungeon_scene_has_few_wall_geoms():
    occ = generate_dungeon(3)
    scene = build_scene(occ, 2, frame=ArenaFrame(0.04), wall_height=0.3)
    assert occ.shape == (250, 250)
    assert 0 < scene.n_walls < 300
    assert scene.n_walls < (~occ.free).sum() / 50            # thousands of cells -> tens of boxes


@pytest.mark.skipif(not VIPER_MAP.exists(), reason="shared ViPER maps not present")
def test_viper_map_scene_has_few_wall_geoms():
    from viper_sim.maps import load_map

    occ = load_map(VIPER_MAP)
    scene = build_scene(occ, 3, frame=ArenaFrame(0.04), wall_height=0.3)
    assert occ.shape == (250, 250)
    assert scene.n_walls < 300
    # floor covers the 100 m map scaled to 4 m plus the margin
    fid = scene.floor_geom_id
    assert scene.model.geom_size[fid][:2] == pytest.approx([2.0 + 0.5, 2.0 + 0.5], abs=1e-6)


def test_names_sensors_and_camera_per_drone():
    scene = build_scene(_room(), 3, starts=[[2, 2, 0.8], [3, 2, 0.8], [4, 2, 0.8]], wall_height=1.0)
    m = scene.model
    for i in range(3):
        for kind, name in ((mujoco.mjtObj.mjOBJ_BODY, f"drone{i}"), (mujoco.mjtObj.mjOBJ_SITE, f"imu{i}"),
                           (mujoco.mjtObj.mjOBJ_SENSOR, f"gyro{i}"), (mujoco.mjtObj.mjOBJ_SENSOR, f"accel{i}"),
                           (mujoco.mjtObj.mjOBJ_SENSOR, f"range{i}"), (mujoco.mjtObj.mjOBJ_ACTUATOR, f"motor4_{i}")):
            assert mujoco.mj_name2id(m, kind, name) >= 0, name
        cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, f"down_cam{i}")
        assert m.cam_fovy[cam] == pytest.approx(42.0)
        # the rangefinder looks down at the floor: reading = height of its site
        rng = scene.data.sensordata[scene.sensor_adr("range", i)][0]
        assert rng == pytest.approx(0.8 - 0.013, abs=1e-6)
        # accelerometer at rest-equivalent (no contact, free fall at t=0 reads ~0), gyro 0
        assert np.allclose(scene.data.sensordata[scene.sensor_adr("gyro", i)], 0)
    assert list(scene.actuator_ids[1]) == [4, 5, 6, 7]


def test_arena_scale_places_walls_and_starts():
    occ = _room(pillar=False)
    frame = ArenaFrame(0.5)
    scene = build_scene(occ, 1, starts=frame.map_to_arena([[6.0, 6.0]]), frame=frame, wall_height=0.4)
    assert scene.starts[0, :2] == pytest.approx([3.0, 3.0])
    assert scene.frame is frame
    assert scene.starts[0, 2] == pytest.approx(scene.airframe.hull_half_height + 0.002)
    m = scene.model
    # the four border walls: their outer extent is the map extent (0 .. 12 m) scaled by 0.5
    lo = np.min(m.geom_pos[scene.wall_geom_ids, :2] - m.geom_size[scene.wall_geom_ids, :2], axis=0)
    hi = np.max(m.geom_pos[scene.wall_geom_ids, :2] + m.geom_size[scene.wall_geom_ids, :2], axis=0)
    assert lo == pytest.approx([0.0, 0.0]) and hi == pytest.approx([6.0, 6.0])
    assert m.geom_size[scene.wall_geom_ids, 2] == pytest.approx(0.2)


def test_write_xml_opens_with_its_texture(tmp_path):
    scene = build_scene(_room(), 2, wall_height=0.5)
    path = scene.write_xml(tmp_path / "sub" / "scene.xml")
    model = mujoco.MjModel.from_xml_path(str(path))         # what mujoco.viewer --mjcf does
    assert model.ngeom == scene.model.ngeom and model.nu == 8
    assert list(tmp_path.joinpath("sub").glob("*.png"))


def test_floor_textures_noise_vs_low():
    hi = build_scene(None, 1, floor_texture="noise", texture_seed=1)
    lo = build_scene(None, 1, floor_texture="low", texture_seed=1)
    std = lambda s: np.asarray(Image.open(io.BytesIO(next(iter(s.assets.values()))))).std()  # noqa: E731
    assert std(hi) > 40 and std(lo) < 2
    again = build_scene(None, 1, floor_texture="noise", texture_seed=1)
    assert next(iter(again.assets.values())) == next(iter(hi.assets.values()))   # seeded


def test_bad_inputs_raise_config_errors():
    with pytest.raises(ConfigError, match="not in free cells"):
        build_scene(_room(), 1, starts=[[0.2, 0.2]])
    with pytest.raises(ConfigError, match="floor_texture"):
        build_scene(None, 1, floor_texture="checker")
    with pytest.raises(ConfigError, match="airframe"):
        build_scene(None, 1, airframe="nope")
    with pytest.raises(ConfigError, match="shape"):
        build_scene(None, 2, starts=[[0, 0]])


def _render_down(scene, i=0):
    r = mujoco.Renderer(scene.model, 64, 64)  # EGL offscreen (viper_sim sets MUJOCO_GL): required, as in test_sensors
    r.update_scene(scene.data, camera=f"down_cam{i}")
    img = r.render().astype(float).mean(axis=2)
    r.close()
    return img


@pytest.mark.parametrize("axis", ["x", "y"])
def test_down_camera_orientation_matches_the_contract(axis):
    """A wall whose top is just below the camera, on the drone's +x (+y) side, fills the
    image's right (top) side; the textured floor far below fills the other side."""
    free = np.ones((12, 12), bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    if axis == "x":
        free[:, 6:] = False              # wall from x = 2.4 m eastwards
        start = [[2.39, 1.2, 1.0]]
    else:
        free[6:, :] = False              # wall from y = 2.4 m northwards
        start = [[1.2, 2.39, 1.0]]
    occ = OccupancyMap.from_free(free, cell_size=0.4, origin=(0.2, 0.2))
    scene = build_scene(occ, 1, starts=start, wall_height=0.9)
    img = _render_down(scene)
    if axis == "x":
        wall, floor = img[:, 40:], img[:, :24]        # right = body +x
    else:
        wall, floor = img[:24, :], img[40:, :]        # top = body +y
    # the wall shows its flat-shaded top and side (a couple of grey levels), the floor its noise
    assert len(np.unique(wall.round())) <= 3 and len(np.unique(floor.round())) > 50


def test_low_texture_floor_renders_flat():
    hi = _render_down(build_scene(None, 1, starts=[[0, 0, 1.0]], floor_texture="noise"))
    lo = _render_down(build_scene(None, 1, starts=[[0, 0, 1.0]], floor_texture="low"))
    assert hi.std() > 20 and lo.std() < 2


def test_scene_cli_writes_a_viewable_scene(tmp_path, capsys):
    from viper_sim.cli import main

    out = tmp_path / "scene.xml"
    assert main(["scene", "--seed", "2", "--drones", "3", "--arena-scale", "0.04", "--out", str(out)]) == 0
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.nu == 12 and model.nbody == 4
    assert "mujoco.viewer" in capsys.readouterr().out
    assert main(["scene", "--seed", "2", "--drones", "0", "--out", str(out)]) == 2
