"""The one state of a simulated vehicle, which every protocol part reads and writes.

It also holds the few things that every part needs: where the drone is, its local frame,
sending and saying on its links, and the position order given to the model.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from viper_sim.mavlink import px4
from viper_sim.mavlink.frames import enu_to_ned, ned_to_enu
from viper_sim.mavlink.link import mavutil

mavlink = mavutil.mavlink

# default telemetry intervals, s of simulation time (SET_MESSAGE_INTERVAL changes them)
DEFAULT_INTERVALS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 1 / 30,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1 / 30,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}


@dataclass(eq=False)
class VehicleState:
    """One drone's autopilot state. Positions are arena ENU metres, as the model holds them."""

    index: int
    fleet: object            # the VehicleFleet: its model, autopilot, geodetic home, battery cells, this tick's rows
    links: list
    origin: np.ndarray       # arena ENU of the local NED frame's origin
    # home: the take-off point (HOME_POSITION, RTL, relative altitudes); the local origin too (None), unless the
    # local frame is a shared arena frame (a motion-capture setup: start_fleet(local_frame="arena"))
    home_point: np.ndarray | None
    params: dict
    sysid: int = field(init=False)
    origin_xyz: tuple = field(init=False)
    armed: bool = False
    mode: int = px4.HOLD
    target: np.ndarray = field(init=False)   # arena ENU the vehicle is holding or flying to
    flying: tuple | None = None              # the last position order given to the model
    # the mission protocol (mission.py)
    mission: list = field(default_factory=list)   # the stored MissionItems
    mission_current: int = 0
    mission_started: bool = False
    mission_done: bool = False
    mission_phase: str = "start"             # start -> climb (from the ground) -> items
    item_target_seq: int = -1                # the item whose point the target is
    upload: object = None                    # the upload under way (mission.Upload)
    last_upload_ack: tuple[int, int] | None = None   # (count, result) of the last finished upload
    # offboard (offboard.py): the last setpoint (NED position, NED velocity, yaw; None where not given)
    setpoint_times: deque = field(default_factory=lambda: deque(maxlen=2))
    setpoint_wall_times: deque = field(default_factory=lambda: deque(maxlen=2))   # the same, time.monotonic()
    setpoint: tuple[np.ndarray | None, np.ndarray | None, float | None] | None = None
    # telemetry (telemetry.py)
    intervals: dict = field(default_factory=lambda: dict(DEFAULT_INTERVALS))
    next_due: dict = field(init=False)
    battery: float = 1.0
    flight_s: float = 0.0
    crash_said: bool = False
    statustexts: list[str] = field(default_factory=list)   # what the vehicle said (tests read it)
    events: list[tuple[float, str]] = field(default_factory=list)   # the same, with the simulation time
    refused_packets: int = 0               # unsigned / badly signed / unparsable packets dropped
    errors: int = 0                        # messages whose handling raised (the vehicle keeps running)
    messages_in: int = 0
    received: Counter = field(default_factory=Counter)   # messages taken in, by type
    messages_out: int = 0

    def __post_init__(self) -> None:
        self.sysid = self.index + 1
        self.origin = np.asarray(self.origin, dtype=float)
        self.origin_xyz = tuple(float(c) for c in self.origin)
        self.home_point = (self.origin.copy() if self.home_point is None
                           else np.asarray(self.home_point, dtype=float))
        self.target = self.home_point.copy()
        self.next_due = {m: 0.0 for m in self.intervals}

    # ---- where the drone is -------------------------------------------------------------------------
    @property
    def model(self):
        return self.fleet.model

    @property
    def ardupilot(self) -> bool:
        return self.fleet.autopilot == "ardupilot"

    def position(self) -> np.ndarray:
        return self.fleet._positions[self.index]

    def velocity(self) -> np.ndarray:
        return self.fleet._velocities[self.index]

    def height(self) -> float:
        return float(self.position()[2] - self.model.ground_z[self.index])

    def in_air(self) -> bool:
        return self.armed and self.height() > 0.05

    def local_ned(self, p_arena) -> np.ndarray:
        return enu_to_ned(np.asarray(p_arena, dtype=float) - self.origin)

    def arena_from_ned(self, p_ned) -> np.ndarray:
        return self.origin + ned_to_enu(p_ned)

    def time_boot_ms(self) -> int:
        return int(self.model.time * 1000) & 0xFFFFFFFF

    def crash_contact(self) -> str:
        """What a crashed drone touched (a wall geom's name, another drone), from the simulator's crash events."""
        events = [e for e in getattr(getattr(self.model, "sim", None), "crash_events", []) if e.drone == self.index]
        return str(events[0].other) if events else "an obstacle"

    def arrived(self, target, radius: float) -> bool:
        return float(np.linalg.norm(self.position() - target)) <= radius

    # ---- what it does -------------------------------------------------------------------------------
    def fly_to(self, target, speed: float | None = None) -> None:
        """Order the model to fly to an arena ENU point at ``speed`` (default MPC_XY_CRUISE) and hold there."""
        speed = self.params["MPC_XY_CRUISE"] if speed is None else speed
        order = (float(target[0]), float(target[1]), float(target[2]), speed, self.params["MPC_ACC_HOR"])
        if order == self.flying:
            return   # told already (every tick of a HOLD asks again): the model is on it
        self.flying = order
        climb = self.params["MPC_Z_VEL_MAX_UP"] if target[2] >= self.position()[2] else self.params["MPC_LAND_SPEED"]
        self.model.set_position_target(self.index, target, speed, climb, accel=self.params["MPC_ACC_HOR"])

    def send_all(self, fn) -> None:
        """``fn(mav)`` on every link of the vehicle (``mav``: the link's pymavlink encoder)."""
        for link in self.links:
            self.send(link, fn)

    def send(self, link, fn) -> None:
        try:
            fn(link.mav)
            self.messages_out += 1
        except OSError:
            pass  # a closed or unreachable port: the next packet tries again

    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.statustexts.append(text)
        self.events.append((self.model.time, text))
        self.send_all(lambda mav: mav.statustext_send(severity, text[:50].encode()))
