"""Where each vehicle really is: the team's local frames put in the mission's map frame at connection.

A vehicle's autopilot reports positions in its own local NED frame (LOCAL_POSITION_NED) and,
when it has one, the geodetic point of its home (HOME_POSITION: latitude, longitude, altitude,
and where home lies in the local frame). Three ways to tie those frames to the map
(``vehicles.align`` in a mission file):

- ``starts``: the mission names each vehicle's start; the arena is tied to a geodetic point
  (``geodetic_origin``: arena ENU (0, 0, 0); the simulated vehicles' default, PX4 SITL's home)
  and each vehicle's home is measured against it. A vehicle standing more than
  ``tolerance_m`` (arena metres) from its start is refused, in one sentence naming the
  vehicle and the distance.
- ``vehicles``: the same measurement, but the team starts where the vehicles stand (the
  caller snaps those points to viewpoints); a vehicle in a wall or off the map is refused.
- ``origin``: a motion-capture or lighthouse frame: every vehicle's local frame is the arena
  frame, whose origin lies at ``origin_map_xy`` (map metres) with its north axis turned
  ``origin_heading_deg`` clockwise from the map's north. No geodetic point is needed.

The outcome is an :class:`~viper_sim.mavlink.arena.ArenaFrame` (each vehicle's local origin and
heading in arena ENU) and a record of what was measured, for the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from viper_sim.errors import ConfigError, PlanRefused
from viper_sim.mavlink.arena import ArenaFrame, local_ned_to_map
from viper_sim.mavlink.choices import ALIGN_METHODS, AlignMethod
from viper_sim.mavlink.frames import GeodeticHome, ned_to_enu


@dataclass(frozen=True)
class Alignment:
    """How the hand-off ties the vehicles' frames to the map (see the module docstring)."""

    method: AlignMethod = "starts"
    tolerance_m: float = 0.3                      # starts: the largest distance (arena m) from a vehicle to its start
    geodetic_origin: GeodeticHome = field(default_factory=GeodeticHome)   # starts, vehicles: arena (0, 0, 0)
    origin_map_xy: tuple[float, float] | None = None   # origin: the arena frame's origin on the map (map metres)
    origin_heading_deg: float = 0.0               # origin: its north axis, degrees clockwise from the map's north

    def __post_init__(self) -> None:
        if self.method not in ALIGN_METHODS:
            raise ConfigError(f"vehicles.align must be one of {', '.join(ALIGN_METHODS)}, got {self.method!r}.")
        t = self.tolerance_m
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t <= 0:
            raise ConfigError(f"vehicles.align_tolerance_m must be a positive number of arena metres, got {t!r}.")
        if self.method == "origin":
            xy = self.origin_map_xy
            if xy is None or len(xy) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in xy):
                raise ConfigError("vehicles.align: origin needs vehicles.origin_xy, the arena frame's origin as "
                                  f"[x, y] map metres, got {xy!r}.")
        if not math.isfinite(self.origin_heading_deg):
            raise ConfigError(f"vehicles.origin_heading_deg must be a finite angle, got {self.origin_heading_deg!r}.")


@dataclass(frozen=True)
class VehicleFix:
    """What one vehicle said at connection: its home (geodetic, None when it has none) and local positions."""

    home_geodetic: tuple[float, float, float] | None   # lat deg, lon deg, alt m AMSL
    home_local_ned: np.ndarray                          # where home lies in its local frame
    position_ned: np.ndarray                            # LOCAL_POSITION_NED now


@dataclass
class AlignedTeam:
    """The frame the team flies in, and what was measured to get it (``to_dict`` goes into the report)."""

    method: str
    frame: ArenaFrame
    measured_map: np.ndarray          # (n, 3) where each vehicle stands, map ENU (z: height, arena metres)
    offsets_m: np.ndarray | None      # (n,) arena metres from each vehicle to its start (None: no start given)
    names: list[str]

    def to_dict(self) -> dict:
        out = {"method": self.method, **self.frame.to_dict(),
               "measured_map_xy": self.measured_map[:, :2].round(4).tolist()}
        if self.offsets_m is not None:
            out["offsets_to_starts_m"] = self.offsets_m.round(4).tolist()
            out["max_offset_m"] = round(float(self.offsets_m.max()), 4)
        return out


