"""The one place that maps the planner's 2D world onto the flying arena and each vehicle's own frame.

Three frames, all metres, all ENU (x east, y north, z up):

- **map**: the 2D map's coordinates (``OccupancyMap`` cell <-> world); z is the flying height, which is
  physical (arena metres) because the map has no vertical extent;
- **arena**: ``(x, y) = arena_scale * map (x, y)``, z the same height: where the drones really fly
  (``arena_scale`` 1 for a full-size building, e.g. 0.04 for a 100 m map flown in a 4 m lab);
- **local frame of vehicle i** (only where vehicles keep their own frames, e.g. MAVLink autopilots):
  metres from its own origin ``origins_enu[i]`` (arena ENU; where its estimator started, or a
  motion-capture frame's origin), its north axis turned ``headings_rad[i]`` clockwise from the arena's
  north (0: aligned). ``viper_sim.mavlink.arena`` reads these local frames as NED.

How the origins are found (measured at connection, or given) is the MAVLink alignment's business
(``mavlink/align.py``); this class only converts.
"""

from __future__ import annotations

import math

import numpy as np

from viper_sim.errors import ConfigError


class ArenaFrame:
    """``arena_scale`` (arena metres per map metre) and each vehicle's local origin (arena ENU) and heading."""

    def __init__(self, arena_scale: float, origins_enu=None, headings_rad=None) -> None:
        if (isinstance(arena_scale, bool) or not isinstance(arena_scale, (int, float, np.floating, np.integer))
                or not math.isfinite(arena_scale) or arena_scale <= 0):
            raise ConfigError(f"arena_scale must be a positive number (arena metres per map metre), "
                              f"got {arena_scale!r}.")
        origins = np.zeros((0, 3)) if origins_enu is None else np.asarray(origins_enu, dtype=float)
        if (origins.ndim != 2 or origins.shape[1] != 3 or (origins_enu is not None and len(origins) < 1)
                or not np.isfinite(origins).all()):
            raise ConfigError(f"arena origins must be a finite (n, 3) array of arena ENU metres, got shape "
                              f"{origins.shape}.")
        headings = np.zeros(len(origins)) if headings_rad is None else np.asarray(headings_rad, dtype=float)
        if headings.shape != (len(origins),) or not np.isfinite(headings).all():
            raise ConfigError(f"arena headings must be {len(origins)} finite angles (rad), got {headings_rad!r}.")
        self.arena_scale = float(arena_scale)
        self.origins_enu = origins.copy()
        self.origins_enu.setflags(write=False)
        self.headings_rad = headings.copy()
        self.headings_rad.setflags(write=False)
        # local ENU -> arena ENU: a turn by -heading about z (heading is clockwise, ENU angles are not)
        c, s_ = np.cos(-headings), np.sin(-headings)
        self._rot = np.zeros((len(origins), 3, 3))
        self._rot[:, 0, 0], self._rot[:, 0, 1], self._rot[:, 1, 0], self._rot[:, 1, 1] = c, -s_, s_, c
        self._rot[:, 2, 2] = 1.0

    @property
    def n(self) -> int:
        """How many vehicle frames it holds (0 for a frame that only scales)."""
        return len(self.origins_enu)

    # map <-> arena
    def map_to_arena(self, p_map) -> np.ndarray:
        """(..., 2|3) map -> arena (x, y scaled; z, the height, is not)."""
        p = np.array(p_map, dtype=float)
        p[..., :2] *= self.arena_scale
        return p

    def arena_to_map(self, p_arena) -> np.ndarray:
        """(..., 2|3) arena -> map (x, y divided by the scale; z kept)."""
        p = np.array(p_arena, dtype=float)
        p[..., :2] /= self.arena_scale
        return p

    # arena <-> local frame of vehicle i (ENU axes turned by its heading)
    def arena_to_local(self, i: int, p_arena) -> np.ndarray:
        return (np.asarray(p_arena, dtype=float) - self.origins_enu[i]) @ self._rot[i]

    def local_to_arena(self, i: int, p_local) -> np.ndarray:
        return self.origins_enu[i] + np.asarray(p_local, dtype=float) @ self._rot[i].T

    # map <-> local frame of vehicle i
    def map_to_local(self, i: int, p_map) -> np.ndarray:
        return self.arena_to_local(i, self.map_to_arena(p_map))

    def local_to_map(self, i: int, p_local) -> np.ndarray:
        return self.arena_to_map(self.local_to_arena(i, p_local))

    def __repr__(self) -> str:
        turned = f", headings_rad={self.headings_rad.round(4).tolist()}" if self.headings_rad.any() else ""
        origins = f", origins_enu={self.origins_enu.round(3).tolist()}" if self.n else ""
        return f"ArenaFrame(arena_scale={self.arena_scale:g}{origins}{turned})"

    def to_dict(self) -> dict:
        """The transform as a report records it: the scale, each vehicle's local origin and heading."""
        return {"arena_scale": self.arena_scale, "origins_arena_enu_m": self.origins_enu.round(4).tolist(),
                "headings_deg": np.degrees(self.headings_rad).round(3).tolist(),
                "meaning": "arena ENU = origin + R(heading) * ENU(local NED); map (x, y) = arena (x, y) / scale"}


__all__ = ["ArenaFrame"]
