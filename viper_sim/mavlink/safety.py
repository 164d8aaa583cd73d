"""Safety checks before anything is sent to a vehicle: the whole plan passes, or nothing flies.

Rules, per agent and waypoint (map ENU in, distances measured in arena metres):

1. inside the arena: the waypoint lies on the map;
2. not in a wall: its cell is free;
3. clear of walls: at least ``margin_m`` from every occupied cell (and from the map's edge);
4. altitude: ``alt_min_m <= z <= alt_max_m``;
5. no straight segment (from the agent's current position, then waypoint to waypoint) through
   a wall, nor closer to one than the margin (or than its own end points already are: a
   vehicle that starts near a wall may leave it).

Distances are exact: point or segment to each occupied cell's square, not samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from viper_sim.errors import ConfigError, PlanRefused
from viper_sim.typed_config import Checked, bounds


@dataclass(frozen=True)
class SafetyLimits(Checked):
    """Margins a plan must keep: wall clearance (arena metres) and the altitude band (arena metres)."""

    WHAT = "safety"

    margin_m: float = field(default=0.05, metadata=bounds(0.0, 100.0, doc="clearance from walls, arena metres"))
    alt_min_m: float = field(default=0.1, metadata=bounds(0.0, 1000.0, doc="lowest waypoint height, m"))
    alt_max_m: float = field(default=2.0, metadata=bounds(0.0, 1000.0, doc="highest waypoint height, m"))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.alt_min_m > self.alt_max_m:
            raise ConfigError(f"safety.alt_min_m ({self.alt_min_m:g}) must not exceed safety.alt_max_m "
                              f"({self.alt_max_m:g}).")


def _segment_box_distance(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance from segment a-b (2,) to each axis-aligned box [lo, hi] ((m, 2) each); 0 where they touch."""
    d = b - a
    # Liang-Barsky: does the segment enter the box?
    t0, t1 = np.zeros(len(lo)), np.ones(len(lo))
    hit = np.ones(len(lo), dtype=bool)
    for k in range(2):
        if abs(d[k]) < 1e-15:
            hit &= (a[k] >= lo[:, k]) & (a[k] <= hi[:, k])
            continue
        ta, tb = (lo[:, k] - a[k]) / d[k], (hi[:, k] - a[k]) / d[k]
        t0 = np.maximum(t0, np.minimum(ta, tb))
        t1 = np.minimum(t1, np.maximum(ta, tb))
    hit &= t0 <= t1

    def point_to_box(p):
        gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        return np.hypot(gap[:, 0], gap[:, 1])

    best = np.minimum(point_to_box(a), point_to_box(b))
    seg_len2 = float(d @ d)
    for corner in (lo, hi, np.column_stack([lo[:, 0], hi[:, 1]]), np.column_stack([hi[:, 0], lo[:, 1]])):
        if seg_len2 > 0:
            t = np.clip(((corner - a) @ d) / seg_len2, 0.0, 1.0)
            nearest = a + t[:, None] * d
        else:
            nearest = np.broadcast_to(a, corner.shape)
        best = np.minimum(best, np.hypot(*(corner - nearest).T))
    return np.where(hit, 0.0, best)


