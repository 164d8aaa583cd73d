"""A 2D occupancy map extruded into a MuJoCo scene with a textured floor and N drones.

Frames: the scene is built in arena metres; ``frame`` (``sim.arena_frame.ArenaFrame``, the one
map <-> arena transform) scales the map's walls into it: arena (x, y) = map (x, y) * arena_scale.
Heights (``wall_height``, start z) are arena metres. A 100 m ViPER map with arena_scale 0.04
becomes the paper's 4 m x 4 m mock-up arena.

Names in the model (drone index i = 0..n-1): body ``drone{i}``, free joint
``drone_joint{i}``, collision geom ``hull{i}``, sites ``imu{i}``, ``range_site{i}``,
``rotor{k}_{i}`` (k = 1..4), camera ``down_cam{i}``, actuators ``motor{k}_{i}``,
sensors ``gyro{i}``, ``accel{i}``, ``range{i}``; walls ``wall{j}``, floor ``floor``.
"""

from __future__ import annotations

import copy
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.io_atomic import write_bytes_atomic, write_text_atomic
from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.sim.airframe import Airframe, load_airframe
from viper_sim.sim.arena_frame import ArenaFrame
from viper_sim.sim.textures import FLOOR_TEXTURES, floor_texture_png
from viper_sim.sim.walls import wall_rectangles

_INDEX_SUFFIX = re.compile(r"0$")


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _renamed_copy(elem: ET.Element, i: int) -> ET.Element:
    """Deep copy of a template element with every trailing drone index 0 replaced by i."""
    out = copy.deepcopy(elem)
    for e in out.iter():
        for attr in ("name", "site", "joint", "body", "objname"):
            v = e.get(attr)
            if v is not None:
                if not v.endswith("0"):
                    raise ConfigError(f"airframe template: name {v!r} must end in the drone index 0.")
                e.set(attr, _INDEX_SUFFIX.sub(str(i), v))
    return out


@dataclass
class Scene:
    """A compiled scene: the MJCF text, its in-memory assets, and the MuJoCo model and data."""

    xml: str
    assets: dict[str, bytes]
    model: mujoco.MjModel
    data: mujoco.MjData
    n_drones: int
    airframe: Airframe
    frame: ArenaFrame                  # map <-> arena
    wall_height: float
    occ_map: OccupancyMap | None
    starts: np.ndarray                 # (n, 3) arena metres, as built
    n_walls: int
    # index arrays, filled by __post_init__
    body_ids: np.ndarray = field(init=False)
    qpos_adr: np.ndarray = field(init=False)
    qvel_adr: np.ndarray = field(init=False)
    actuator_ids: np.ndarray = field(init=False)   # (n, 4)
    hull_geom_ids: np.ndarray = field(init=False)
    wall_geom_ids: np.ndarray = field(init=False)
    floor_geom_id: int = field(init=False)

    def __post_init__(self) -> None:
        m = self.model
        name = lambda t, s: mujoco.mj_name2id(m, t, s)  # noqa: E731
        obj = mujoco.mjtObj
        self.body_ids = np.array([name(obj.mjOBJ_BODY, f"drone{i}") for i in range(self.n_drones)])
        joints = [name(obj.mjOBJ_JOINT, f"drone_joint{i}") for i in range(self.n_drones)]
        self.qpos_adr = m.jnt_qposadr[joints].copy()
        self.qvel_adr = m.jnt_dofadr[joints].copy()
        self.actuator_ids = np.array([[name(obj.mjOBJ_ACTUATOR, f"motor{k}_{i}") for k in range(1, 5)]
                                      for i in range(self.n_drones)])
        self.hull_geom_ids = np.array([name(obj.mjOBJ_GEOM, f"hull{i}") for i in range(self.n_drones)])
        self.wall_geom_ids = np.array([name(obj.mjOBJ_GEOM, f"wall{j}") for j in range(self.n_walls)], dtype=int)
        self.floor_geom_id = name(obj.mjOBJ_GEOM, "floor")

    def sensor_adr(self, sensor: str, i: int) -> slice:
        """Slice of ``data.sensordata`` for sensor ``gyro``/``accel``/``range`` of drone i."""
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, f"{sensor}{i}")
        if sid < 0:
            raise ConfigError(f"scene has no sensor {sensor}{i}.")
        adr = int(self.model.sensor_adr[sid])
        return slice(adr, adr + int(self.model.sensor_dim[sid]))

    def write_xml(self, path: str | os.PathLike) -> Path:
        """Write the MJCF and its texture files side by side (``python -m mujoco.viewer --mjcf=PATH``)."""
        path = Path(path)
        for fname, data in self.assets.items():
            write_bytes_atomic(path.parent / fname, data)
        write_text_atomic(path, self.xml)
        return path

    def new_data(self) -> mujoco.MjData:
        return mujoco.MjData(self.model)


