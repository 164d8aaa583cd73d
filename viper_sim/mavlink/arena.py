"""The arena frame as MAVLink vehicles read it: each vehicle's local frame in NED.

The transform itself (map <-> arena scale, each vehicle's origin and heading, its validation) is
``viper_sim.sim.arena_frame.ArenaFrame``, re-exported here; these functions only swap its local ENU axes
for the NED an autopilot calls position (NED exists only inside ``viper_sim.mavlink``).
"""

from __future__ import annotations

import numpy as np

from viper_sim.mavlink.frames import enu_to_ned, ned_to_enu
from viper_sim.sim.arena_frame import ArenaFrame


def arena_to_local_ned(frame: ArenaFrame, i: int, p_arena) -> np.ndarray:
    """Arena ENU -> vehicle i's local NED."""
    return enu_to_ned(frame.arena_to_local(i, p_arena))


def local_ned_to_arena(frame: ArenaFrame, i: int, p_ned) -> np.ndarray:
    """Vehicle i's local NED -> arena ENU."""
    return frame.local_to_arena(i, ned_to_enu(p_ned))


def map_to_local_ned(frame: ArenaFrame, i: int, p_map) -> np.ndarray:
    """Map ENU -> vehicle i's local NED."""
    return enu_to_ned(frame.map_to_local(i, p_map))


def local_ned_to_map(frame: ArenaFrame, i: int, p_ned) -> np.ndarray:
    """Vehicle i's local NED -> map ENU."""
    return frame.local_to_map(i, ned_to_enu(p_ned))


__all__ = ["ArenaFrame", "arena_to_local_ned", "local_ned_to_arena", "local_ned_to_map", "map_to_local_ned"]
