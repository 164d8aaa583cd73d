"""The mission protocol, vehicle side: upload (MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM_INT or
MISSION_ITEM -> MISSION_ACK, requests resent on wall time), download, clear, set current; then, once per
tick in MISSION, the flight of the stored items (MISSION_CURRENT, MISSION_ITEM_REACHED)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from viper_sim.mavlink import px4
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.vehicle.geofence import fence_violation
from viper_sim.mavlink.vehicle.state import VehicleState

mavlink = mavutil.mavlink

MISSION_TIMEOUT_S = 0.25   # wall time before a MISSION_REQUEST_INT is sent again (the protocol's default)
MISSION_RETRIES = 10
NAV_COMMANDS = (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
                mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LOITER_TIME,
                mavlink.MAV_CMD_NAV_LOITER_UNLIM)


@dataclass
class MissionItem:
    """One stored mission item, as MISSION_ITEM_INT carries it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


@dataclass
class Upload:
    """An upload under way: who sends it, how many items, those received, the one asked for next."""

    link: object
    partner: tuple[int, int]
    count: int
    items: list
    next_seq: int
    deadline: float      # wall time (time.monotonic) of the next request; 0: ask now
    retries: int = 0


class Mission:
    """The mission protocol and the mission's flight. ``vehicle`` (the SimVehicle): start_landing, send_message."""

    def __init__(self, state: VehicleState, vehicle) -> None:
        self.state, self.vehicle = state, vehicle

    def handlers(self) -> dict:
        return {"MISSION_COUNT": self._on_mission_count, "MISSION_ITEM_INT": self._on_mission_item_int,
                "MISSION_ITEM": self._on_mission_item, "MISSION_REQUEST_LIST": self._on_mission_request_list,
                "MISSION_REQUEST_INT": self._send_item, "MISSION_REQUEST": self._send_item,
                "MISSION_CLEAR_ALL": self._on_mission_clear_all, "MISSION_SET_CURRENT": self._on_mission_set_current,
                "MISSION_ACK": self._on_mission_ack}

    # ---- upload --------------------------------------------------------------------------------------
    def _on_mission_count(self, link, msg) -> None:
        s = self.state
        mission_type = getattr(msg, "mission_type", 0)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            s.send(link, lambda mav: mav.mission_ack_send(src[0], src[1], mavlink.MAV_MISSION_UNSUPPORTED,
                                                          mission_type))
            return
        if msg.count == 0:
            self._set_mission([])
            self._mission_ack(link, src, mavlink.MAV_MISSION_ACCEPTED)
            return
        if s.upload is not None and s.upload.count == msg.count and s.upload.next_seq == 0:
            s.upload.deadline = 0.0  # a repeated count before any item: ask again now
            return
        s.upload = Upload(link, src, int(msg.count), [None] * int(msg.count), 0, 0.0)

    def _on_mission_item_int(self, link, msg) -> None:
        self._mission_item(link, msg, MissionItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                                                  msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z))

    def _on_mission_item(self, link, msg) -> None:
        local = msg.frame in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED)
        scale = 1e4 if local else 1e7
        self._mission_item(link, msg, MissionItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                                                  msg.param1, msg.param2, msg.param3, msg.param4,
                                                  int(round(msg.x * scale)), int(round(msg.y * scale)), msg.z))

    def _mission_item(self, link, msg, item: MissionItem) -> None:
        s = self.state
        if getattr(msg, "mission_type", 0) != mavlink.MAV_MISSION_TYPE_MISSION:
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        up = s.upload
        if up is None:
            # the last item again after we finished: our MISSION_ACK was lost; say it again
            if s.last_upload_ack is not None and item.seq == s.last_upload_ack[0] - 1:
                self._mission_ack(link, src, s.last_upload_ack[1])
            return
        if item.seq != up.next_seq:
            up.deadline = 0.0  # out of order (a lost request): ask for the one we need
            return
        why = self._item_problem(item)
        if why is not None:
            result, text = why
            s.say(f"mission item {item.seq} refused: {text}", mavlink.MAV_SEVERITY_WARNING)
            s.upload = None
            s.last_upload_ack = (up.count, result)
            self._mission_ack(link, src, result)
            return
        up.items[item.seq] = item
        up.next_seq += 1
        up.retries = 0
        if up.next_seq == up.count:
            s.upload = None
            self._set_mission(up.items)
            s.last_upload_ack = (up.count, mavlink.MAV_MISSION_ACCEPTED)
            self._mission_ack(link, src, mavlink.MAV_MISSION_ACCEPTED)
        else:
            up.deadline = 0.0

    def _item_problem(self, item: MissionItem) -> tuple[int, str] | None:
        if item.command not in NAV_COMMANDS:
            return None  # DO_ commands and the like: stored, executed as no-ops
        if item.frame not in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                              mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                              mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_MISSION):
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} is not supported"
        target = self.item_target(item)
        if target is None or not np.isfinite(target).all():
            return None
        why = fence_violation(self.state, target)
        if why is None:
            return None
        result = {"north": mavlink.MAV_MISSION_INVALID_PARAM5_X, "east": mavlink.MAV_MISSION_INVALID_PARAM6_Y}.get(
            why.split()[0], mavlink.MAV_MISSION_INVALID_PARAM7)
        return result, f"outside geofence ({why})"

    def item_target(self, item: MissionItem) -> np.ndarray | None:
        """Arena ENU point of a navigation item (current position where it gives none)."""
        s = self.state
        here = s.position()
        if item.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return np.array([s.home_point[0], s.home_point[1], here[2]])
        if item.frame == mavlink.MAV_FRAME_LOCAL_NED:
            # a NaN altitude keeps the current one, as in the global frames (not a NaN point to fly to)
            has_z = math.isfinite(item.z)
            target = s.arena_from_ned([item.x / 1e4, item.y / 1e4, item.z if has_z else 0.0])
            if not has_z:
                target[2] = here[2]
            return target
        if item.frame == mavlink.MAV_FRAME_MISSION:
            return here.copy()
        target = here.copy()
        if item.x != 0 or item.y != 0:
            target[:2] = s.fleet.home.geodetic_to_enu(item.x / 1e7, item.y / 1e7, 0.0)[:2]
        if math.isfinite(item.z):
            relative = item.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            target[2] = s.home_point[2] + item.z if relative else item.z - s.fleet.home.alt_m
        if item.command == mavlink.MAV_CMD_NAV_LAND:
            target[2] = s.model.ground_z[s.index]
        return target

    def _mission_ack(self, link, src, result: int) -> None:
        self.state.send(link, lambda mav: mav.mission_ack_send(src[0], src[1], result,
                                                               mavlink.MAV_MISSION_TYPE_MISSION))

    def _set_mission(self, items: list) -> None:
        s = self.state
        s.mission = list(items)
        s.mission_current = 0
        s.mission_started = s.mission_done = False
        s.mission_phase, s.item_target_seq = "start", -1
        if s.mode == px4.MISSION and not items:
            s.mode = px4.HOLD
        self.vehicle.send_message(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT)

    def resend_upload_request(self) -> None:
        """Ask for the next item of an upload under way when its time has come (wall time); give up after
        MISSION_RETRIES."""
        s = self.state
        up = s.upload
        if up is None or time.monotonic() < up.deadline:
            return
        if up.retries >= MISSION_RETRIES:
            s.upload = None
            self._mission_ack(up.link, up.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            s.say("mission upload timed out")
            return
        up.retries += 1 if up.deadline > 0 else 0
        up.deadline = time.monotonic() + MISSION_TIMEOUT_S
        seq = up.next_seq
        s.send(up.link, lambda mav: mav.mission_request_int_send(up.partner[0], up.partner[1], seq,
                                                                 mavlink.MAV_MISSION_TYPE_MISSION))

    # ---- download, clear, set current ----------------------------------------------------------------
    def _on_mission_request_list(self, link, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", 0)
        count = len(self.state.mission) if mission_type == mavlink.MAV_MISSION_TYPE_MISSION else 0
        self.state.send(link, lambda mav: mav.mission_count_send(src[0], src[1], count, mission_type))

    def _send_item(self, link, msg) -> None:
        """MISSION_REQUEST_INT and MISSION_REQUEST alike: the item as MISSION_ITEM_INT."""
        s = self.state
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if getattr(msg, "mission_type", 0) != 0 or not 0 <= msg.seq < len(s.mission):
            s.send(link, lambda mav: mav.mission_ack_send(src[0], src[1], mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                                          getattr(msg, "mission_type", 0)))
            return
        it = s.mission[msg.seq]
        current = int(it.seq == s.mission_current)
        s.send(link, lambda mav: mav.mission_item_int_send(
            src[0], src[1], it.seq, it.frame, it.command, current, it.autocontinue, it.param1, it.param2,
            it.param3, it.param4, it.x, it.y, it.z, mavlink.MAV_MISSION_TYPE_MISSION))

    def _on_mission_clear_all(self, link, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if getattr(msg, "mission_type", 0) in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._set_mission([])
        self._mission_ack(link, src, mavlink.MAV_MISSION_ACCEPTED)

    def _on_mission_set_current(self, link, msg) -> None:
        s = self.state
        if 0 <= msg.seq < len(s.mission):
            s.mission_current = int(msg.seq)
            s.mission_done = False
        self.vehicle.send_message(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, link)

    def _on_mission_ack(self, link, msg) -> None:
        pass  # the end of a download

    # ---- flying it ------------------------------------------------------------------------------------
    def fly(self) -> None:
        """One tick in MISSION."""
        s = self.state
        if s.mission_done or not s.mission:
            s.fly_to(s.target)
            return
        if s.mission_phase == "start":
            s.mission_phase = "items"
            if not s.in_air():
                # on the ground: PX4 climbs to the take-off altitude (or a take-off item's) before the first item
                height = s.params["MIS_TAKEOFF_ALT"]
                first = s.mission[0]
                if first.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                    height = max(height, float(self.item_target(first)[2] - s.home_point[2]))
                s.target = np.array([*s.position()[:2], s.home_point[2] + height])
                s.mission_phase = "climb"
        if s.mission_phase == "climb":
            s.fly_to(s.target)
            if abs(s.position()[2] - s.target[2]) < 0.05:
                s.mission_phase = "items"
            return
        if s.ardupilot and s.mission_current == 0:
            s.mission_current = min(1, len(s.mission) - 1)   # ArduPilot: item 0 is home, not flown
            if s.mission_current == 0:
                s.mission_done = True
                return
        item = s.mission[s.mission_current]
        if item.command not in NAV_COMMANDS:
            self._reached(item)
            return
        if item.command == mavlink.MAV_CMD_NAV_LAND:
            self._reached(item)
            s.mission_done = True
            self.vehicle.start_landing()
            return
        if s.item_target_seq != item.seq:
            s.item_target_seq = item.seq
            s.target = self.item_target(item)
        radius = item.param2 if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.param2 > 0 \
            else s.params["NAV_ACC_RAD"]
        s.fly_to(s.target)
        if s.arrived(s.target, radius):
            self._reached(item)

    def _reached(self, item: MissionItem) -> None:
        s = self.state
        seq = item.seq
        s.send_all(lambda mav: mav.mission_item_reached_send(seq))
        if s.mission_current + 1 < len(s.mission):
            s.mission_current += 1
        else:
            s.mission_done = True
        self.vehicle.send_message(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT)