def write_scene_xml(scene: Scene, path: str | os.PathLike) -> Path:
    return scene.write_xml(path)


def default_starts(occ_map: OccupancyMap | None, n: int, spacing_map_m: float,
                   clearance_map_m: float = 0.0) -> np.ndarray:
    """n start points (map metres): free cells nearest the map's start cell (or its most
    open cell), at least ``spacing_map_m`` apart and ``clearance_map_m`` from any wall."""
    if occ_map is None:
        return np.stack([np.arange(n) * spacing_map_m, np.zeros(n)], axis=1)
    from scipy.ndimage import distance_transform_edt

    clear = distance_transform_edt(np.pad(occ_map.free, 1, constant_values=False))[1:-1, 1:-1] * occ_map.cell_size
    ok = np.argwhere(clear - occ_map.cell_size / 2 >= clearance_map_m)
    if ok.size == 0:
        raise ConfigError(f"{occ_map.name}: no free cell is {clearance_map_m:.3g} m (map) away from walls; "
                          "pass starts explicitly.")
    base = np.array(occ_map.start) if occ_map.start is not None else np.unravel_index(np.argmax(clear), clear.shape)
    pts = occ_map.cell_to_world(ok)
    order = np.argsort(((ok - np.asarray(base)) ** 2).sum(1), kind="stable")
    chosen: list[np.ndarray] = []
    for k in order:
        if all(np.hypot(*(pts[k] - c)) >= spacing_map_m for c in chosen):
            chosen.append(pts[k])
            if len(chosen) == n:
                return np.array(chosen)
    raise ConfigError(f"{occ_map.name}: only {len(chosen)} start points {spacing_map_m:.3g} m apart fit; "
                      "pass starts explicitly.")


def build_scene(
    occ_map: OccupancyMap | None,
    n_drones: int = 1,
    starts=None,
    *,
    airframe: str = "crazyflie2",
    wall_height: float = 0.5,
    frame: ArenaFrame | None = None,
    floor_texture: str = "noise",
    texture_seed: int = 0,
    texture_metres: float = 2.0,
    timestep: float = 0.002,
    floor_margin: float = 0.5,
    start_spacing: float = 0.3,
) -> Scene:
    """Build and compile a scene.

    occ_map: the map whose occupied cells become walls (None: an open floor).
    starts: (n, 2) arena (x, y) or (n, 3) arena positions, metres (``frame.map_to_arena`` of map
        points); default: the free cells nearest the map's start cell, ``start_spacing`` arena
        metres apart and clear of walls by the rotor radius, resting on the floor.
    wall_height: arena metres. frame: the map <-> arena transform (default: arena_scale 1).
    floor_texture: ``noise`` (trackable by optical flow) or ``low`` (about 2 % contrast).
    texture_metres: arena metres covered by one repeat of the 512-texel texture.
    """
    frame = ArenaFrame(1.0) if frame is None else frame
    _check_options(n_drones, frame, wall_height, timestep, floor_texture)
    af = load_airframe(airframe)
    starts_arena = _arena_starts(occ_map, int(n_drones), starts, af, frame, start_spacing)
    root = _scene_root(airframe, n_drones, timestep)
    world = _add_floor(root, occ_map, starts_arena, frame, wall_height, floor_margin, floor_texture, texture_seed,
                       texture_metres)
    n_walls = _add_walls(world, occ_map, frame, wall_height)
    _add_drones(root, world, af, starts_arena)
    ET.indent(root)
    xml = ET.tostring(root, encoding="unicode")
    assets = {_floor_texture_name(floor_texture, texture_seed): floor_texture_png(floor_texture, texture_seed)}
    try:
        model = mujoco.MjModel.from_xml_string(xml, assets)
    except ValueError as exc:  # MuJoCo reports compile errors as ValueError
        raise ConfigError(f"scene MJCF failed to compile: {exc}") from exc
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return Scene(xml, assets, model, data, int(n_drones), af, frame, float(wall_height), occ_map, starts_arena, n_walls)


