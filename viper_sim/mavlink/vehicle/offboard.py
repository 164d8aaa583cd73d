"""Offboard: SET_POSITION_TARGET_LOCAL_NED setpoints, flown in OFFBOARD (PX4) or GUIDED (ArduPilot),
and PX4's loss failsafe: no setpoint for COM_OF_LOSS_T seconds, and the vehicle holds.

The stream's gaps are measured on the slower of two clocks, the simulation's and the wall's. A real
vehicle has one clock; a simulated one run faster than real time (``speed="max"`` runs at 20 to 50 x)
would otherwise hold whenever its ground station, which keeps wall time, is not scheduled for a few
tens of milliseconds on a loaded computer: a failsafe of the test's speed, not of the ground's
silence. Slower than real time, the simulation's clock is the slower one, as with PX4 in lockstep.
"""

from __future__ import annotations

import math
import time

import numpy as np

from viper_sim.mavlink import px4
from viper_sim.mavlink.frames import ned_to_enu
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.vehicle.geofence import inside_fence
from viper_sim.mavlink.vehicle.state import VehicleState

mavlink = mavutil.mavlink

OFFBOARD_MIN_GAP_S = 0.5   # setpoints at least 2 Hz before OFFBOARD is accepted
POSITION_MASK_IGNORE = 0b111      # SET_POSITION_TARGET type_mask bits: x, y, z ignored
VELOCITY_MASK_IGNORE = 0b111000   # vx, vy, vz ignored
YAW_IGNORE = 1 << 10


def setpoints_streaming(state: VehicleState) -> bool:
    """Whether setpoints stream (two, at most OFFBOARD_MIN_GAP_S apart, the last that recent, on the slower
    clock): PX4's condition for OFFBOARD."""
    def within(times, now: float) -> bool:
        return len(times) == 2 and now - times[-1] <= OFFBOARD_MIN_GAP_S and times[-1] - times[-2] <= OFFBOARD_MIN_GAP_S

    return within(state.setpoint_times, state.model.time) or within(state.setpoint_wall_times, time.monotonic())


class Offboard:
    """Takes setpoints in; flies them, once per tick, while the vehicle is in OFFBOARD / GUIDED."""

    def __init__(self, state: VehicleState) -> None:
        self.state = state

    def handlers(self) -> dict:
        return {"SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned}

    def _on_set_position_target_local_ned(self, link, msg) -> None:
        s = self.state
        if s.ardupilot and s.mode != px4.OFFBOARD:
            return   # ArduPilot takes setpoints in GUIDED only
        if msg.coordinate_frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                                        mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            return
        mask = msg.type_mask
        position = None if mask & POSITION_MASK_IGNORE == POSITION_MASK_IGNORE else np.array([msg.x, msg.y, msg.z])
        velocity = None if mask & VELOCITY_MASK_IGNORE == VELOCITY_MASK_IGNORE else np.array([msg.vx, msg.vy, msg.vz])
        if position is None and velocity is None:
            return
        if position is not None and not np.isfinite(position).all():
            return
        if velocity is not None and not np.isfinite(velocity).all():
            velocity = None
            if position is None:
                return
        if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED and position is not None:
            position = s.local_ned(s.position()) + position
        yaw = None if mask & YAW_IGNORE or not math.isfinite(msg.yaw) else float(msg.yaw)
        if position is not None:
            target = s.arena_from_ned(position)
            if not inside_fence(s, target):
                return  # refused: the vehicle keeps its previous setpoint
        s.setpoint = (position, velocity, yaw)
        s.setpoint_times.append(s.model.time)
        s.setpoint_wall_times.append(time.monotonic())

    def fly(self) -> None:
        """One tick in OFFBOARD (GUIDED for ArduPilot)."""
        s = self.state
        if s.ardupilot and s.setpoint is None:
            s.fly_to(s.target)   # GUIDED without a setpoint yet: hold
            return
        # PX4 holds when the setpoints stop; ArduPilot's GUIDED keeps the last one (no loss failsafe)
        loss_s = s.params["COM_OF_LOSS_T"]   # silent that long on both clocks (the module docstring)
        lost = not s.setpoint_times or (s.model.time - s.setpoint_times[-1] > loss_s
                                        and time.monotonic() - s.setpoint_wall_times[-1] > loss_s)
        if not s.ardupilot and lost:
            s.mode = px4.HOLD
            s.target = s.position().copy() if s.in_air() else s.target
            s.fly_to(s.target)
            s.say("offboard setpoints lost: HOLD (failsafe)", mavlink.MAV_SEVERITY_CRITICAL)
            return
        self._follow_setpoint()

    def _follow_setpoint(self) -> None:
        """Fly the latest offboard / GUIDED setpoint: the stream drives the model directly."""
        s = self.state
        position, velocity, yaw = s.setpoint
        s.flying = None
        if position is not None:
            s.target = s.arena_from_ned(position)
            s.model.set_position_target(s.index, s.target, s.params["MPC_XY_CRUISE"] * 2,
                                        s.params["MPC_Z_VEL_MAX_UP"], None if yaw is None else math.pi / 2 - yaw)
        else:
            s.model.set_velocity_target(s.index, ned_to_enu(velocity), None if yaw is None else math.pi / 2 - yaw)
            s.target = s.position().copy()
