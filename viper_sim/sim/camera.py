"""Downward camera rendered offscreen with ``mujoco.Renderer`` (64 x 64 at 100 Hz by default).

Headless rendering: ``viper_sim/__init__.py`` sets ``MUJOCO_GL=egl`` when no display is
set and the variable is unset, before anything imports mujoco (the backend is chosen at
import time). Rendering cost is dominated by multisampling and shadows; with
``fast=True`` (the default) this camera turns both off in the model's visual settings,
which only affect rendering.
"""

from __future__ import annotations

import mujoco
import numpy as np

from viper_sim.errors import ConfigError


def relative_rotation(model: mujoco.MjModel, site: str, camera: str) -> np.ndarray:
    """Rotation taking camera-frame vectors into the site (IMU) frame; both rigid on one drone."""
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if sid < 0 or cid < 0:
        raise ConfigError(f"the MuJoCo model needs site {site!r} and camera {camera!r} for the flow sensor.")
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)  # cam_xmat is filled by mj_camlight, part of forward
    r_ws = d.site_xmat[sid].reshape(3, 3)
    r_wc = d.cam_xmat[cid].reshape(3, 3)
    return r_ws.T @ r_wc


class DownwardCamera:
    """Renders one named camera into grey uint8 frames."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, camera: str, width: int = 64,
                 height: int = 64, rate_hz: float = 100.0, fast: bool = True):
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.cam_id < 0:
            raise ConfigError(f"the MuJoCo model has no camera named {camera!r}.")
        if width < 16 or height < 16:
            raise ConfigError(f"camera frames must be at least 16 x 16 px, got {width} x {height}.")
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ConfigError(f"camera {width} x {height} exceeds the model's offscreen buffer "
                              f"{model.vis.global_.offwidth} x {model.vis.global_.offheight}.")
        if fast:
            model.vis.quality.offsamples = 0
            model.vis.quality.shadowsize = 0
        self.model, self.data, self.name = model, data, camera
        self.width, self.height, self.rate_hz = width, height, rate_hz
        self.fovy_deg = float(model.cam_fovy[self.cam_id])
        try:
            self.renderer = mujoco.Renderer(model, height, width)
        except mujoco.FatalError as exc:
            raise ConfigError(f"cannot open an offscreen OpenGL context for camera {camera!r} ({exc}); "
                              "without a display set MUJOCO_GL=egl (or import viper_sim before mujoco).") from exc

    @classmethod
    def for_drone(cls, model, data, i: int, **kw) -> "DownwardCamera":
        return cls(model, data, f"down_cam{i}", **kw)

    def render_rgb(self) -> np.ndarray:
        self.renderer.update_scene(self.data, camera=self.cam_id)
        return self.renderer.render()

    def render_gray(self) -> np.ndarray:
        rgb = self.render_rgb()
        # integer luma (ITU-R 601 weights), cheaper than a float conversion per frame
        return ((rgb[..., 0].astype(np.uint16) * 77 + rgb[..., 1].astype(np.uint16) * 150
                 + rgb[..., 2].astype(np.uint16) * 29) >> 8).astype(np.uint8)

    def close(self) -> None:
        self.renderer.close()