def _check_options(n_drones, frame, wall_height: float, timestep: float, floor_texture: str) -> None:
    if not isinstance(n_drones, (int, np.integer)) or n_drones < 1:
        raise ConfigError(f"n_drones must be a positive integer, got {n_drones!r}.")
    if not isinstance(frame, ArenaFrame):
        raise ConfigError(f"frame must be an ArenaFrame (the map <-> arena transform), got {frame!r}.")
    if not wall_height > 0:
        raise ConfigError(f"wall_height must be positive (arena metres), got {wall_height}.")
    if not timestep > 0:
        raise ConfigError(f"timestep must be positive, got {timestep}.")
    if floor_texture not in FLOOR_TEXTURES:
        raise ConfigError(f"floor_texture must be one of {FLOOR_TEXTURES}, got {floor_texture!r}.")


def _arena_starts(occ_map: OccupancyMap | None, n_drones: int, starts, af: Airframe, frame: ArenaFrame,
                  start_spacing: float) -> np.ndarray:
    """(n, 3) start positions in arena metres: given ones checked (shape, free cells), or the defaults."""
    rest_z = af.hull_half_height + 0.002
    if starts is None:
        hull = float(np.hypot(*af.rotor_xy[0])) + 0.03     # rotor tips plus a margin
        scale = frame.arena_scale
        starts = frame.map_to_arena(default_starts(occ_map, n_drones, start_spacing / scale, hull / scale))
    starts = np.asarray(starts, dtype=float)
    if starts.ndim != 2 or starts.shape[0] != n_drones or starts.shape[1] not in (2, 3):
        raise ConfigError(f"starts must have shape ({n_drones}, 2) or ({n_drones}, 3), got {starts.shape}.")
    if occ_map is not None:
        starts_map = frame.arena_to_map(starts[:, :2])
        free = occ_map.is_free_world(starts_map)
        if not free.all():
            raise ConfigError(f"{occ_map.name}: start points {starts_map[~free].round(3).tolist()} (map metres) are "
                              "not in free cells.")
    starts_arena = np.empty((n_drones, 3))
    starts_arena[:, :2] = starts[:, :2]
    starts_arena[:, 2] = starts[:, 2] if starts.shape[1] == 3 else rest_z
    return starts_arena


def _scene_root(airframe: str, n_drones: int, timestep: float) -> ET.Element:
    root = ET.Element("mujoco", model=f"viper_scene_{airframe}_n{n_drones}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", timestep=f"{timestep:.6g}", gravity="0 0 -9.81")
    vis = ET.SubElement(root, "visual")
    ET.SubElement(vis, "global", offwidth="640", offheight="480")
    ET.SubElement(vis, "quality", shadowsize="0", offsamples="0")
    ET.SubElement(vis, "headlight", ambient="0.4 0.4 0.4", diffuse="0.5 0.5 0.5", specular="0 0 0")
    return root