def has_geodetic_home(fix: VehicleFix) -> bool:
    """PX4 and ArduPilot report lat = lon = 0 when no global origin is set (indoors, no GPS)."""
    return fix.home_geodetic is not None and not (fix.home_geodetic[0] == 0 and fix.home_geodetic[1] == 0)


def locate(fixes: list[VehicleFix], alignment: Alignment, arena_scale: float, names: list[str]) -> ArenaFrame:
    """Each vehicle's local origin and heading in arena ENU, from what it reported."""
    n = len(fixes)
    if alignment.method == "origin":
        ox, oy = ArenaFrame(arena_scale).map_to_arena(np.asarray(alignment.origin_map_xy, dtype=float))
        return ArenaFrame(arena_scale, np.tile([ox, oy, 0.0], (n, 1)),
                          np.full(n, math.radians(alignment.origin_heading_deg)))
    origins = np.zeros((n, 3))
    for i, fix in enumerate(fixes):
        if not has_geodetic_home(fix):
            raise PlanRefused(f"align {alignment.method}: {names[i]} reports no geodetic home (HOME_POSITION "
                              "latitude and longitude 0), so where it stands cannot be measured; use vehicles.align: "
                              "origin with a motion-capture frame, or set the vehicle's global origin.")
        home_arena = alignment.geodetic_origin.geodetic_to_enu(*fix.home_geodetic)
        origins[i] = home_arena - ned_to_enu(fix.home_local_ned)   # the local origin: home minus home's offset
    return ArenaFrame(arena_scale, origins)


def align_team(fixes: list[VehicleFix], alignment: Alignment, arena_scale: float, occupancy_map, names: list[str],
               starts_map_xy=None) -> AlignedTeam:
    """Measure where the vehicles stand and check it against the method's rule; PlanRefused (one sentence) if not.

    starts_map_xy: (n, 2) the mission's starts (map metres); needed by ``starts``, used for the
    recorded offsets by the others.
    """
    frame = locate(fixes, alignment, arena_scale, names)
    measured = np.array([local_ned_to_map(frame, i, f.position_ned) for i, f in enumerate(fixes)])
    for i, p in enumerate(measured):
        rc = occupancy_map.world_to_cell(p[:2])
        a = frame.map_to_arena(p)
        where = f"{names[i]} stands at map ({p[0]:.2f}, {p[1]:.2f}) m (arena ({a[0]:.2f}, {a[1]:.2f}) m)"
        if not occupancy_map.in_bounds(rc):
            raise PlanRefused(f"align {alignment.method}: {where}, off the map {occupancy_map.name}.")
        if not occupancy_map.is_free_world(p[:2]):
            raise PlanRefused(f"align {alignment.method}: {where}, inside a wall (cell row {int(rc[0])}, "
                              f"col {int(rc[1])}).")
    offsets = None
    if starts_map_xy is not None:
        starts = np.asarray(starts_map_xy, dtype=float)[:, :2]
        offsets = np.linalg.norm(measured[:, :2] - starts, axis=1) * arena_scale
        if alignment.method == "starts":
            worst = int(np.argmax(offsets))
            if offsets[worst] > alignment.tolerance_m:
                s, p = frame.map_to_arena(starts[worst]), frame.map_to_arena(measured[worst, :2])
                raise PlanRefused(f"align starts: {names[worst]} stands {offsets[worst]:.2f} m from its start (arena "
                                  f"({p[0]:.2f}, {p[1]:.2f}) m, start ({s[0]:.2f}, {s[1]:.2f}) m), more than "
                                  f"vehicles.align_tolerance_m = {alignment.tolerance_m:g} m; move it there (simulated "
                                  "ones: viper-sim vehicle --mission FILE), or use vehicles.align: vehicles to start "
                                  "where the vehicles stand.")
    elif alignment.method == "starts":
        raise ConfigError("align starts needs the mission's starts (map metres), one per vehicle.")
    return AlignedTeam(alignment.method, frame, measured, offsets, list(names))


__all__ = ["ALIGN_METHODS", "AlignedTeam", "Alignment", "VehicleFix", "align_team", "has_geodetic_home", "locate"]
