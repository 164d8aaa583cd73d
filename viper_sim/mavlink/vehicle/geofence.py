"""The geofence: a box in the vehicle's local NED frame (the GF_* parameters), which mission items,
repositions, take-offs and offboard setpoints must stay inside."""

from __future__ import annotations

import numpy as np

from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.vehicle.state import VehicleState
from viper_sim.sim.arena_frame import ArenaFrame

mavlink = mavutil.mavlink


def fence_params(occupancy_map, frame: ArenaFrame, origin_arena: np.ndarray, alt_max: float) -> dict:
    """A geofence box around the map's extent (arena metres, through ``frame``), in one vehicle's local NED
    frame."""
    width, height = occupancy_map.size_m
    x0 = occupancy_map.origin[0] - occupancy_map.cell_size / 2
    y0 = occupancy_map.origin[1] - occupancy_map.cell_size / 2
    lo, hi = frame.map_to_arena([[x0, y0], [x0 + width, y0 + height]])   # south-west and north-east corners
    east = np.array([lo[0], hi[0]]) - origin_arena[0]
    north = np.array([lo[1], hi[1]]) - origin_arena[1]
    return {"GF_N_MIN": float(north[0]), "GF_N_MAX": float(north[1]), "GF_E_MIN": float(east[0]),
            "GF_E_MAX": float(east[1]), "GF_ALT_MIN": -0.5, "GF_ALT_MAX": float(alt_max)}


def fence_violation(state: VehicleState, p_arena) -> str | None:
    """Why an arena ENU point lies outside the geofence (None: inside or fence off)."""
    if not int(state.params["GF_ENABLE"]):
        return None
    n, e, d = state.local_ned(p_arena)
    alt = -d
    P = state.params
    if not P["GF_N_MIN"] <= n <= P["GF_N_MAX"]:
        return f"north {n:.2f} m outside [{P['GF_N_MIN']:g}, {P['GF_N_MAX']:g}]"
    if not P["GF_E_MIN"] <= e <= P["GF_E_MAX"]:
        return f"east {e:.2f} m outside [{P['GF_E_MIN']:g}, {P['GF_E_MAX']:g}]"
    if not P["GF_ALT_MIN"] <= alt <= P["GF_ALT_MAX"]:
        return f"altitude {alt:.2f} m outside [{P['GF_ALT_MIN']:g}, {P['GF_ALT_MAX']:g}]"
    return None


def inside_fence(state: VehicleState, p_arena) -> bool:
    """Whether an arena ENU point is inside the geofence; a STATUSTEXT says why not."""
    why = fence_violation(state, p_arena)
    if why is not None:
        state.say(f"geofence: {why}", mavlink.MAV_SEVERITY_WARNING)
    return why is None
