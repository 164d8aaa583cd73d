"""Commands: COMMAND_LONG and COMMAND_INT (answered with COMMAND_ACK), the deprecated SET_MODE, and the
mode changes they make (arming, take-off, landing, RTL, modes, reposition); then, once per tick, the
flight of the modes they start (TAKEOFF, LAND, RTL, HOLD)."""

from __future__ import annotations

import math

import numpy as np

from viper_sim.mavlink import ardupilot, px4
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.vehicle.geofence import inside_fence
from viper_sim.mavlink.vehicle.offboard import setpoints_streaming
from viper_sim.mavlink.vehicle.state import DEFAULT_INTERVALS, VehicleState

mavlink = mavutil.mavlink

FORCE_MAGIC = 21196        # MAV_CMD_COMPONENT_ARM_DISARM param2: force


def _int(x: float, default: int = 0) -> int:
    """A command parameter as an integer (NaN, MAVSDK's 'not set', and other non-numbers give the default)."""
    return int(round(x)) if isinstance(x, (int, float)) and math.isfinite(x) else default


class Commands:
    """The vehicle's commands and modes. ``vehicle`` (the SimVehicle) is where the actions are called: arm,
    disarm, start_landing, set_mode, set_ardupilot_mode, command, so that one replaced there (a test's stuck
    landing) is the one every protocol uses."""

    def __init__(self, state: VehicleState, vehicle) -> None:
        self.state, self.vehicle = state, vehicle

    def handlers(self) -> dict:
        return {"COMMAND_LONG": self._on_command_long, "COMMAND_INT": self._on_command_int,
                "SET_MODE": self._on_set_mode}

    def _on_command_long(self, link, msg) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        result = self.vehicle.command(link, msg.command, params, mavlink.MAV_FRAME_GLOBAL)
        self._ack(link, msg, result)

    def _on_command_int(self, link, msg) -> None:
        if msg.frame in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED):
            xy = (msg.x / 1e4, msg.y / 1e4)
        else:
            xy = (msg.x / 1e7, msg.y / 1e7)
        params = [msg.param1, msg.param2, msg.param3, msg.param4, xy[0], xy[1], msg.z]
        result = self.vehicle.command(link, msg.command, params, msg.frame)
        self._ack(link, msg, result)

    def _ack(self, link, msg, result) -> None:
        if result is None:
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self.state.send(link, lambda mav: mav.command_ack_send(msg.command, result, 0, 0, src[0], src[1]))

    def command(self, link, cmd: int, p: list, frame: int) -> int | None:
        """Run one command; the MAV_RESULT to acknowledge with."""
        s, vehicle = self.state, self.vehicle
        ok, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _int(p[1]) == FORCE_MAGIC
            if p[0] >= 0.5:
                if s.model.crashed[s.index]:
                    s.say(f"Arming denied: crashed, touching {s.crash_contact()}", mavlink.MAV_SEVERITY_CRITICAL)
                    return denied
                vehicle.arm()
                return ok
            if s.in_air() and not force:
                s.say("disarm refused: in air")
                return denied
            vehicle.disarm()
            return ok
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not s.armed:
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            alt = p[6] if math.isfinite(p[6]) else math.nan
            if s.ardupilot and s.mode != px4.OFFBOARD:
                s.say("Takeoff: vehicle not in GUIDED mode", mavlink.MAV_SEVERITY_WARNING)
                return mavlink.MAV_RESULT_FAILED
            if s.ardupilot:   # ArduCopter: param 7 is the height above home
                height = s.params["MIS_TAKEOFF_ALT"] if not math.isfinite(alt) or alt <= 0 else alt
            else:
                height = s.params["MIS_TAKEOFF_ALT"] if not math.isfinite(alt) else alt - self._home_amsl()
            target = s.position().copy()
            target[2] = s.home_point[2] + max(height, 0.05)
            if not inside_fence(s, target):
                return denied
            s.target = target
            s.mode = px4.TAKEOFF
            return ok
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            vehicle.start_landing()
            return ok
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            s.mode = px4.RTL
            s.target = np.array([s.home_point[0], s.home_point[1], s.position()[2]])
            return ok
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if s.ardupilot:
                return vehicle.set_ardupilot_mode(_int(p[1], -1))
            return vehicle.set_mode(_int(p[1]), _int(p[2]))
        if cmd == mavlink.MAV_CMD_MISSION_START:
            return vehicle.set_mode(px4.MAIN_AUTO, px4.SUB_MISSION)
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, frame)
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = _int(p[0], -1)
            if not vehicle.has_message(msg_id):
                return mavlink.MAV_RESULT_UNSUPPORTED
            self._ack_then_send(link, cmd, msg_id)
            return None
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack_then_send(link, cmd, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return None
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            self._ack_then_send(link, cmd, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            return None
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = _int(p[0], -1), p[1] if math.isfinite(p[1]) else 0
            if not vehicle.has_message(msg_id):
                return mavlink.MAV_RESULT_UNSUPPORTED
            interval = DEFAULT_INTERVALS.get(msg_id, -1.0) if interval_us == 0 else interval_us / 1e6
            s.intervals[msg_id] = interval if interval_us != -1 else -1.0
            s.next_due.setdefault(msg_id, 0.0)
            return ok
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                s.params["MPC_XY_CRUISE"] = float(p[1])
            return ok
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _on_set_mode(self, link, msg) -> None:
        # the deprecated SET_MODE message (MAVProxy's "mode" command still sends it); no acknowledgement exists
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            if self.state.ardupilot:
                self.vehicle.set_ardupilot_mode(int(msg.custom_mode))
            else:
                self.vehicle.set_mode(*px4.split_custom_mode(msg.custom_mode))

    def set_ardupilot_mode(self, number: int) -> int:
        """ArduCopter's modes, run on the vehicle's own (PX4-named) mode logic."""
        s, vehicle = self.state, self.vehicle
        if number == ardupilot.GUIDED:
            s.mode = px4.OFFBOARD
            s.setpoint = None   # GUIDED holds until a setpoint comes; ArduPilot has no stream rule
            s.target = s.position().copy() if s.in_air() else s.target
            return mavlink.MAV_RESULT_ACCEPTED
        if number == ardupilot.AUTO:
            return vehicle.set_mode(px4.MAIN_AUTO, px4.SUB_MISSION)
        if number in (ardupilot.LOITER, ardupilot.BRAKE):
            return vehicle.set_mode(px4.MAIN_AUTO, px4.SUB_LOITER)
        if number == ardupilot.LAND:
            return vehicle.set_mode(px4.MAIN_AUTO, px4.SUB_LAND)
        if number == ardupilot.RTL:
            return vehicle.set_mode(px4.MAIN_AUTO, px4.SUB_RTL)
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _ack_then_send(self, link, cmd: int, msg_id: int) -> None:
        self.state.send(link, lambda mav: mav.command_ack_send(cmd, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 0, 0))
        self.vehicle.send_message(msg_id, link)

    def _home_amsl(self) -> float:
        return self.state.fleet.home.alt_m + float(self.state.home_point[2])

    def arm(self) -> None:
        s = self.state
        if not s.armed:
            s.armed = True
            s.flying = None
            s.target = s.position().copy()
            s.model.set_motors(s.index, True)
            s.fly_to(s.target)

    def disarm(self) -> None:
        s = self.state
        s.armed = False
        s.flying = None
        s.model.set_motors(s.index, False)
        if s.mode in (px4.LAND, px4.TAKEOFF, px4.RTL, px4.OFFBOARD):
            s.mode = px4.HOLD

    def start_landing(self) -> None:
        s = self.state
        s.mode = px4.LAND
        s.target = np.array([*s.position()[:2], s.model.ground_z[s.index]])

    def set_mode(self, main: int, sub: int) -> int:
        s, vehicle = self.state, self.vehicle
        mode = px4.custom_mode(main, sub if main == px4.MAIN_AUTO else 0)
        if mode == px4.OFFBOARD:
            if not setpoints_streaming(s):
                s.say("offboard refused: no setpoint stream")
                return mavlink.MAV_RESULT_DENIED
            s.mode = mode
            return mavlink.MAV_RESULT_ACCEPTED
        if mode == px4.MISSION:
            if not s.mission:
                return mavlink.MAV_RESULT_DENIED
            s.mode = mode
            s.mission_started = True
            if s.mission_done:  # flown before: start over
                s.mission_done, s.mission_current = False, 0
            s.mission_phase, s.item_target_seq = "start", -1
            return mavlink.MAV_RESULT_ACCEPTED
        if mode in (px4.HOLD, px4.POSCTL) or main in (px4.MAIN_POSCTL, px4.MAIN_ALTCTL):
            s.mode = px4.HOLD
            s.target = s.position().copy() if s.in_air() else s.target
            return mavlink.MAV_RESULT_ACCEPTED
        if mode == px4.LAND:
            vehicle.start_landing()
            return mavlink.MAV_RESULT_ACCEPTED
        if mode == px4.TAKEOFF:
            return vehicle.command(None, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, 0, 0, 0, math.nan], 0)
        if mode == px4.RTL:
            return vehicle.command(None, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, [0] * 7, 0)
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _reposition(self, p: list, frame: int) -> int:
        s = self.state
        if not s.armed:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        target = s.target.copy()
        lat, lon, alt = p[4], p[5], p[6]
        if frame in (mavlink.MAV_FRAME_LOCAL_NED,):
            ned = s.local_ned(target)
            ned = np.array([lat if math.isfinite(lat) else ned[0], lon if math.isfinite(lon) else ned[1],
                            alt if math.isfinite(alt) else ned[2]])
            target = s.arena_from_ned(ned)
        else:
            if math.isfinite(lat) and math.isfinite(lon):
                target[:2] = s.fleet.home.geodetic_to_enu(lat, lon, 0.0)[:2]
            if math.isfinite(alt):
                relative = frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
                target[2] = s.home_point[2] + alt if relative else alt - s.fleet.home.alt_m
        if not inside_fence(s, target):
            return mavlink.MAV_RESULT_DENIED
        s.mode = px4.HOLD
        s.target = target
        return mavlink.MAV_RESULT_ACCEPTED

    def fly(self) -> None:
        """One tick in TAKEOFF, LAND, RTL or HOLD (any other mode holds too)."""
        s = self.state
        mode = s.mode
        if mode == px4.TAKEOFF:
            s.fly_to(s.target)
            if abs(s.position()[2] - s.target[2]) < max(0.02, 0.05 * s.height()):
                s.mode = px4.HOLD
                if s.ardupilot:   # ArduCopter stays in GUIDED after a take-off
                    s.mode, s.setpoint = px4.OFFBOARD, None
            return
        if mode == px4.LAND:
            s.fly_to(s.target)
            if s.height() < 0.03 and abs(s.velocity()[2]) < 0.1:
                self.vehicle.disarm()
                s.mode = px4.HOLD
                s.say("landed: disarmed")
            return
        if mode == px4.RTL:
            s.fly_to(s.target)
            if s.arrived(s.target, s.params["NAV_ACC_RAD"]):
                self.vehicle.start_landing()
            return
        s.fly_to(s.target)   # HOLD: stay (or go) where the target is