class _Walls:
    """Occupied cells (the map's edge counts as wall) as squares in map metres, for exact clearances."""

    def __init__(self, occupancy_map, reach_map_m: float) -> None:
        self.map = occupancy_map
        h = occupancy_map.cell_size
        self.pad = int(math.ceil(reach_map_m / h)) + 2
        self.occupied = np.pad(occupancy_map.cells != 0, self.pad, constant_values=True)
        self.reach = reach_map_m

    def nearest(self, a) -> tuple[float, tuple[int, int] | None]:
        """(distance in map metres, (row, col) of the nearest occupied cell; row or col -1 / rows: the map's edge)
        from point a, looking as far as the reach; (inf, None) when no wall is that close."""
        a = np.asarray(a, dtype=float)[:2]
        m, h, pad = self.map, self.map.cell_size, self.pad
        rc_lo, rc_hi = m.world_to_cell(a - self.reach - h) + pad, m.world_to_cell(a + self.reach + h) + pad
        rows, cols = self.occupied.shape
        r0, r1 = max(int(rc_lo[0]), 0), min(int(rc_hi[0]) + 1, rows)
        c0, c1 = max(int(rc_lo[1]), 0), min(int(rc_hi[1]) + 1, cols)
        window = np.argwhere(self.occupied[r0:r1, c0:c1]) + [r0 - pad, c0 - pad] if r0 < r1 and c0 < c1 else []
        if len(window) == 0:
            return math.inf, None
        centres = m.cell_to_world(window)
        d = _segment_box_distance(a, a, centres - h / 2, centres + h / 2)
        k = int(np.argmin(d))
        return float(d[k]), (int(window[k][0]), int(window[k][1]))

    def clearance(self, a, b=None) -> float:
        """Smallest distance (map metres) from point a, or segment a-b, to a wall; 0 inside one.
        Walls further than the reach given at construction are not looked at (the answer is then >= reach)."""
        a = np.asarray(a, dtype=float)[:2]
        b = a if b is None else np.asarray(b, dtype=float)[:2]
        m, h, pad = self.map, self.map.cell_size, self.pad
        lo_xy, hi_xy = np.minimum(a, b) - self.reach - h, np.maximum(a, b) + self.reach + h
        rc_lo, rc_hi = m.world_to_cell(lo_xy) + pad, m.world_to_cell(hi_xy) + pad
        rows, cols = self.occupied.shape
        r0, r1 = max(int(rc_lo[0]), 0), min(int(rc_hi[0]) + 1, rows)
        c0, c1 = max(int(rc_lo[1]), 0), min(int(rc_hi[1]) + 1, cols)
        if r0 >= r1 or c0 >= c1:  # wholly beyond the padded map: outside the arena
            return 0.0
        window = np.argwhere(self.occupied[r0:r1, c0:c1]) + [r0 - pad, c0 - pad]
        if len(window) == 0:
            return math.inf
        centres = m.cell_to_world(window)
        return float(_segment_box_distance(a, b, centres - h / 2, centres + h / 2).min())


def airframe_radius_m(airframe: str) -> float:
    """How far a drone reaches from its centre: rotor axis plus propeller radius (3 cm when unknown)."""
    from viper_sim.sim.airframe import load_airframe
    from viper_sim.sim.multirotor import ROTOR_RADIUS

    return float(np.hypot(*load_airframe(airframe).rotor_xy[0])) + ROTOR_RADIUS.get(airframe, 0.03)


def wall_name(occupancy_map, cell: tuple[int, int] | None) -> str:
    if cell is None:
        return "no wall"
    r, c = cell
    if not (0 <= r < occupancy_map.rows and 0 <= c < occupancy_map.cols):
        return "the map's edge"
    return f"the wall at cell row {r}, col {c}"


def check_fits(occupancy_map, points_map_xy, arena_scale: float, airframe: str, margin_m: float, who: str = "agent",
               what: str = "start", ends_map_xy=None) -> None:
    """ConfigError, naming the drone and the wall, unless every point (or, with ``ends_map_xy``, every straight
    segment from a point to its end) is ``airframe radius + margin_m`` (arena metres) clear of the walls."""
    need = airframe_radius_m(airframe) + margin_m
    walls = _Walls(occupancy_map, need / arena_scale)
    points = np.asarray(points_map_xy, dtype=float)
    ends = points if ends_map_xy is None else np.asarray(ends_map_xy, dtype=float)
    for i, (p, q) in enumerate(zip(points, ends)):
        dist = walls.clearance(p, q)
        if dist * arena_scale < need - 1e-9:
            # the wall named is the one nearest the segment's closest point (sampled finely enough to find it)
            samples = p + np.linspace(0.0, 1.0, 64)[:, None] * (q - p)
            dist_at, cell = min((walls.nearest(x) for x in samples), key=lambda t: t[0])
            where = (f"at map ({p[0]:.2f}, {p[1]:.2f}) m" if ends_map_xy is None else
                     f"from map ({p[0]:.2f}, {p[1]:.2f}) to ({q[0]:.2f}, {q[1]:.2f}) m")
            raise ConfigError(f"{who} {i}'s {what} {where} is {dist * arena_scale:.3f} m (arena) from "
                              f"{wall_name(occupancy_map, cell)}; a {airframe} needs {need:.3f} m (its rotor "
                              f"tips{f' and the {margin_m:g} m margin' if margin_m else ''}) at arena scale "
                              f"{arena_scale:g}.")


