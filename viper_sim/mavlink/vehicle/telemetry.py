"""Telemetry: what a vehicle sends at its intervals (simulation time) or when asked (REQUEST_MESSAGE),
and TIMESYNC."""

from __future__ import annotations

import math

import numpy as np

from viper_sim.mavlink import ardupilot, px4
from viper_sim.mavlink.frames import euler_ned_frd_of_enu_flu
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.vehicle.state import VehicleState

mavlink = mavutil.mavlink

# PX4 modes (the vehicle's own) as ArduCopter reports them; GUIDED is the setpoint mode, held after a take-off
AS_ARDUPILOT = {px4.OFFBOARD: ardupilot.GUIDED, px4.TAKEOFF: ardupilot.GUIDED, px4.MISSION: ardupilot.AUTO,
                px4.HOLD: ardupilot.LOITER, px4.POSCTL: ardupilot.LOITER, px4.LAND: ardupilot.LAND,
                px4.RTL: ardupilot.RTL}
# SYS_STATUS sensor bits that a ground station reads before it calls a vehicle healthy (MAVSDK's health
# checks: gyro, accel, mag calibration; local position from flow or vision; global position; pre-arm check)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 official: the protocol behaviour imitated


class Telemetry:
    """The messages a vehicle sends, each built from the state when it is sent."""

    def __init__(self, state: VehicleState) -> None:
        self.state = state
        self.builders = {   # message id -> fn(mav) that sends it
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda mav: mav.extended_sys_state_send(
                mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state()),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target,
        }

    def handlers(self) -> dict:
        return {"TIMESYNC": self._on_timesync, "HEARTBEAT": self._on_heartbeat}

    def send_due(self) -> None:
        """Every message whose interval has come round (simulation time)."""
        s = self.state
        t = s.model.time
        for msg_id, interval in s.intervals.items():
            if interval <= 0 or t + 1e-9 < s.next_due[msg_id]:
                continue
            due = s.next_due[msg_id] + interval
            s.next_due[msg_id] = due if due > t else t + interval
            self.send_message(msg_id)

    def send_message(self, msg_id: int, link=None) -> bool:
        """Send one message by id (telemetry, or REQUEST_MESSAGE); False when this vehicle has no such message."""
        builder = self.builders.get(msg_id)
        if builder is None:
            return False
        if link is None:
            self.state.send_all(builder)
        else:
            self.state.send(link, builder)
        return True

    def mode_name(self) -> str:
        if self.state.ardupilot:
            return ardupilot.mode_name(AS_ARDUPILOT.get(self.state.mode, ardupilot.LOITER))
        return px4.mode_name(self.state.mode)

    def landed_state(self) -> int:
        s = self.state
        if not s.in_air():
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if s.mode == px4.LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        if s.mode == px4.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _heartbeat(self, mav) -> None:
        s = self.state
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED \
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if s.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
        if s.model.crashed[s.index]:
            state = mavlink.MAV_STATE_CRITICAL
        if s.ardupilot:
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                               AS_ARDUPILOT.get(s.mode, ardupilot.LOITER), state)
            return
        mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, s.mode, state)

    def _sys_status(self, mav) -> None:
        s = self.state
        voltage = int(1000 * s.fleet.cells * (3.5 + 0.7 * s.battery))
        mav.sys_status_send(SENSORS, SENSORS, SENSORS, 100, voltage, 500 if s.armed else 50,
                            int(round(100 * s.battery)), 0, 0, 0, 0, 0, 0)

    # the telemetry builders run for every message sent: plain float arithmetic on the fleet's rows
    # (fleet._rows: position, velocity, quaternion, body rates as lists) rather than small numpy calls
    def _attitude(self, mav) -> None:
        s = self.state
        _, _, q, (p, q_rate, r) = s.fleet._rows[s.index]
        roll, pitch, yaw = euler_ned_frd_of_enu_flu(q)
        mav.attitude_send(s.time_boot_ms(), roll, pitch, yaw, p, -q_rate, -r)   # FLU -> FRD rates

    def _local_position(self, mav) -> None:
        s = self.state
        (x, y, z), (vx, vy, vz), _, _ = s.fleet._rows[s.index]
        ox, oy, oz = s.origin_xyz
        mav.local_position_ned_send(s.time_boot_ms(), y - oy, x - ox, oz - z, vy, vx, -vz)   # ENU -> NED

    def _global_position(self, mav) -> None:
        s = self.state
        position, (ve, vn, vu), q, _ = s.fleet._rows[s.index]
        lat, lon, alt = s.fleet.home.enu_to_geodetic(position)
        heading = (math.degrees(euler_ned_frd_of_enu_flu(q)[2]) % 360.0) * 100
        rel = position[2] - float(s.home_point[2])
        mav.global_position_int_send(s.time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)),
                                     int(round(alt * 1000)), int(round(rel * 1000)), int(round(vn * 100)),
                                     int(round(ve * 100)), int(round(-vu * 100)), int(heading) % 36000)

    def _gps_raw(self, mav) -> None:
        # the geodetic tie of the local frame, reported as a fix (indoors there is no satellite)
        s = self.state
        lat, lon, alt = s.fleet.home.enu_to_geodetic(s.position())
        speed = float(np.linalg.norm(s.velocity()[:2]))
        mav.gps_raw_int_send(int(s.model.time * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
                             int(round(lon * 1e7)), int(round(alt * 1000)), 50, 50, int(speed * 100), 65535, 12)

    def _battery_status(self, mav) -> None:
        s = self.state
        cell_mv = int(1000 * (3.5 + 0.7 * s.battery))
        volts = [cell_mv] * s.fleet.cells + [65535] * (10 - s.fleet.cells)
        mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, volts,
                                500 if s.armed else 50, -1, -1, int(round(100 * s.battery)))

    def _home_position(self, mav) -> None:
        s = self.state
        lat, lon, alt = s.fleet.home.enu_to_geodetic(s.home_point)
        x, y, z = (float(c) for c in s.local_ned(s.home_point))   # home in the local frame
        mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), x, y, z,
                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(s.model.time * 1e6))

    def _mission_current(self, mav) -> None:
        s = self.state
        if not s.mission:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif s.mission_done:
            state = mavlink.MISSION_STATE_COMPLETE
        elif s.mode == px4.MISSION and s.mission_started:
            state = mavlink.MISSION_STATE_ACTIVE
        elif s.mission_started:
            state = mavlink.MISSION_STATE_PAUSED
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED
        mav.mission_current_send(s.mission_current, len(s.mission), state, 0)

    def _autopilot_version(self, mav) -> None:
        uid = 0x56495045520000 + self.state.sysid  # "VIPER" + system id
        mav.autopilot_version_send(CAPABILITIES, PX4_VERSION, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, uid)

    def _position_target(self, mav) -> None:
        s = self.state
        x, y, z = s.local_ned(s.target)
        mav.position_target_local_ned_send(s.time_boot_ms(), mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                           x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)

    def _on_timesync(self, link, msg) -> None:
        if msg.tc1 == 0:
            now_ns = int(self.state.model.time * 1e9)
            self.state.send(link, lambda mav: mav.timesync_send(now_ns, msg.ts1))

    def _on_heartbeat(self, link, msg) -> None:
        pass
