"""A picture of a map: free white, obstacle black, start as a red square; north up.

Episode frames (agents, belief, frontiers) live in viper_sim.viz; this one only
shows the map itself, e.g. for ``viper-sim maps show``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

from viper_sim.errors import ConfigError
from viper_sim.io_atomic import atomic_path
from viper_sim.maps.occupancy import FREE, OccupancyMap

FREE_RGB = (255, 255, 255)
OBSTACLE_RGB = (0, 0, 0)
START_RGB = (220, 30, 30)
START_SIZE_M = 2.0  # edge of the start square in metres (at least 3 px)


def map_image(occ_map: OccupancyMap, scale: int = 2) -> np.ndarray:
    """RGB uint8 (rows*scale, cols*scale, 3), top row = north edge."""
    if int(scale) != scale or scale < 1:
        raise ConfigError(f"scale must be a positive integer (pixels per cell), got {scale!r}.")
    scale = int(scale)
    rgb = np.empty((occ_map.rows, occ_map.cols, 3), dtype=np.uint8)
    rgb[:] = OBSTACLE_RGB
    rgb[occ_map.cells == FREE] = FREE_RGB
    img = np.repeat(np.repeat(rgb[::-1], scale, axis=0), scale, axis=1)
    if occ_map.start is not None:
        r, c = occ_map.start
        half = max(1, int(round(START_SIZE_M / occ_map.cell_size * scale / 2)))
        y = (occ_map.rows - 1 - r) * scale + scale // 2  # image row of the start cell centre
        x = c * scale + scale // 2
        img[max(y - half, 0) : y + half + 1, max(x - half, 0) : x + half + 1] = START_RGB
    return img


def render_map_png(occ_map: OccupancyMap, path: str | os.PathLike, scale: int = 2) -> Path:
    """Write the picture of a map as PNG (``scale`` pixels per cell), atomically; returns the path."""
    path = Path(path)
    img = Image.fromarray(map_image(occ_map, scale))
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")
    return path