def _refuse(agent: int, k: int, p, rule: str) -> PlanRefused:
    where = "the start position" if k < 0 else f"waypoint {k}"
    return PlanRefused(f"plan refused: agent {agent}, {where} at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) map m: {rule}.")


def as_plan(plan, n_agents: int | None) -> list[np.ndarray]:
    if isinstance(plan, np.ndarray) and plan.ndim == 2:
        plan = [plan[i:i + 1] for i in range(len(plan))]  # one waypoint per agent
    if not isinstance(plan, (list, tuple)) or len(plan) == 0:
        raise PlanRefused("plan refused: a plan must be a list with one (k, 3) array of map-ENU waypoints per agent.")
    if n_agents is not None and len(plan) != n_agents:
        raise PlanRefused(f"plan refused: it has {len(plan)} agents, the arena frame has {n_agents} vehicles.")
    out = []
    for i, wps in enumerate(plan):
        w = np.asarray(wps, dtype=float)
        if w.ndim == 1:
            w = w[None, :]
        if w.ndim != 2 or w.shape[1] != 3 or len(w) == 0:
            raise PlanRefused(f"plan refused: agent {i}'s waypoints must be a (k, 3) array with k >= 1, got shape "
                              f"{w.shape}.")
        bad = np.flatnonzero(~np.isfinite(w).all(axis=1))
        if len(bad):
            raise PlanRefused(f"plan refused: agent {i}, waypoint {bad[0]} is not a finite point: "
                              f"{w[bad[0]].tolist()}.")
        out.append(w)
    return out


def check_plan(plan, occupancy_map, frame, limits: SafetyLimits, starts_map_enu=None) -> list[np.ndarray]:
    """Refuse (PlanRefused, one sentence naming agent, waypoint and rule) or return the plan as arrays.

    plan: a list per agent of (k, 3) map-ENU waypoints (an (n, 3) array: one waypoint each).
    starts_map_enu: (n, 3) current positions; when given, the first segment starts there.
    """
    waypoints = as_plan(plan, None if frame is None else frame.n)
    arena_scale = 1.0 if frame is None else frame.arena_scale
    margin_map = limits.margin_m / arena_scale
    walls = _Walls(occupancy_map, margin_map)
    starts = None if starts_map_enu is None else np.asarray(starts_map_enu, dtype=float)
    for i, w in enumerate(waypoints):
        for k, p in enumerate(w):
            if not occupancy_map.in_bounds(occupancy_map.world_to_cell(p[:2])):
                raise _refuse(i, k, p, "outside the arena (off the map)")
            if not occupancy_map.is_free_world(p[:2]):
                r, c = occupancy_map.world_to_cell(p[:2])
                raise _refuse(i, k, p, f"inside a wall (cell row {r}, col {c})")
            clear = walls.clearance(p)
            if clear < margin_map:
                raise _refuse(i, k, p, f"{clear * arena_scale:.3f} m from a wall, closer than the margin "
                                       f"{limits.margin_m:g} m")
            if not limits.alt_min_m <= p[2] <= limits.alt_max_m:
                raise _refuse(i, k, p, f"altitude {p[2]:.2f} m outside [{limits.alt_min_m:g}, {limits.alt_max_m:g}] m")
        points = w if starts is None else np.vstack([starts[i][None, :3], w])
        first = 0 if starts is None else -1
        for k in range(1, len(points)):
            a, b = points[k - 1], points[k]
            needed = min(margin_map, walls.clearance(a), walls.clearance(b))
            clear = walls.clearance(a, b)
            if clear <= 0.0:
                raise _refuse(i, k + first, b, f"the straight segment from ({a[0]:.2f}, {a[1]:.2f}) passes "
                                               "through a wall")
            if clear < needed - 1e-9:
                raise _refuse(i, k + first, b, f"the straight segment from ({a[0]:.2f}, {a[1]:.2f}) passes "
                                               f"{clear * arena_scale:.3f} m from a wall, closer than the margin "
                                               f"{limits.margin_m:g} m")
    return waypoints


__all__ = ["SafetyLimits", "airframe_radius_m", "as_plan", "check_fits", "check_plan", "wall_name"]