def _floor_texture_name(floor_texture: str, texture_seed: int) -> str:
    return f"floor_{floor_texture}_{texture_seed}.png"


def _add_floor(root: ET.Element, occ_map: OccupancyMap | None, starts_arena: np.ndarray, frame: ArenaFrame,
               wall_height: float, floor_margin: float, floor_texture: str, texture_seed: int,
               texture_metres: float) -> ET.Element:
    """The floor (the map, scaled, plus a margin; around the starts without a map), its material and
    the light; returns the worldbody element."""
    if occ_map is not None:
        half = 0.5 * occ_map.cell_size
        lo = frame.map_to_arena(np.array(occ_map.origin) - half)
        hi = frame.map_to_arena(np.array(occ_map.origin) + np.array(occ_map.size_m) - half)
    else:
        lo = starts_arena[:, :2].min(0) - 2.0
        hi = starts_arena[:, :2].max(0) + 2.0
    lo, hi = lo - floor_margin, hi + floor_margin
    centre, half_ext = (lo + hi) / 2, (hi - lo) / 2
    ET.SubElement(root, "statistic", center=_fmt([*centre, wall_height / 2]), extent=f"{float(half_ext.max()) * 2:.4g}")

    asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", name="floor_tex", type="2d", file=_floor_texture_name(floor_texture, texture_seed))
    ET.SubElement(asset, "material", name="floor_mat", texture="floor_tex", texuniform="true",
                  texrepeat=_fmt([1 / texture_metres, 1 / texture_metres]), specular="0", shininess="0")
    ET.SubElement(asset, "material", name="wall_mat", rgba="0.55 0.6 0.7 1", specular="0")

    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", name="top", pos=_fmt([*centre, 5.0]), dir="0 0 -1", directional="true",
                  diffuse="0.6 0.6 0.6", castshadow="false")
    ET.SubElement(world, "geom", name="floor", type="plane", pos=_fmt([*centre, 0]), size=_fmt([*half_ext, 0.1]),
                  material="floor_mat")
    return world


def _add_walls(world: ET.Element, occ_map: OccupancyMap | None, frame: ArenaFrame, wall_height: float) -> int:
    """One box per rectangle of occupied cells; returns how many."""
    if occ_map is None:
        return 0
    n_walls = 0
    cs = occ_map.cell_size
    for r0, c0, r1, c1 in wall_rectangles(~occ_map.free):
        # cell centres -> rectangle edges, map metres -> arena metres
        x0, y0 = occ_map.cell_to_world((r0, c0)) - cs / 2
        x1, y1 = occ_map.cell_to_world((r1, c1)) + cs / 2
        c = frame.map_to_arena([(x0 + x1) / 2, (y0 + y1) / 2])
        hs = frame.map_to_arena([(x1 - x0) / 2, (y1 - y0) / 2])    # half sizes scale as the positions do
        ET.SubElement(world, "geom", name=f"wall{n_walls}", type="box", pos=_fmt([*c, wall_height / 2]),
                      size=_fmt([*hs, wall_height / 2]), material="wall_mat")
        n_walls += 1
    return n_walls


def _add_drones(root: ET.Element, world: ET.Element, af: Airframe, starts_arena: np.ndarray) -> None:
    """The airframe's drone body, actuators and sensors, once per drone (renamed drone{i}), at its start."""
    template = ET.parse(af.path).getroot()
    t_body = template.find("./worldbody/body[@name='drone0']")
    t_act = template.find("actuator")
    t_sens = template.find("sensor")
    act = ET.SubElement(root, "actuator")
    sens = ET.SubElement(root, "sensor")
    for i in range(len(starts_arena)):
        b = _renamed_copy(t_body, i)
        b.set("pos", _fmt(starts_arena[i]))
        world.append(b)
        for e in t_act:
            act.append(_renamed_copy(e, i))
        for e in t_sens:
            sens.append(_renamed_copy(e, i))
