"""The simulated MAVLink vehicle (mavlink/vehicle/) by hand, without sockets: one SimVehicle on a recording stand-in
model, messages handed to it as a ground station's packed and parsed frames, its answers parsed back from the bytes it
writes. Pinned: arming and its refusals (crashed, in air, the force magic), take-off heights (PX4: param 7 AMSL;
ArduPilot: above home), take-off / landing / RTL completion, every mode change and its refusals, repositions in
local and global frames, message intervals, speed changes, addressing, offboard setpoints (masks, frames, yaw, the
fence) and the loss failsafe, the geofence box and its boundaries, parameters (range, bytewise integers), telemetry
fields (ENU -> NED, heading, relative altitude, armed flag, states), the battery.

Numbers (command ids, results, mode numbers, flags) are MAVLink's and the autopilots' published ones, written as
literals here; positions are worked out by hand from the frames (arena ENU, each vehicle's local NED).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from viper_sim.maps import OccupancyMap
from viper_sim.mavlink import px4
from viper_sim.mavlink.frames import GeodeticHome
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.vehicle import MissionItem, SimVehicle, fence_params
from viper_sim.mavlink.vehicle.geofence import fence_violation
from viper_sim.mavlink.vehicle.offboard import setpoints_streaming
from viper_sim.mavlink.vehicle.parameters import starting_params
from viper_sim.sim.arena_frame import ArenaFrame

mavlink = mavutil.mavlink

# MAV_RESULT
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_CMD
ARM, TAKEOFF, LAND, RTL, SET_MODE, MISSION_START, REPOSITION, INTERVAL, SPEED = 400, 22, 21, 20, 176, 300, 192, 511, \
    178
FORCE = 21196
# PX4 custom modes (main << 16 | sub << 24)
PX4_OFFBOARD, PX4_HOLD, PX4_TAKEOFF, PX4_LAND, PX4_RTL, PX4_MISSION = (6 << 16, (4 << 16) | (3 << 24),
                                                                      (4 << 16) | (2 << 24), (4 << 16) | (6 << 24),
                                                                      (4 << 16) | (5 << 24), (4 << 16) | (4 << 24))


class Model:
    """The model the vehicle orders about: records every order; positions are set by the test."""

    def __init__(self):
        self.time, self.dt = 0.0, 0.01
        self.ground_z = np.zeros(1)
        self.crashed = np.zeros(1, dtype=bool)
        self.sim = None
        self.orders = []

    def set_position_target(self, i, p, max_speed, climb_speed, yaw=None, accel=None):
        self.orders.append(("position", i, [float(c) for c in p], max_speed, climb_speed, yaw, accel))

    def set_velocity_target(self, i, v, yaw=None):
        self.orders.append(("velocity", i, [float(c) for c in v], yaw))

    def set_motors(self, i, on):
        self.orders.append(("motors", i, on))


class Fleet:
    def __init__(self, autopilot="px4"):
        self.model = Model()
        self.autopilot = autopilot
        self.home = GeodeticHome()          # the arena's geodetic tie (ENU origin = home)
        self.cells = 4
        self._positions = np.zeros((1, 3))
        self._velocities = np.zeros((1, 3))
        self._rows = [([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0])]


class Link:
    """A link whose encoder writes into a buffer; ``answers()`` parses what the vehicle sent."""

    def __init__(self):
        self.buf = bytearray()
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=1)

    def write(self, data):
        self.buf += data

    def answers(self, kind=None):
        msgs = mavlink.MAVLink(None).parse_buffer(bytes(self.buf)) or []
        self.buf.clear()
        return [m for m in msgs if kind is None or m.get_type() == kind]


GROUND = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


def frame(msg):
    """A message as the vehicle receives it: packed by the ground station and parsed (with its header)."""
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(GROUND)))


ORIGIN = (1.0, 2.0, 0.0)   # the vehicle's local NED origin and home, arena ENU


def vehicle(autopilot="px4", origin=ORIGIN, home=None, **params):
    fleet = Fleet(autopilot)
    p = {name: spec[0] for name, spec in px4.PARAMS.items()}
    p.update(params)
    link = Link()
    v = SimVehicle(0, fleet, [link], np.array(origin), p, None if home is None else np.array(home))
    fleet._positions[0] = origin
    return v, fleet, link


def put(fleet, pos, vel=(0.0, 0.0, 0.0)):
    fleet._positions[0] = pos
    fleet._velocities[0] = vel


def command(v, link, cmd, *params, target=(1, 1)):
    p = list(params) + [0.0] * (7 - len(params))
    v.handle(link, frame(GROUND.command_long_encode(target[0], target[1], cmd, 0, *p)))
    acks = link.answers("COMMAND_ACK")
    assert len(acks) <= 1
    return None if not acks else acks[0]


def result(v, link, cmd, *params):
    ack = command(v, link, cmd, *params)
    assert ack is not None and ack.command == cmd
    assert (ack.target_system, ack.target_component) == (255, 190)   # the ack goes back to whoever asked
    return ack.result


def command_int(v, link, cmd, frame_id, x, y, z, *params):
    p = list(params) + [0.0] * (4 - len(params))
    v.handle(link, frame(GROUND.command_int_encode(1, 1, frame_id, cmd, 0, 0, *p, x, y, z)))
    return link.answers("COMMAND_ACK")[0].result


def setpoint(v, link, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0, mask=0, frame_id=1):
    v.handle(link, frame(GROUND.set_position_target_local_ned_encode(0, 1, 1, frame_id, mask, x, y, z, vx, vy, vz,
                                                                     0, 0, 0, yaw, 0)))


# --- arming ---------------------------------------------------------------------------------------------------------
def test_arm_and_disarm():
    v, fleet, link = vehicle()
    assert v.state.sysid == 1 and not v.armed and v.mode == PX4_HOLD
    put(fleet, (1.5, 2.5, 0.0))
    assert result(v, link, ARM, 1.0) == ACCEPTED
    assert v.armed and v.target.tolist() == [1.5, 2.5, 0.0]          # holds where it stands
    assert ("motors", 0, True) in fleet.model.orders
    assert result(v, link, ARM, 0.0) == ACCEPTED and not v.armed       # on the ground: disarms
    assert fleet.model.orders[-1] == ("motors", 0, False)


def test_disarm_in_air_needs_the_force_magic():
    v, fleet, link = vehicle()
    result(v, link, ARM, 1.0)
    put(fleet, (1.0, 2.0, 0.06))                                        # 6 cm up: in the air
    assert v.in_air()
    assert result(v, link, ARM, 0.0) == DENIED and v.armed
    assert v.statustexts[-1] == "disarm refused: in air"
    assert result(v, link, ARM, 0.0, 21195.0) == DENIED                # not the magic number
    assert result(v, link, ARM, 0.0, float(FORCE)) == ACCEPTED and not v.armed
    v2, fleet2, link2 = vehicle()
    result(v2, link2, ARM, 1.0)
    put(fleet2, (1.0, 2.0, 0.05))                                       # 5 cm: not yet in the air
    assert not v2.in_air() and result(v2, link2, ARM, 0.0) == ACCEPTED
    fleet2.model.ground_z[0] = 1.0
    put(fleet2, (1.0, 2.0, 1.04))
    result(v2, link2, ARM, 1.0)
    assert not v2.in_air() and v2.state.height() == pytest.approx(0.04)   # height above its own ground


def test_a_crashed_drone_will_not_arm_and_disarming_leaves_flight_modes():
    v, fleet, link = vehicle()
    fleet.model.crashed[0] = True
    assert result(v, link, ARM, 1.0) == DENIED and not v.armed
    assert v.statustexts[-1] == "Arming denied: crashed, touching an obstacle"
    for mode in (PX4_LAND, PX4_TAKEOFF, PX4_RTL, PX4_OFFBOARD):
        v, fleet, link = vehicle()
        result(v, link, ARM, 1.0)
        v.state.mode = mode
        result(v, link, ARM, 0.0)
        assert v.mode == PX4_HOLD
    v, fleet, link = vehicle()
    result(v, link, ARM, 1.0)
    v.state.mode = PX4_MISSION
    result(v, link, ARM, 0.0)
    assert v.mode == PX4_MISSION                                        # a paused mission stays in MISSION


# --- take-off, landing, RTL -----------------------------------------------------------------------------------------
def test_takeoff_heights_px4():
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.0)
    assert result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan) == TEMP_REJECTED    # not armed
    result(v, link, ARM, 1.0)
    put(fleet, (1.2, 2.3, 0.0))
    assert result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan) == ACCEPTED
    assert v.mode == PX4_TAKEOFF and v.target.tolist() == pytest.approx([1.2, 2.3, 1.0])   # default height, here
    assert result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, 488.0 + 0.7) == ACCEPTED     # param 7: metres AMSL
    assert v.target[2] == pytest.approx(0.7, abs=1e-4)
    assert result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, 480.0) == ACCEPTED           # below home: the 5 cm floor
    assert v.target[2] == pytest.approx(0.05)
    v, fleet, link = vehicle(origin=(0.0, 0.0, 0.5))                               # home 0.5 m up (a platform)
    result(v, link, ARM, 1.0)
    result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, 488.0 + 0.5 + 1.25)
    assert v.target[2] == pytest.approx(0.5 + 1.25, abs=1e-4)


def test_takeoff_outside_the_fence_is_denied_and_said():
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.0, GF_ALT_MAX=0.5)
    result(v, link, ARM, 1.0)
    assert result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan) == DENIED and v.mode == PX4_HOLD
    assert v.statustexts[-1] == "geofence: altitude 1.00 m outside [-1, 0.5]"


def test_takeoff_ends_within_five_percent_of_the_height_or_2_cm():
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.0)
    result(v, link, ARM, 1.0)
    result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan)
    put(fleet, (1.0, 2.0, 0.9))
    v.tick()
    assert v.mode == PX4_TAKEOFF                                       # 10 cm short of 1 m: > 5 % of 0.9 m
    put(fleet, (1.0, 2.0, 0.96))
    v.tick()
    assert v.mode == PX4_HOLD                                          # 4 cm short: < 5 % of 0.96 m
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=0.2)
    result(v, link, ARM, 1.0)
    result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan)
    put(fleet, (1.0, 2.0, 0.175))
    v.tick()
    assert v.mode == PX4_TAKEOFF                                       # 2.5 cm short: the 2 cm floor applies
    put(fleet, (1.0, 2.0, 0.185))
    v.tick()
    assert v.mode == PX4_HOLD


def test_ardupilot_takeoff_needs_guided_and_reads_height_above_home():
    v, fleet, link = vehicle("ardupilot", MIS_TAKEOFF_ALT=1.0)
    result(v, link, ARM, 1.0)
    assert result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, 0.8) == FAILED
    assert v.statustexts[-1] == "Takeoff: vehicle not in GUIDED mode"
    assert result(v, link, SET_MODE, 1, 4) == ACCEPTED                # GUIDED is ArduCopter mode 4
    assert result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, 0.8) == ACCEPTED
    assert v.target[2] == pytest.approx(0.8)
    result(v, link, SET_MODE, 1, 4)
    assert result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, 0.0) == ACCEPTED
    assert v.target[2] == pytest.approx(1.0)                           # 0: the default height
    put(fleet, (1.0, 2.0, 1.0))
    v.tick()
    assert v.mode == PX4_OFFBOARD and v.state.setpoint is None         # ArduCopter stays in GUIDED


def test_landing_ends_on_the_ground_still_and_disarms():
    v, fleet, link = vehicle()
    result(v, link, ARM, 1.0)
    put(fleet, (1.5, 2.5, 1.0))
    assert result(v, link, LAND) == ACCEPTED
    assert v.mode == PX4_LAND and v.target.tolist() == [1.5, 2.5, 0.0]   # straight down to its ground
    put(fleet, (1.5, 2.5, 0.04), vel=(0, 0, -0.05))
    v.tick()
    assert v.armed and v.mode == PX4_LAND                              # 4 cm up: not down yet
    put(fleet, (1.5, 2.5, 0.02), vel=(0, 0, -0.15))
    v.tick()
    assert v.armed                                                     # down but still sinking fast
    put(fleet, (1.5, 2.5, 0.02), vel=(0, 0, -0.05))
    v.tick()
    assert not v.armed and v.mode == PX4_HOLD and v.statustexts[-1] == "landed: disarmed"


def test_rtl_flies_home_at_its_height_then_lands():
    v, fleet, link = vehicle(NAV_ACC_RAD=0.25)
    result(v, link, ARM, 1.0)
    put(fleet, (4.0, 6.0, 1.2))
    assert result(v, link, RTL) == ACCEPTED
    assert v.mode == PX4_RTL and v.target.tolist() == [1.0, 2.0, 1.2]
    put(fleet, (1.0, 2.0 + 0.26, 1.2))
    v.tick()
    assert v.mode == PX4_RTL
    put(fleet, (1.0, 2.0 + 0.25, 1.2))                                  # on the acceptance radius: arrived
    v.tick()
    assert v.mode == PX4_LAND and v.target.tolist() == pytest.approx([1.0, 2.25, 0.0])


# --- modes ----------------------------------------------------------------------------------------------------------
def test_offboard_needs_a_setpoint_stream():
    v, fleet, link = vehicle()
    result(v, link, ARM, 1.0)
    assert result(v, link, SET_MODE, 1, 6) == DENIED
    assert v.statustexts[-1] == "offboard refused: no setpoint stream"
    s = v.state
    far = -1e9   # wall clock long past: only the simulation clock can count
    s.setpoint_times.extend([0.0, 0.5])
    s.setpoint_wall_times.extend([far, far])
    fleet.model.time = 1.0
    assert setpoints_streaming(s)                                       # gaps of exactly 0.5 s: still streaming
    fleet.model.time = 1.01
    assert not setpoints_streaming(s)                                   # the last one too old
    s.setpoint_times.extend([0.0, 0.51])
    fleet.model.time = 0.6
    assert not setpoints_streaming(s)                                   # the two too far apart
    s.setpoint_times.clear()
    s.setpoint_times.append(0.5)
    assert not setpoints_streaming(s)                                   # one is not a stream
    now = time.monotonic()
    s.setpoint_wall_times.extend([now - 0.2, now - 0.1])                # the wall clock streams
    assert setpoints_streaming(s)
    assert result(v, link, SET_MODE, 1, 6, 7) == ACCEPTED and v.mode == PX4_OFFBOARD   # sub mode ignored


def test_mode_changes():
    v, fleet, link = vehicle()
    result(v, link, ARM, 1.0)
    assert result(v, link, SET_MODE, 1, 4, 4) == DENIED                # MISSION without a mission
    assert result(v, link, MISSION_START) == DENIED
    put(fleet, (2.0, 3.0, 1.0))
    for main, sub in ((3, 0), (2, 0), (4, 3)):                         # POSCTL, ALTCTL, AUTO.LOITER: HOLD here
        v.state.mode, v.state.target = PX4_LAND, np.zeros(3)
        assert result(v, link, SET_MODE, 1, main, sub) == ACCEPTED
        assert v.mode == PX4_HOLD and v.target.tolist() == [2.0, 3.0, 1.0]
    assert result(v, link, SET_MODE, 1, 5) == UNSUPPORTED              # ACRO
    assert result(v, link, SET_MODE, 1, 1) == UNSUPPORTED              # MANUAL
    assert result(v, link, SET_MODE, 1, 4, 6) == ACCEPTED and v.mode == PX4_LAND
    assert result(v, link, SET_MODE, 1, 4, 5) == ACCEPTED and v.mode == PX4_RTL
    assert v.target.tolist() == [1.0, 2.0, 1.0]
    # the deprecated SET_MODE message: only with the custom-mode flag (1)
    v.handle(link, frame(GROUND.set_mode_encode(1, 0, PX4_HOLD)))
    assert v.mode == PX4_RTL
    v.handle(link, frame(GROUND.set_mode_encode(1, 1, PX4_HOLD)))
    assert v.mode == PX4_HOLD
    assert link.answers("COMMAND_ACK") == []                           # SET_MODE has no acknowledgement


def test_ardupilot_mode_numbers():
    v, fleet, link = vehicle("ardupilot")
    result(v, link, ARM, 1.0)
    put(fleet, (2.0, 3.0, 1.0))
    assert result(v, link, SET_MODE, 1, 4) == ACCEPTED and v.mode == PX4_OFFBOARD    # GUIDED
    assert v.target.tolist() == [2.0, 3.0, 1.0]
    assert result(v, link, SET_MODE, 1, 9) == ACCEPTED and v.mode == PX4_LAND        # LAND
    assert result(v, link, SET_MODE, 1, 5) == ACCEPTED and v.mode == PX4_HOLD        # LOITER
    assert result(v, link, SET_MODE, 1, 6) == ACCEPTED and v.mode == PX4_RTL         # RTL
    assert result(v, link, SET_MODE, 1, 17) == ACCEPTED and v.mode == PX4_HOLD       # BRAKE
    assert result(v, link, SET_MODE, 1, 3) == DENIED                                 # AUTO, no mission
    assert result(v, link, SET_MODE, 1, 0) == UNSUPPORTED                            # STABILIZE
    assert result(v, link, SET_MODE, 1, math.nan) == UNSUPPORTED
    assert v.mode_name() == "LOITER"


# --- reposition, intervals, speed, addressing -----------------------------------------------------------------------
def test_reposition_in_the_local_frame_keeps_what_is_not_given():
    v, fleet, link = vehicle()
    assert command_int(v, link, REPOSITION, 1, 15000, -5000, -1.0) == TEMP_REJECTED    # not armed
    result(v, link, ARM, 1.0)
    # COMMAND_INT, MAV_FRAME_LOCAL_NED (1): x, y in 1e-4 m: 1.5 m north, 0.5 m west, 1 m up
    assert command_int(v, link, REPOSITION, 1, 15000, -5000, -1.0) == ACCEPTED
    assert v.mode == PX4_HOLD and v.target.tolist() == pytest.approx([0.5, 3.5, 1.0])
    assert command_int(v, link, REPOSITION, 1, 0, 0, math.nan) == ACCEPTED            # z not given: kept
    assert v.target.tolist() == pytest.approx([1.0, 2.0, 1.0])


def test_reposition_in_global_frames():
    v, fleet, link = vehicle(origin=(1.0, 2.0, 0.5))               # home on a 0.5 m platform
    result(v, link, ARM, 1.0)
    home = fleet.home
    lat, lon, _ = home.enu_to_geodetic([3.0, 4.0, 0.0])                # 3 m east, 4 m north of the arena's tie
    # COMMAND_LONG: a global frame, altitude AMSL
    assert result(v, link, REPOSITION, -1, 0, 0, math.nan, lat, lon, 488.0 + 1.5) == ACCEPTED
    # COMMAND_LONG's params are float32: degrees near 47 N step by 2^-18 deg, 0.4 m (COMMAND_INT exists for this)
    assert v.target.tolist() == pytest.approx([3.0, 4.0, 1.5], abs=0.5)
    assert v.target[2] == pytest.approx(1.5, abs=1e-4)
    # COMMAND_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6): degE7, altitude above home (0.5 m up)
    lat, lon, _ = home.enu_to_geodetic([-2.0, 1.0, 0.0])
    assert command_int(v, link, REPOSITION, 6, round(lat * 1e7), round(lon * 1e7), 0.75) == ACCEPTED
    assert v.target.tolist() == pytest.approx([-2.0, 1.0, 1.25], abs=0.02)   # degE7: about a centimetre
    assert command_int(v, link, REPOSITION, 5, round(lat * 1e7), round(lon * 1e7), 488.75) == ACCEPTED   # AMSL
    assert v.target[2] == pytest.approx(0.75, abs=1e-4)
    # latitude not given: the horizontal target is kept, only the height changes
    assert result(v, link, REPOSITION, -1, 0, 0, math.nan, math.nan, lon, 488.0 + 0.3) == ACCEPTED
    assert v.target.tolist() == pytest.approx([-2.0, 1.0, 0.3], abs=0.02)   # AMSL: from the arena's tie


def test_reposition_outside_the_fence_is_denied():
    v, fleet, link = vehicle(GF_N_MAX=2.0)
    result(v, link, ARM, 1.0)
    before = v.target.copy()
    assert command_int(v, link, REPOSITION, 1, 25000, 0, -1.0) == DENIED
    assert v.target.tolist() == before.tolist() and v.statustexts[-1] == "geofence: north 2.50 m outside [-1000, 2]"


def test_message_intervals_and_speed():
    v, fleet, link = vehicle()
    s = v.state
    assert result(v, link, INTERVAL, 30, 100000) == ACCEPTED and s.intervals[30] == pytest.approx(0.1)  # ATTITUDE
    assert result(v, link, INTERVAL, 30, 0) == ACCEPTED and s.intervals[30] == pytest.approx(1 / 30)   # default
    assert result(v, link, INTERVAL, 30, -1) == ACCEPTED and s.intervals[30] == -1.0                  # off
    assert result(v, link, INTERVAL, 12345, 1000) == UNSUPPORTED
    assert result(v, link, INTERVAL, 0, 2e6) == ACCEPTED and s.intervals[0] == pytest.approx(2.0)     # HEARTBEAT
    assert result(v, link, SPEED, 1, 2.5) == ACCEPTED and s.params["MPC_XY_CRUISE"] == 2.5
    assert result(v, link, SPEED, 1, 0.0) == ACCEPTED and s.params["MPC_XY_CRUISE"] == 2.5            # 0: unchanged
    assert result(v, link, SPEED, 1, -1.0) == ACCEPTED and s.params["MPC_XY_CRUISE"] == 2.5
    assert result(v, link, 183, 1, 1500) == UNSUPPORTED                                               # DO_SET_SERVO


def test_only_commands_for_this_vehicle_are_answered():
    v, fleet, link = vehicle()
    assert command(v, link, ARM, 1.0, target=(2, 1)) is None and not v.armed     # system 2's
    assert command(v, link, ARM, 1.0, target=(1, 5)) is None and not v.armed     # another component
    assert command(v, link, ARM, 1.0, target=(0, 0)).result == ACCEPTED and v.armed   # broadcast


# --- offboard -------------------------------------------------------------------------------------------------------
def test_offboard_setpoints_masks_frames_and_yaw():
    v, fleet, link = vehicle()
    s = v.state
    fleet.model.time = 3.0
    setpoint(v, link, 1.0, 2.0, -1.5, yaw=0.3, mask=0b111000)                  # position only (velocity ignored)
    pos, vel, yaw = s.setpoint
    assert pos.tolist() == [1.0, 2.0, -1.5] and vel is None and yaw == pytest.approx(0.3)
    assert list(s.setpoint_times) == [3.0]
    setpoint(v, link, vx=0.5, vy=-0.2, vz=0.1, mask=0b111 | (1 << 10))           # velocity only, yaw ignored
    pos, vel, yaw = s.setpoint
    assert pos is None and vel.tolist() == pytest.approx([0.5, -0.2, 0.1]) and yaw is None
    setpoint(v, link, 9.0, 9.0, 9.0, mask=0b111111)                              # nothing given: ignored
    assert s.setpoint[0] is None and len(s.setpoint_times) == 2
    setpoint(v, link, math.nan, 0.0, 0.0, mask=0b111000)                         # a NaN position: ignored
    assert s.setpoint[0] is None
    setpoint(v, link, 1.0, 1.0, -1.0, vx=math.nan, yaw=math.nan)                 # NaN velocity dropped, yaw too
    pos, vel, yaw = s.setpoint
    assert pos.tolist() == [1.0, 1.0, -1.0] and vel is None and yaw is None
    put(fleet, (2.0, 2.5, 1.0))                                                  # local NED (0.5, 1.0, -1.0)
    setpoint(v, link, 0.5, 0.0, -0.5, mask=0b111000, frame_id=7)                 # LOCAL_OFFSET_NED: from here
    assert s.setpoint[0].tolist() == pytest.approx([1.0, 1.0, -1.5])
    before = s.setpoint
    setpoint(v, link, 1.0, 1.0, -1.0, mask=0b111000, frame_id=0)                 # MAV_FRAME_GLOBAL: not taken
    assert s.setpoint is before


def test_offboard_setpoints_outside_the_fence_are_refused():
    v, fleet, link = vehicle(GF_E_MIN=-1.0)
    setpoint(v, link, 0.0, -1.0, -1.0, mask=0b111000)                             # on the boundary: taken
    assert s_pos(v) == [0.0, -1.0, -1.0]
    setpoint(v, link, 0.0, -1.01, -1.0, mask=0b111000)
    assert s_pos(v) == [0.0, -1.0, -1.0] and v.statustexts[-1] == "geofence: east -1.01 m outside [-1, 1000]"


def s_pos(v):
    return v.state.setpoint[0].tolist()


def test_offboard_flies_the_setpoint_in_enu_with_enu_yaw():
    v, fleet, link = vehicle(MPC_XY_CRUISE=1.5, MPC_Z_VEL_MAX_UP=0.8)
    result(v, link, ARM, 1.0)
    setpoint(v, link, 1.0, 2.0, -1.5, yaw=0.0, mask=0b111000)                   # 1 m north, 2 m east, 1.5 m up
    v.state.mode = PX4_OFFBOARD
    v.tick()
    kind, i, p, speed, climb, yaw, _ = fleet.model.orders[-1]
    assert (kind, i) == ("position", 0) and p == pytest.approx([3.0, 3.0, 1.5])
    assert speed == pytest.approx(3.0) and climb == pytest.approx(0.8)
    assert yaw == pytest.approx(math.pi / 2)                                     # NED heading 0 = ENU yaw pi/2
    setpoint(v, link, vx=0.5, vy=-0.2, vz=0.1, yaw=math.pi / 2, mask=0b111)
    v.tick()
    assert fleet.model.orders[-1][:3] == ("velocity", 0, pytest.approx([-0.2, 0.5, -0.1]))
    assert fleet.model.orders[-1][3] == pytest.approx(0.0, abs=1e-6)              # heading east: ENU yaw 0


def test_offboard_loss_holds_after_the_timeout_on_both_clocks():
    v, fleet, link = vehicle(COM_OF_LOSS_T=1.0)
    result(v, link, ARM, 1.0)
    put(fleet, (1.0, 2.0, 1.0))
    setpoint(v, link, 0.0, 0.0, -1.0, mask=0b111000)
    v.state.mode = PX4_OFFBOARD
    v.state.setpoint_wall_times[-1] = -1e9                                        # the wall clock silent too
    fleet.model.time = 1.0
    v.tick()
    assert v.mode == PX4_OFFBOARD                                                 # exactly the timeout: not lost
    fleet.model.time = 1.02
    put(fleet, (1.1, 2.1, 0.9))
    v.tick()
    assert v.mode == PX4_HOLD and v.target.tolist() == [1.1, 2.1, 0.9]           # holds where it is
    assert v.statustexts[-1] == "offboard setpoints lost: HOLD (failsafe)"
    # silent on the simulation clock only (the ground station keeps wall time): no failsafe
    v, fleet, link = vehicle(COM_OF_LOSS_T=1.0)
    result(v, link, ARM, 1.0)
    setpoint(v, link, 0.0, 0.0, -1.0, mask=0b111000)
    v.state.mode = PX4_OFFBOARD
    fleet.model.time = 50.0
    v.tick()
    assert v.mode == PX4_OFFBOARD
    # ArduPilot's GUIDED keeps its last setpoint
    v, fleet, link = vehicle("ardupilot", COM_OF_LOSS_T=1.0)
    result(v, link, ARM, 1.0)
    result(v, link, SET_MODE, 1, 4)
    setpoint(v, link, 0.0, 0.0, -1.0, mask=0b111000)
    v.state.setpoint_wall_times[-1] = -1e9
    fleet.model.time = 50.0
    v.tick()
    assert v.mode == PX4_OFFBOARD


def test_ardupilot_takes_setpoints_in_guided_only():
    v, fleet, link = vehicle("ardupilot")
    setpoint(v, link, 1.0, 1.0, -1.0, mask=0b111000)
    assert v.state.setpoint is None
    result(v, link, ARM, 1.0)
    result(v, link, SET_MODE, 1, 4)
    setpoint(v, link, 1.0, 1.0, -1.0, mask=0b111000)
    assert s_pos(v) == [1.0, 1.0, -1.0]


# --- the geofence ---------------------------------------------------------------------------------------------------
def test_fence_box_around_the_map_in_each_local_frame():
    occ = OccupancyMap(np.zeros((10, 8), np.uint8), cell_size=0.4, origin=(0.2, 0.2))   # 3.2 m x 4 m from (0, 0)
    box = fence_params(occ, ArenaFrame(0.5), np.array([0.5, 1.0, 0.0]), 1.8)             # arena: 1.6 m x 2 m
    assert box == pytest.approx({"GF_N_MIN": -1.0, "GF_N_MAX": 1.0, "GF_E_MIN": -0.5, "GF_E_MAX": 1.1,
                                 "GF_ALT_MIN": -0.5, "GF_ALT_MAX": 1.8})
    v, fleet, link = vehicle(origin=(0.5, 1.0, 0.0))
    params = starting_params("crazyflie2", [np.array([0.5, 1.0, 0.0])], occ, ArenaFrame(0.5), 1.8,
                             {"NAV_ACC_RAD": 0.2})[0]
    assert params["GF_E_MAX"] == pytest.approx(1.1) and params["NAV_ACC_RAD"] == 0.2
    assert params["MIS_TAKEOFF_ALT"] == 0.3                                       # the crazyflie2's default
    v.state.params.update(params)
    s = v.state
    for p, why in (((0.5, 2.0, 1.0), None), ((0.5, 2.01, 1.0), "north 1.01 m outside [-1, 1]"),
                   ((0.5, -0.01, 1.0), "north -1.01 m outside [-1, 1]"), ((1.6, 1.0, 1.0), None),
                   ((1.61, 1.0, 1.0), "east 1.11 m outside [-0.5, 1.1]"), ((-0.01, 1.0, 1.0), "east -0.51 m outside "
                                                                                             "[-0.5, 1.1]"),
                   ((0.5, 1.0, 1.8), None), ((0.5, 1.0, 1.81), "altitude 1.81 m outside [-0.5, 1.8]"),
                   ((0.5, 1.0, -0.5), None), ((0.5, 1.0, -0.51), "altitude -0.51 m outside [-0.5, 1.8]"),
                   ((9.0, 9.0, 9.0), "north 8.00 m outside [-1, 1]")):                # north is judged first
        assert fence_violation(s, p) == why
    s.params["GF_ENABLE"] = 0
    assert fence_violation(s, (9.0, 9.0, 9.0)) is None


# --- parameters -----------------------------------------------------------------------------------------------------
def test_parameter_set_in_range_out_of_range_and_bytewise_integers():
    v, fleet, link = vehicle()

    def param_set(name, value, ptype):
        v.handle(link, frame(GROUND.param_set_encode(1, 1, name.encode(), value, ptype)))
        (pv,) = link.answers("PARAM_VALUE")
        assert pv.param_id == name and pv.param_count == len(px4.PARAMS)
        return pv

    pv = param_set("MPC_XY_CRUISE", 2.0, 9)                      # MAV_PARAM_TYPE_REAL32
    assert pv.param_value == 2.0 and v.state.params["MPC_XY_CRUISE"] == 2.0
    assert pv.param_index == list(px4.PARAMS).index("MPC_XY_CRUISE")
    pv = param_set("MPC_XY_CRUISE", 20.5, 9)                     # above its 20 m/s: answered with the value in force
    assert pv.param_value == 2.0 and v.statustexts[-1] == "MPC_XY_CRUISE must be in [0.05, 20]"
    assert param_set("MPC_XY_CRUISE", 20.0, 9).param_value == 20.0     # the bound itself is allowed
    assert param_set("MPC_XY_CRUISE", 0.05, 9).param_value == pytest.approx(0.05)
    # an INT32 (6) packed bytewise: the float whose bytes are the integer
    import struct
    zero_bits = struct.unpack("<f", struct.pack("<i", 0))[0]
    pv = param_set("GF_ENABLE", zero_bits, 6)
    assert v.state.params["GF_ENABLE"] == 0 and pv.param_type == 6
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 0
    one_bits = struct.unpack("<f", struct.pack("<i", 1))[0]
    param_set("GF_ENABLE", one_bits, 6)
    assert v.state.params["GF_ENABLE"] == 1
    param_set("GF_ENABLE", 0.0, 9)                               # an integer sent as a real: rounded
    assert v.state.params["GF_ENABLE"] == 0
    param_set("GF_ENABLE", 2.0, 9)
    assert v.state.params["GF_ENABLE"] == 0 and v.statustexts[-1] == "GF_ENABLE must be in [0, 1]"
    v.handle(link, frame(GROUND.param_set_encode(1, 1, b"NO_SUCH", 1.0, 9)))
    assert link.answers() == []


# --- telemetry and the battery --------------------------------------------------------------------------------------
def test_heartbeat_says_mode_armed_and_state():
    v, fleet, link = vehicle()
    v.send_message(0)
    (hb,) = link.answers("HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (2, 12, PX4_HOLD, 3)   # quad, PX4, STANDBY
    assert hb.base_mode & 1 and not hb.base_mode & 128                  # custom mode on, not armed
    result(v, link, ARM, 1.0)
    v.send_message(0)
    (hb,) = link.answers("HEARTBEAT")
    assert hb.base_mode & 128 and hb.system_status == 4                 # armed, ACTIVE
    fleet.model.crashed[0] = True
    v.send_message(0)
    assert link.answers("HEARTBEAT")[0].system_status == 5              # CRITICAL
    a, fleet_a, link_a = vehicle("ardupilot")
    a.send_message(0)
    (hb,) = link_a.answers("HEARTBEAT")
    assert (hb.autopilot, hb.custom_mode) == (3, 5)                      # ARDUPILOTMEGA, LOITER


def test_positions_in_the_local_ned_frame_and_globally():
    v, fleet, link = vehicle(origin=(1.0, 2.0, 0.25))
    # arena ENU (4, 3, 1.25), velocity ENU (0.5, -0.3, 0.2), nose north (ENU yaw 90)
    s = math.sqrt(0.5)
    fleet._rows[0] = ([4.0, 3.0, 1.25], [0.5, -0.3, 0.2], [s, 0.0, 0.0, s], [0.1, 0.2, 0.3])
    fleet._positions[0] = (4.0, 3.0, 1.25)
    fleet.model.time = 12.3456
    v.send_message(32)
    (lp,) = link.answers("LOCAL_POSITION_NED")
    assert lp.time_boot_ms == 12345
    assert [lp.x, lp.y, lp.z] == pytest.approx([1.0, 3.0, -1.0]) and [lp.vx, lp.vy, lp.vz] == pytest.approx(
        [-0.3, 0.5, -0.2])
    v.send_message(33)
    (gp,) = link.answers("GLOBAL_POSITION_INT")
    lat, lon, alt = fleet.home.enu_to_geodetic([4.0, 3.0, 1.25])
    assert (gp.lat, gp.lon, gp.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000))
    assert gp.relative_alt == 1000 and (gp.vx, gp.vy, gp.vz) == (-30, 50, -20) and gp.hdg == 0
    fleet._rows[0] = ([4.0, 3.0, 1.25], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0])   # nose west
    v.send_message(33)
    assert link.answers("GLOBAL_POSITION_INT")[0].hdg == 27000
    v.send_message(30)
    (att,) = link.answers("ATTITUDE")
    assert att.yaw == pytest.approx(-math.pi / 2) and [att.rollspeed, att.pitchspeed, att.yawspeed] == [0, 0, 0]
    v.send_message(242)
    (home,) = link.answers("HOME_POSITION")
    assert [home.x, home.y, home.z] == pytest.approx([0.0, 0.0, 0.0])
    v.send_message(85)
    (pt,) = link.answers("POSITION_TARGET_LOCAL_NED")
    assert [pt.x, pt.y, pt.z] == pytest.approx([0.0, 0.0, 0.0])            # holding home


def test_time_boot_wraps_at_32_bits():
    v, fleet, link = vehicle()
    fleet.model.time = 2 ** 32 / 1000 + 1.5
    assert v.state.time_boot_ms() == 1500


def test_battery_drains_over_ten_minutes_of_flight_only():
    v, fleet, link = vehicle()
    result(v, link, ARM, 1.0)
    for _ in range(100):
        v.tick()                                                       # on the ground: no drain
    assert v.state.battery == 1.0 and v.state.flight_s == 0.0
    put(fleet, (1.0, 2.0, 1.0))
    v.state.flight_s = 299.99
    v.tick()
    assert v.state.flight_s == pytest.approx(300.0) and v.state.battery == pytest.approx(0.5)
    v.send_message(1)
    (ss,) = link.answers("SYS_STATUS")
    assert ss.voltage_battery == int(1000 * 4 * (3.5 + 0.7 * 0.5)) and ss.battery_remaining == 50
    assert ss.current_battery == 500                                   # armed: 5 A (cA)
    v.state.flight_s = 700.0
    v.tick()
    assert v.state.battery == 0.0


# --- the mission protocol and the mission's flight --------------------------------------------------------------------
def item(seq, x, y, z, frame_id=1, cmd=16, radius=0.0, mission_type=0):
    """MISSION_ITEM_INT from the ground station (frame 1: LOCAL_NED, x / y in 1e-4 m)."""
    return frame(GROUND.mission_item_int_encode(1, 1, seq, frame_id, cmd, 0, 1, 0.0, radius, 0.0, math.nan, x, y, z,
                                                mission_type))


def upload(v, link, items):
    """The whole upload as a ground station does it; returns the vehicle's MISSION_ACK."""
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, len(items), 0)))
    for k, it in enumerate(items):
        v.mission_protocol.resend_upload_request()
        (req,) = link.answers("MISSION_REQUEST_INT")
        assert (req.seq, req.target_system, req.target_component) == (k, 255, 190)
        v.handle(link, it)
    acks = link.answers("MISSION_ACK")
    return acks[-1] if acks else None


def test_mission_upload_stores_the_items_and_acks():
    v, fleet, link = vehicle()
    ack = upload(v, link, [item(0, 10000, 0, -1.0), item(1, 10000, 20000, -1.0, radius=0.3)])
    assert (ack.type, ack.target_system, ack.target_component, ack.mission_type) == (0, 255, 190, 0)
    assert [(i.seq, i.x, i.y, i.z) for i in v.mission] == [(0, 10000, 0, -1.0), (1, 10000, 20000, -1.0)]
    assert v.state.last_upload_ack == (2, 0) and v.state.upload is None
    # the last item again after the end (our ack was lost): the ack again
    v.handle(link, item(1, 10000, 20000, -1.0))
    assert link.answers("MISSION_ACK")[0].type == 0
    # count 0 clears
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, 0, 0)))
    assert link.answers("MISSION_ACK")[0].type == 0 and v.mission == []
    # a fence upload is not ours
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, 3, 1)))
    (ack,) = link.answers("MISSION_ACK")
    assert (ack.type, ack.mission_type) == (3, 1) and v.state.upload is None


def test_mission_items_out_of_order_or_outside_are_refused_by_name():
    v, fleet, link = vehicle(GF_N_MAX=5.0, GF_E_MIN=-2.0, GF_ALT_MAX=3.0)
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, 2, 0)))
    v.mission_protocol.resend_upload_request()
    link.answers()
    v.handle(link, item(1, 0, 0, -1.0))                          # seq 1 before 0: ask for 0 again, store nothing
    assert v.state.upload.next_seq == 0 and v.state.upload.deadline == 0.0
    v.handle(link, item(0, 60000, 0, -1.0))                      # 6 m north, the fence ends at 5
    (ack,) = link.answers("MISSION_ACK")
    assert ack.type == 10 and v.state.upload is None              # MAV_MISSION_INVALID_PARAM5_X
    assert v.statustexts[-1] == "mission item 0 refused: outside geofence (north 6.00 m outside [-1000, 5])"
    for it, result in ((item(0, 0, -30000, -1.0), 11), (item(0, 0, 0, -3.5), 12), (item(0, 0, 0, -1.0, frame_id=8), 2)):
        assert upload(v, link, [it]).type == result               # east: PARAM6_Y; altitude: PARAM7; BODY_NED frame
    assert "frame 8 is not supported" in v.statustexts[-1]
    assert upload(v, link, [item(0, 0, 0, 0.0, cmd=178)]).type == 0   # a DO_ command: stored, not judged


def test_mission_item_targets_in_each_frame():
    v, fleet, link = vehicle(origin=(1.0, 2.0, 0.5))
    put(fleet, (1.5, 2.5, 1.25))
    m = v.mission_protocol
    lat, lon, _ = fleet.home.enu_to_geodetic([3.0, 4.0, 0.0])

    def target(frame_id, x, y, z, cmd=16):
        return m.item_target(MissionItem(0, frame_id, cmd, 0, 1, 0, 0, 0, 0, x, y, z)).tolist()

    assert target(1, 15000, -5000, -1.0) == pytest.approx([0.5, 3.5, 1.5])                 # LOCAL_NED, 1e-4 m
    assert target(6, round(lat * 1e7), round(lon * 1e7), 0.75) == pytest.approx([3.0, 4.0, 1.25], abs=0.02)   # rel
    assert target(0, round(lat * 1e7), round(lon * 1e7), 488.0 + 2.0) == pytest.approx([3.0, 4.0, 2.0], abs=0.02)
    assert target(6, 0, 0, math.nan) == [1.5, 2.5, 1.25]                                    # nothing given: here
    assert target(2, 0, 0, 5.0) == [1.5, 2.5, 1.25]                                         # MAV_FRAME_MISSION
    assert target(6, 0, 0, 1.0, cmd=20) == [1.0, 2.0, 1.25]                                 # RTL: home, this height
    assert target(6, 0, 0, 1.0, cmd=21) == [1.5, 2.5, 0.0]                                  # LAND: the ground


def test_mission_download_and_set_current():
    v, fleet, link = vehicle()
    upload(v, link, [item(0, 10000, 0, -1.0), item(1, 0, 10000, -1.0)])
    link.answers()
    v.handle(link, frame(GROUND.mission_request_list_encode(1, 1, 0)))
    assert link.answers("MISSION_COUNT")[0].count == 2
    v.handle(link, frame(GROUND.mission_set_current_encode(1, 1, 1)))
    assert v.state.mission_current == 1 and link.answers("MISSION_CURRENT")[0].seq == 1
    v.handle(link, frame(GROUND.mission_request_int_encode(1, 1, 1, 0)))
    (it,) = link.answers("MISSION_ITEM_INT")
    assert (it.seq, it.current, it.x, it.y, it.z, it.target_system) == (1, 1, 0, 10000, -1.0, 255)
    v.handle(link, frame(GROUND.mission_request_int_encode(1, 1, 0, 0)))
    assert link.answers("MISSION_ITEM_INT")[0].current == 0
    v.handle(link, frame(GROUND.mission_request_int_encode(1, 1, 2, 0)))   # past the end
    assert link.answers("MISSION_ACK")[0].type == 13                        # MAV_MISSION_INVALID_SEQUENCE
    v.handle(link, frame(GROUND.mission_set_current_encode(1, 1, 5)))     # out of range: unchanged
    assert v.state.mission_current == 1
    v.handle(link, frame(GROUND.mission_clear_all_encode(1, 1, 0)))
    assert v.mission == [] and link.answers("MISSION_ACK")[0].type == 0


def test_mission_flight_climbs_first_then_flies_each_item_to_its_radius():
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.0, NAV_ACC_RAD=0.25)
    upload(v, link, [item(0, 10000, 0, -1.0, radius=0.5), item(1, 10000, 10000, -1.0)])
    result(v, link, ARM, 1.0)
    assert result(v, link, MISSION_START) == ACCEPTED and v.mode == PX4_MISSION
    link.answers()
    v.tick()                                                        # on the ground: climb over the start first
    assert v.state.mission_phase == "climb" and v.target.tolist() == [1.0, 2.0, 1.0]
    put(fleet, (1.0, 2.0, 0.96))
    v.tick()
    assert v.state.mission_phase == "items"                         # within 5 cm
    v.tick()
    assert v.target.tolist() == pytest.approx([1.0, 3.0, 1.0])      # item 0: 1 m north
    put(fleet, (1.0, 2.0 + 0.5, 1.0))                               # 0.5 m short: item 0's own radius 0.5
    v.tick()
    assert [m.seq for m in link.answers("MISSION_ITEM_REACHED")] == [0] and v.state.mission_current == 1
    v.tick()
    assert v.target.tolist() == pytest.approx([2.0, 3.0, 1.0])      # item 1: 1 m north, 1 m east
    put(fleet, (2.0, 3.0 - 0.26, 1.0))
    v.tick()
    assert v.state.mission_current == 1 and not v.state.mission_done   # radius 0 given: NAV_ACC_RAD 0.25
    put(fleet, (2.0, 3.0 - 0.25, 1.0))
    v.tick()
    msgs = link.answers()
    assert v.state.mission_done and [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"] == [1]
    cur = [m for m in msgs if m.get_type() == "MISSION_CURRENT"]
    assert cur and cur[-1].mission_state == 5 and cur[-1].total == 2   # MISSION_STATE_COMPLETE


def test_a_land_item_ends_the_mission_landing_and_ardupilot_skips_home():
    v, fleet, link = vehicle()
    upload(v, link, [item(0, 0, 0, -1.0, cmd=21)])
    result(v, link, ARM, 1.0)
    put(fleet, (1.0, 2.0, 1.0))
    result(v, link, MISSION_START)
    v.tick()
    assert v.state.mission_done and v.mode == PX4_LAND and v.target.tolist() == [1.0, 2.0, 0.0]
    a, fleet_a, link_a = vehicle("ardupilot", NAV_ACC_RAD=0.25)
    upload(a, link_a, [item(0, 0, 0, 0.0), item(1, 20000, 0, -1.0)])   # item 0: home
    result(a, link_a, ARM, 1.0)
    put(fleet_a, (1.0, 2.0, 1.0))
    result(a, link_a, SET_MODE, 1, 3)                                  # AUTO
    a.tick()
    a.tick()
    assert a.state.mission_current == 1 and a.target.tolist() == pytest.approx([1.0, 4.0, 1.0])


# --- more telemetry: landed state, battery, GPS, home, timesync, intervals, requests ---------------------------------
def test_landed_state_battery_gps_and_home():
    v, fleet, link = vehicle(origin=(1.0, 2.0, 0.0))
    v.send_message(245)
    assert link.answers("EXTENDED_SYS_STATE")[0].landed_state == 1              # ON_GROUND
    result(v, link, ARM, 1.0)
    put(fleet, (1.0, 2.0, 0.5))
    for mode, want in ((PX4_HOLD, 2), (PX4_LAND, 4), (PX4_TAKEOFF, 3), (PX4_OFFBOARD, 2)):   # IN_AIR, LANDING, TAKEOFF
        v.state.mode = mode
        v.send_message(245)
        assert link.answers("EXTENDED_SYS_STATE")[0].landed_state == want
    v.state.battery = 0.5
    v.send_message(147)
    (bs,) = link.answers("BATTERY_STATUS")
    assert bs.voltages[:4] == [int(1000 * (3.5 + 0.7 * 0.5))] * 4 and bs.voltages[4:] == [65535] * 6   # 4 cells
    assert bs.battery_remaining == 50 and bs.current_battery == 500
    put(fleet, (4.0, 6.0, 1.5), vel=(0.3, 0.4, 0.0))
    fleet.model.time = 2.5
    v.send_message(24)
    (gps,) = link.answers("GPS_RAW_INT")
    lat, lon, alt = fleet.home.enu_to_geodetic([4.0, 6.0, 1.5])
    assert (gps.lat, gps.lon, gps.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000))
    assert (gps.fix_type, gps.vel, gps.satellites_visible, gps.time_usec) == (3, 50, 12, 2500000)
    v.send_message(242)
    (hp,) = link.answers("HOME_POSITION")
    lat, lon, alt = fleet.home.enu_to_geodetic([1.0, 2.0, 0.0])
    assert (hp.latitude, hp.longitude, hp.altitude) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000))
    v.send_message(148)
    (ver,) = link.answers("AUTOPILOT_VERSION")
    assert ver.flight_sw_version == (1 << 24) | (14 << 16) | 255 and ver.uid == 0x56495045520000 + 1
    assert ver.capabilities & 4 and ver.capabilities & 8192                     # MISSION_INT, MAVLINK2


def test_timesync_answers_requests_only():
    v, fleet, link = vehicle()
    fleet.model.time = 1.25
    v.handle(link, frame(GROUND.timesync_encode(0, 777)))
    (ts,) = link.answers("TIMESYNC")
    assert (ts.tc1, ts.ts1) == (1250000000, 777)                               # ns of simulation time
    v.handle(link, frame(GROUND.timesync_encode(5, 777)))                       # an answer: not answered
    assert link.answers() == []


def test_telemetry_goes_out_at_its_intervals_on_simulation_time():
    v, fleet, link = vehicle()
    s = v.state
    s.intervals = {0: 1.0, 30: 0.25, 24: -1.0}
    s.next_due = {0: 0.0, 30: 0.0, 24: 0.0}
    counts = {"HEARTBEAT": 0, "ATTITUDE": 0, "GPS_RAW_INT": 0}
    for k in range(201):                                                        # 0 .. 2.0 s in 10 ms ticks
        fleet.model.time = k * 0.01
        v.send_telemetry()
        for m in link.answers():
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts == {"HEARTBEAT": 3, "ATTITUDE": 9, "GPS_RAW_INT": 0}          # t = 0, 1, 2 and every 0.25 s
    fleet.model.time = 10.0                                                     # a jump: once, then on from there
    v.send_telemetry()
    assert len(link.answers("HEARTBEAT")) == 1 and s.next_due[0] == pytest.approx(11.0)


def test_requested_messages_are_acked_then_sent():
    v, fleet, link = vehicle()
    v.handle(link, frame(GROUND.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)))   # REQUEST_MESSAGE
    msgs = link.answers()
    assert [m.get_type() for m in msgs] == ["COMMAND_ACK", "HOME_POSITION"] and msgs[0].result == 0
    assert result(v, link, 512, 9999) == UNSUPPORTED
    v.handle(link, frame(GROUND.command_long_encode(1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)))     # capabilities
    assert [m.get_type() for m in link.answers()] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    v.handle(link, frame(GROUND.command_long_encode(1, 1, 410, 0, 0, 0, 0, 0, 0, 0, 0)))     # GET_HOME_POSITION
    assert [m.get_type() for m in link.answers()] == ["COMMAND_ACK", "HOME_POSITION"]


def test_parameter_list_and_reads():
    v, fleet, link = vehicle()
    names = list(px4.PARAMS)
    v.handle(link, frame(GROUND.param_request_list_encode(1, 1)))
    values = link.answers("PARAM_VALUE")
    assert [pv.param_id for pv in values] == names and [pv.param_index for pv in values] == list(range(len(names)))
    assert all(pv.param_count == len(names) for pv in values)
    v.handle(link, frame(GROUND.param_request_read_encode(1, 1, b"", 2)))       # by index
    assert link.answers("PARAM_VALUE")[0].param_id == names[2]
    v.handle(link, frame(GROUND.param_request_read_encode(1, 1, b"NAV_ACC_RAD", -1)))   # by name
    (pv,) = link.answers("PARAM_VALUE")
    assert pv.param_id == "NAV_ACC_RAD" and pv.param_value == pytest.approx(0.1)
    v.handle(link, frame(GROUND.param_request_read_encode(1, 1, b"", len(names))))     # past the end: nothing
    v.handle(link, frame(GROUND.param_request_read_encode(1, 1, b"NOPE", -1)))
    assert link.answers() == []


# --- start_fleet's contract -------------------------------------------------------------------------------------------
def test_start_fleet_refusals():
    from viper_sim.errors import ConfigError
    from viper_sim.mavlink.vehicle import start_fleet
    from viper_sim.mavlink.vehicle.fleet import _speed_factor

    cases = [
        (dict(count=0), "vehicle count must be an integer in 1..200, got 0."),
        (dict(count=201), "vehicle count must be an integer in 1..200, got 201."),
        (dict(count=True), "vehicle count must be an integer in 1..200, got True."),
        (dict(count=1, model="gazebo"), "vehicle model must be one of ('kinematic', 'mujoco'), got 'gazebo'."),
        (dict(count=1, port_base=1023), "port_base must be an integer in 1024..65534, got 1023."),
        (dict(count=3, port_base=65533), "port_base must be an integer in 1024..65532, got 65533."),
        (dict(count=1, gcs_port=80), "gcs_port must be an integer in 1024..65535, got 80."),
        (dict(count=2, starts_enu=np.zeros((3, 3))), "starts_enu must be a finite (2, 3) array of arena metres, got "
                                                     "shape (3, 3)."),
        (dict(count=1, autopilot="inav"), "autopilot must be one of px4, ardupilot, got 'inav'."),
        (dict(count=1, local_frame="world"), "local_frame must be takeoff or arena, got 'world'."),
        (dict(count=1, params={"NO_SUCH": 1}), "vehicle parameter 'NO_SUCH' is unknown; known: "
                                               + ", ".join(px4.PARAMS) + "."),
    ]
    for kw, sentence in cases:
        with pytest.raises(ConfigError) as err:
            start_fleet(**kw)
        assert str(err.value) == sentence
    occ = OccupancyMap(np.ones((4, 4), np.uint8), cell_size=0.5, origin=(0.25, 0.25), name="solid")
    with pytest.raises(ConfigError, match=r"starts_enu \[\[1.0, 1.0\]\] \(arena metres\) are not all in free cells "
                                          r"of solid\."):
        start_fleet(1, occupancy_map=occ, starts_enu=[[1.0, 1.0, 0.0]])
    assert _speed_factor("max") == math.inf and _speed_factor("realtime") == 1.0 and _speed_factor(3) == 3.0
    for bad in (0, -1.0, math.nan, True, "fast"):
        with pytest.raises(ConfigError) as err:
            _speed_factor(bad)
        assert str(err.value) == (f"speed must be 'realtime', 'max' or a positive number of times real time, got "
                                  f"{bad!r}.")


def test_a_fleets_frames_ports_and_fences():
    from mavlink_peers import free_udp_ports

    from viper_sim.mavlink.vehicle import start_fleet

    occ = OccupancyMap(np.zeros((8, 8), np.uint8), cell_size=0.5, origin=(0.25, 0.25), name="open")   # 4 m x 4 m
    base = free_udp_ports(2)
    starts = np.array([[0.5, 0.5, 0.0], [1.5, 1.0, 0.0]])                           # map (1, 1) and (3, 2)
    with start_fleet(2, occupancy_map=occ, starts_enu=starts, port_base=base, arena_scale=0.5, alt_max_m=1.5,
                     airframe="x500") as fleet:
        assert fleet.ports() == [base, base + 1] and [v.sysid for v in fleet.vehicles] == [1, 2]
        assert fleet.origins_enu.tolist() == starts.tolist() and fleet.cells == 4      # each from its take-off point
        p = fleet.vehicles[1].params                                                   # the map is 2 m x 2 m arena
        assert (p["GF_N_MIN"], p["GF_N_MAX"], p["GF_E_MIN"], p["GF_E_MAX"], p["GF_ALT_MAX"]) == pytest.approx(
            (-1.0, 1.0, -1.5, 0.5, 1.5))
        assert p["MIS_TAKEOFF_ALT"] == 2.5                                             # the x500's default
    with start_fleet(2, starts_enu=starts, port_base=base, local_frame="arena") as fleet:
        assert fleet.origins_enu.tolist() == [[0.0] * 3] * 2                           # one shared frame
        assert fleet.vehicles[1].state.home_point.tolist() == [1.5, 1.0, 0.0] and fleet.cells == 1
        assert fleet.vehicles[1].params["GF_N_MAX"] == 1000.0                          # no map: the default box


def test_a_shared_arena_frame_keeps_home_apart_from_the_origin():
    """local_frame="arena": LOCAL_POSITION_NED from the arena origin, home still the take-off point."""
    v, fleet, link = vehicle(origin=(0.0, 0.0, 0.0), home=(1.0, 2.0, 0.25), MIS_TAKEOFF_ALT=1.0)
    put(fleet, (1.0, 2.0, 0.25))
    fleet._rows[0] = ([1.0, 2.0, 1.25], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    v.send_message(242)
    (hp,) = link.answers("HOME_POSITION")
    assert [hp.x, hp.y, hp.z] == pytest.approx([2.0, 1.0, -0.25])          # home in the shared local NED frame
    v.send_message(33)
    assert link.answers("GLOBAL_POSITION_INT")[0].relative_alt == 1000      # 1 m above home, not 1.25 m
    v.send_message(32)
    assert link.answers("LOCAL_POSITION_NED")[0].z == pytest.approx(-1.25)  # from the arena origin
    result(v, link, ARM, 1.0)
    result(v, link, TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan)
    assert v.target.tolist() == pytest.approx([1.0, 2.0, 1.25])            # 1 m above home
    put(fleet, (3.0, 4.0, 1.25))
    result(v, link, RTL)
    assert v.target.tolist() == [1.0, 2.0, 1.25]                            # home's x, y


def test_mission_upload_retries_then_gives_up_and_takes_float_items():
    from viper_sim.mavlink.vehicle import MISSION_RETRIES, MISSION_TIMEOUT_S

    assert (MISSION_RETRIES, MISSION_TIMEOUT_S) == (10, 0.25)
    v, fleet, link = vehicle()
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, 1, 0)))
    m = v.mission_protocol
    m.resend_upload_request()
    assert [r.seq for r in link.answers("MISSION_REQUEST_INT")] == [0]
    m.resend_upload_request()                                       # not yet due (wall time): nothing
    assert link.answers() == []
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, 1, 0)))  # the count again before any item: ask now
    m.resend_upload_request()
    assert [r.seq for r in link.answers("MISSION_REQUEST_INT")] == [0]
    assert v.state.upload.retries == 0                              # asked at once: not a retry
    for k in range(1, MISSION_RETRIES + 1):
        v.state.upload.deadline = 1.0                               # due (wall time long past)
        m.resend_upload_request()
        assert v.state.upload.retries == k
    link.answers()
    v.state.upload.deadline = 1.0
    m.resend_upload_request()                                       # silent after 10 retries: cancelled
    (ack,) = link.answers("MISSION_ACK")
    assert ack.type == 15 and v.state.upload is None and v.statustexts[-1] == "mission upload timed out"
    # MISSION_ITEM (floats): local metres and global degrees stored as MISSION_ITEM_INT would carry them
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, 2, 0)))
    m.resend_upload_request()
    v.handle(link, frame(GROUND.mission_item_encode(1, 1, 0, 1, 16, 0, 1, 0, 0, 0, 0, 1.5, -0.25, -1.0, 0)))
    m.resend_upload_request()
    v.handle(link, frame(GROUND.mission_item_encode(1, 1, 1, 6, 16, 0, 1, 0, 0, 0, 0, 47.3977, 8.5456, 1.0, 0)))
    assert link.answers("MISSION_ACK")[-1].type == 0
    a, b = v.mission
    assert (a.x, a.y, a.z) == (15000, -2500, -1.0)
    assert (b.x, b.y) == (round(float(np.float32(47.3977)) * 1e7), round(float(np.float32(8.5456)) * 1e7))


# --- fifth session (issue 27 mutation survivors): telemetry fields, statements, addressing, counters ----------------


def test_telemetry_fields_that_are_constants_or_scaled():
    v, fleet, link = vehicle(origin=(1.0, 2.0, 0.0))
    # body rates FLU (0.1, 0.2, 0.3) rad/s are FRD (0.1, -0.2, -0.3)
    fleet._rows[0] = ([1.0, 2.0, 0.0], [0.0, 2.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.1, 0.2, 0.3])
    fleet._positions[0] = (1.0, 2.0, 0.0)
    v.send_message(30)
    (att,) = link.answers("ATTITUDE")
    assert [att.rollspeed, att.pitchspeed, att.yawspeed] == pytest.approx([0.1, -0.2, -0.3])
    v.send_message(33)  # 2 m/s north (ENU y): vx 200 cm/s
    (gp,) = link.answers("GLOBAL_POSITION_INT")
    assert (gp.vx, gp.vy, gp.vz) == (200, 0, 0)
    v.state.battery = 0.8
    v.send_message(1)
    (ss,) = link.answers("SYS_STATUS")
    assert ss.battery_remaining == 80
    assert (ss.drop_rate_comm, ss.errors_comm, ss.errors_count1, ss.errors_count2, ss.errors_count3,
            ss.errors_count4) == (0, 0, 0, 0, 0, 0)
    v.send_message(147)
    (bs,) = link.answers("BATTERY_STATUS")
    assert bs.id == 0 and bs.current_battery == 50 and bs.battery_remaining == 80  # disarmed: 0.5 A
    fleet.model.time = 2.5
    v.send_message(242)
    (hp,) = link.answers("HOME_POSITION")
    assert (hp.approach_x, hp.approach_y, hp.approach_z) == (0.0, 0.0, 0.0) and hp.time_usec == 2500000
    v.send_message(85)
    (pt,) = link.answers("POSITION_TARGET_LOCAL_NED")
    assert (pt.vx, pt.vy, pt.vz, pt.afx, pt.afy, pt.afz, pt.yaw, pt.yaw_rate) == (0, 0, 0, 0, 0, 0, 0, 0)
    v.send_message(148)
    (ver,) = link.answers("AUTOPILOT_VERSION")
    assert list(ver.flight_custom_version) == [0] * 8


def test_command_acks_carry_no_progress_and_component_2_is_not_the_autopilot():
    v, fleet, link = vehicle()
    ack = command(v, link, ARM, 1.0)
    assert ack.result == ACCEPTED and ack.progress == 0 and ack.result_param2 == 0
    assert command(v, link, ARM, 0.0, target=(1, 2)) is None and v.armed  # component 2: a camera, not us
    assert command(v, link, ARM, 0.0, target=(1, 1)).result == ACCEPTED and not v.armed


def test_a_crash_is_said_once_at_once_with_what_was_touched_and_a_critical_heartbeat():
    from types import SimpleNamespace

    v, fleet, link = vehicle()
    fleet.model.sim = SimpleNamespace(crash_events=[SimpleNamespace(drone=1, other="drone 0"),
                                                    SimpleNamespace(drone=0, other="wall_7")])
    fleet.model.crashed[0] = True
    v.tick()
    msgs = link.answers()
    texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert [(t.text, t.severity) for t in texts] == [("crash: touching wall_7", 2)]  # MAV_SEVERITY_CRITICAL
    assert [m.system_status for m in msgs if m.get_type() == "HEARTBEAT"] == [5]  # MAV_STATE_CRITICAL, now
    v.tick()
    assert link.answers("STATUSTEXT") == []
    fleet.model.sim = None  # no simulator events to read: the obstacle is not named
    assert v.state.crash_contact() == "an obstacle"


def test_statements_carry_their_severity():
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.0, GF_ALT_MAX=0.5)
    result(v, link, ARM, 1.0)
    link.answers()
    v.handle(link, frame(GROUND.command_long_encode(1, 1, TAKEOFF, 0, 0, 0, 0, 0, 0, 0, math.nan)))
    msgs = link.answers()
    assert [m.result for m in msgs if m.get_type() == "COMMAND_ACK"] == [DENIED]
    (t,) = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert t.text.startswith("geofence: ") and t.severity == 4  # MAV_SEVERITY_WARNING
    v, fleet, link = vehicle(COM_OF_LOSS_T=1.0)
    result(v, link, ARM, 1.0)
    put(fleet, (1.0, 2.0, 1.0))
    setpoint(v, link, 0.0, 0.0, -1.0, mask=0b111000)
    v.state.mode = PX4_OFFBOARD
    v.state.setpoint_wall_times[-1] = -1e9
    fleet.model.time = 1.02
    link.answers()
    v.tick()
    (t,) = link.answers("STATUSTEXT")
    assert t.text == "offboard setpoints lost: HOLD (failsafe)" and t.severity == 2  # CRITICAL


def test_parameter_zero_is_read_by_index_and_a_name_in_bad_bytes_is_read_with_replacements():
    from types import SimpleNamespace

    from viper_sim.mavlink.vehicle.parameters import _param_name

    v, fleet, link = vehicle()
    v.handle(link, frame(GROUND.param_request_read_encode(1, 1, b"", 0)))
    (pv,) = link.answers("PARAM_VALUE")
    assert pv.param_id == list(px4.PARAMS)[0] and pv.param_index == 0
    assert _param_name(SimpleNamespace(param_id=b"MPC\xff")) == "MPC\ufffd"
    assert _param_name(SimpleNamespace(param_id="NAV_ACC_RAD")) == "NAV_ACC_RAD"


def test_received_messages_and_handler_errors_are_counted(monkeypatch):
    import viper_sim.mavlink.vehicle.sim_vehicle as sv

    v, fleet, link = vehicle()
    queue = [[frame(GROUND.heartbeat_encode(6, 8, 0, 0, 0)), frame(GROUND.timesync_encode(0, 5))], None]
    monkeypatch.setattr(sv, "recv_datagram", lambda lk: queue.pop(0))
    v.poll()
    assert v.state.messages_in == 2 and v.state.errors == 0
    queue[:] = [[frame(GROUND.timesync_encode(0, 5))], None]

    def broken(link, msg):
        raise ValueError("fuzzed")

    monkeypatch.setattr(v, "handle", broken)
    v.poll()
    assert v.state.messages_in == 3 and v.state.errors == 1


def test_a_descent_is_flown_at_the_landing_speed_and_a_climb_at_the_climb_speed():
    v, fleet, link = vehicle(MPC_Z_VEL_MAX_UP=1.5, MPC_LAND_SPEED=0.4)
    put(fleet, (1.0, 2.0, 1.0))
    v.state.fly_to(np.array([1.0, 2.0, 0.5]))
    assert fleet.model.orders[-1][0] == "position" and fleet.model.orders[-1][4] == 0.4
    v.state.fly_to(np.array([1.0, 2.0, 1.0]))  # level: the climb speed (target not below)
    assert fleet.model.orders[-1][4] == 1.5


# --- sixth session (issue 27 mutation survivors, second pass) ---------------------------------------------------------
POSITION_TARGET = 85          # MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: not streamed by default
MISSION_CURRENT_ID = 42


def two_link_vehicle():
    fleet = Fleet()
    a, b = Link(), Link()
    v = SimVehicle(0, fleet, [a, b], np.array(ORIGIN), {name: spec[0] for name, spec in px4.PARAMS.items()})
    return v, fleet, a, b


def test_an_interval_for_no_message_id_is_unsupported_and_a_new_one_is_due_at_once():
    v, fleet, link = vehicle()
    before = dict(v.state.intervals)
    assert result(v, link, INTERVAL, math.nan, 100000.0) == UNSUPPORTED   # no message id given
    assert v.state.intervals == before
    fleet.model.time = 0.5
    assert POSITION_TARGET not in v.state.intervals
    assert result(v, link, INTERVAL, POSITION_TARGET, 500000.0) == ACCEPTED   # every 0.5 s from now on
    link.answers()
    v.send_telemetry()
    assert len(link.answers("POSITION_TARGET_LOCAL_NED")) == 1           # due at once
    # its next time: a whole interval later (the first one was due at 0 and is sent a full interval late)
    for t, sent in ((0.51, 0), (0.99, 0), (1.0, 1), (1.25, 0)):
        fleet.model.time = t
        v.send_telemetry()
        assert len(link.answers("POSITION_TARGET_LOCAL_NED")) == sent, t


def test_a_requested_message_goes_back_on_the_asking_link_after_a_broadcast_ack():
    v, fleet, a, b = two_link_vehicle()
    v.handle(a, frame(GROUND.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)))   # REQUEST_MESSAGE home
    msgs = a.answers()
    assert [m.get_type() for m in msgs] == ["COMMAND_ACK", "HOME_POSITION"]
    ack = msgs[0]
    assert (ack.command, ack.result, ack.progress, ack.result_param2, ack.target_system, ack.target_component) == (
        512, ACCEPTED, 0, 0, 0, 0)
    assert b.answers() == []
    v.handle(b, frame(GROUND.mission_set_current_encode(1, 1, 0)))       # MISSION_CURRENT: the asking link only
    assert [m.get_type() for m in b.answers()] == ["MISSION_CURRENT"] and a.answers() == []


def test_a_finished_mission_started_again_starts_from_item_0_and_takeoff_by_mode_climbs():
    v, fleet, link = vehicle()
    upload(v, link, [item(0, 10000, 0, -1.0), item(1, 0, 10000, -1.0)])
    result(v, link, ARM, 1.0)
    v.state.mission_current, v.state.mission_done = 1, True            # flown to its end
    assert result(v, link, MISSION_START) == ACCEPTED
    assert v.state.mission_current == 0 and not v.state.mission_done and v.state.mission_phase == "start"
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.5)
    result(v, link, ARM, 1.0)
    assert result(v, link, SET_MODE, 1, 4, 2) == ACCEPTED              # AUTO.TAKEOFF as a mode
    assert v.mode == PX4_TAKEOFF and v.target.tolist() == [1.0, 2.0, 1.5]


def test_a_mission_item_sent_as_mission_item_keeps_its_acceptance_radius():
    v, fleet, link = vehicle()
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, 1, 0)))
    v.mission_protocol.resend_upload_request()
    link.answers()
    # MISSION_ITEM (floats): LOCAL_NED x 1 m north, y 0.5 m east, 1 m up; radius 0.4 m
    v.handle(link, frame(GROUND.mission_item_encode(1, 1, 0, 1, 16, 0, 1, 0.0, 0.4, 0.0, math.nan, 1.0, 0.5, -1.0, 0)))
    assert link.answers("MISSION_ACK")[0].type == 0
    (it,) = v.mission
    assert (it.seq, it.x, it.y, it.z, it.param2) == (0, 10000, 5000, -1.0, pytest.approx(0.4))


def test_items_outside_an_upload_and_the_refusal_said_again():
    v, fleet, link = vehicle(GF_N_MAX=5.0)
    v.handle(link, item(0, 10000, 0, -1.0))                             # no upload ever: ignored
    assert link.answers() == [] and v.mission == [] and v.state.errors == 0
    assert upload(v, link, [item(0, 60000, 0, -1.0)]).type == 10        # 6 m north: MAV_MISSION_INVALID_PARAM5_X
    v.handle(link, item(0, 60000, 0, -1.0))                             # the item again: our refusal was lost
    assert [a.type for a in link.answers("MISSION_ACK")] == [10]


def test_a_mission_uploaded_in_mission_mode_is_flown_from_its_start_and_a_cleared_one_holds():
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.0)
    upload(v, link, [item(0, 10000, 0, -1.0)])
    result(v, link, ARM, 1.0)
    assert result(v, link, MISSION_START) == ACCEPTED
    upload(v, link, [item(0, 0, 10000, -1.0)])                          # a new mission, still on the ground
    assert v.mode == PX4_MISSION
    v.tick()
    assert v.state.mission_phase == "climb" and v.target.tolist() == [1.0, 2.0, 1.0]   # climbs first, over here
    v.handle(link, frame(GROUND.mission_clear_all_encode(1, 1, 0)))
    assert v.mission == [] and v.mode == PX4_HOLD


def test_an_upload_request_is_said_again_exactly_at_its_deadline(monkeypatch):
    import viper_sim.mavlink.vehicle.mission as M

    clock = [1024.0]
    monkeypatch.setattr(M, "time", type("T", (), {"monotonic": staticmethod(lambda: clock[0])}))
    v, fleet, link = vehicle()
    v.handle(link, frame(GROUND.mission_count_encode(1, 1, 2, 0)))
    v.mission_protocol.resend_upload_request()                         # asked at once
    assert [m.seq for m in link.answers("MISSION_REQUEST_INT")] == [0]
    clock[0] = 1024.125
    v.mission_protocol.resend_upload_request()
    assert link.answers("MISSION_REQUEST_INT") == []                   # within MISSION_TIMEOUT_S
    clock[0] = 1024.25                                                  # exactly 0.25 s later: its time has come
    v.mission_protocol.resend_upload_request()
    assert [m.seq for m in link.answers("MISSION_REQUEST_INT")] == [0] and v.state.upload.retries == 1


def test_requests_of_another_mission_type_are_answered_for_that_type():
    v, fleet, link = vehicle()
    upload(v, link, [item(0, 10000, 0, -1.0), item(1, 0, 10000, -1.0)])
    link.answers()
    v.handle(link, frame(GROUND.mission_request_list_encode(1, 1, 0)))
    (c,) = link.answers("MISSION_COUNT")
    assert (c.count, c.mission_type, c.target_system, c.target_component) == (2, 0, 255, 190)
    v.handle(link, frame(GROUND.mission_request_list_encode(1, 1, 1)))   # the fence: none here
    (c,) = link.answers("MISSION_COUNT")
    assert (c.count, c.mission_type, c.target_system, c.target_component) == (0, 1, 255, 190)
    v.handle(link, frame(GROUND.mission_request_int_encode(1, 1, 0, 1)))  # fence item 0: no such item
    msgs = link.answers()
    assert [m.get_type() for m in msgs] == ["MISSION_ACK"]
    assert (msgs[0].type, msgs[0].mission_type, msgs[0].target_system) == (13, 1, 255)   # INVALID_SEQUENCE


def test_a_mission_starting_with_a_takeoff_item_climbs_to_the_higher_of_the_two_heights():
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.0)
    upload(v, link, [item(0, 0, 0, -2.0, cmd=22), item(1, 10000, 0, -2.0)])   # NAV_TAKEOFF to 2 m, then 1 m north
    result(v, link, ARM, 1.0)
    result(v, link, MISSION_START)
    v.tick()
    assert v.state.mission_phase == "climb" and v.target.tolist() == [1.0, 2.0, 2.0]
    v, fleet, link = vehicle(MIS_TAKEOFF_ALT=1.0)
    upload(v, link, [item(0, 0, 0, -0.5, cmd=22)])                       # lower than MIS_TAKEOFF_ALT: 1 m
    result(v, link, ARM, 1.0)
    result(v, link, MISSION_START)
    v.tick()
    assert v.target.tolist() == [1.0, 2.0, 1.0]


def test_mission_current_says_not_started_active_and_paused():
    v, fleet, link = vehicle()
    upload(v, link, [item(0, 10000, 0, -1.0)])
    result(v, link, ARM, 1.0)

    def state():
        link.answers()
        v.send_message(MISSION_CURRENT_ID)
        return link.answers("MISSION_CURRENT")[0].mission_state

    assert state() == 2                                                 # MISSION_STATE_NOT_STARTED
    result(v, link, MISSION_START)
    assert state() == 3                                                 # ACTIVE
    assert result(v, link, SET_MODE, 1, 4, 3) == ACCEPTED               # AUTO.LOITER: HOLD
    assert state() == 4                                                 # PAUSED


def test_a_setpoint_that_ignores_position_and_velocity_is_not_taken():
    v, fleet, link = vehicle()
    result(v, link, ARM, 1.0)
    setpoint(v, link, 0.0, 0.0, -1.0, vx=1.0, mask=0b111111)             # x, y, z and vx, vy, vz all ignored
    assert v.state.setpoint is None and len(v.state.setpoint_times) == 0
    setpoint(v, link, 0.0, 0.0, -1.0, vx=1.0, mask=0b000111)             # velocity only
    pos, vel, _ = v.state.setpoint
    assert pos is None and vel.tolist() == [1.0, 0.0, 0.0]


def test_the_offboard_loss_failsafe_on_the_ground_keeps_the_target():
    v, fleet, link = vehicle(COM_OF_LOSS_T=1.0)
    result(v, link, ARM, 1.0)                                           # on the ground at (1, 2, 0)
    setpoint(v, link, 0.0, 0.0, -1.0, mask=0b111000)                    # 1 m above its origin
    v.state.mode = PX4_OFFBOARD
    v.tick()
    assert v.target.tolist() == [1.0, 2.0, 1.0]
    v.state.setpoint_wall_times[-1] = -1e9
    fleet.model.time = 1.02
    v.tick()
    assert v.mode == PX4_HOLD and v.target.tolist() == [1.0, 2.0, 1.0]   # not in the air: the target stays


def test_an_airframe_without_defaults_starts_with_px4s():
    p = starting_params("my_hexacopter", [np.zeros(3)], None, ArenaFrame(1.0), 1.5, None)
    assert p == [{name: spec[0] for name, spec in px4.PARAMS.items()}]


class _NoDrones:
    """A model with no drones whose fifth step fails."""

    n, dt = 0, 0.01

    def __init__(self):
        self.time, self.steps = 0.0, 0

    def positions(self):
        return np.zeros((0, 3))

    velocities = body_rates = positions

    def quaternions(self):
        return np.zeros((0, 4))

    def step(self):
        if self.steps == 4:
            raise RuntimeError("the model broke")
        self.steps += 1
        self.time += self.dt


def test_the_fleet_thread_counts_its_ticks_keeps_its_error_and_sleeps_when_select_fails(monkeypatch):
    from types import SimpleNamespace

    import viper_sim.mavlink.vehicle.fleet as F

    fleet = F.VehicleFleet(_NoDrones(), np.zeros((0, 3)), port_base=20000, gcs_port=None, home=GeodeticHome(),
                           speed="max", signing_key=None, tlog_dir=None, params=[])
    assert fleet._thread.name == "viper-vehicles" and fleet._thread.daemon
    fleet._thread.join(10.0)
    assert not fleet.running
    assert isinstance(fleet.error, RuntimeError) and str(fleet.error) == "the model broke"
    assert fleet.ticks == 4                                             # four steps done, the fifth failed

    class Stop:
        def __init__(self):
            self.waits = []

        def is_set(self):
            return False

        def wait(self, s):
            self.waits.append(s)

    def broken_select(*args):
        raise ValueError("file descriptor cannot be a negative integer (-1)")   # a socket closed under us

    monkeypatch.setattr(F, "select", SimpleNamespace(select=broken_select))
    fleet._stop = Stop()
    fleet._wait_answering(0.25)                                         # sleeps out what is left, then returns
    (left,) = fleet._stop.waits
    assert 0.0 < left <= 0.25


def test_start_fleet_boundaries_and_defaults():
    import inspect

    from viper_sim.errors import ConfigError
    from viper_sim.mavlink.vehicle import start_fleet

    speed = "speed must be 'realtime', 'max' or a positive number of times real time, got 'warp'."
    for kw in (dict(port_base=1024), dict(port_base=65534), dict(gcs_port=1024), dict(gcs_port=65535)):
        with pytest.raises(ConfigError) as err:                          # the ports pass: the speed is refused next
            start_fleet(1, speed="warp", **kw)
        assert str(err.value) == speed, kw
    defaults = {k: p.default for k, p in inspect.signature(start_fleet).parameters.items()}
    assert defaults["port_base"] == 14540 and defaults["wall_height"] == 0.5   # PX4 SITL's first port


def test_a_fleet_on_a_map_starts_clear_of_the_walls_near_the_start_cell():
    from mavlink_peers import free_udp_ports

    from viper_sim.mavlink.vehicle import start_fleet

    # 8 x 8 cells of 0.125 m, start cell (0, 0) in the corner. A crazyflie2 needs its rotor tips
    # (hypot(0.0325, 0.0325) = 0.046 m) plus 3 cm = 0.076 m: a cell centre one cell from the map's edge is 0.0625 m
    # clear, two cells 0.1875 m. So the first start is cell (1, 1); the second the nearest to (0, 0), in row-major
    # order among equals, at least 0.3 m from it: (1, 4) (0.375 m; (2, 3) is 0.28 m away).
    occ = OccupancyMap(np.zeros((8, 8), np.uint8), cell_size=0.125, origin=(0.0625, 0.0625), start=(0, 0),
                       name="corner")
    home = GeodeticHome(10.0, 20.0, 30.0)
    with start_fleet(2, occupancy_map=occ, port_base=free_udp_ports(2), home=home, autopilot="ardupilot") as fleet:
        assert fleet.origins_enu.tolist() == [[0.1875, 0.1875, 0.0], [0.5625, 0.1875, 0.0]]
        assert fleet.home is home and fleet.autopilot == "ardupilot" and fleet.vehicles[0].ardupilot
        assert fleet.vehicles[0].params["GF_ALT_MAX"] == 1.5             # 3 wall heights of 0.5 m


def test_a_mujoco_start_too_near_a_wall_is_refused_before_anything_is_built():
    from mavlink_peers import free_udp_ports

    from viper_sim.errors import ConfigError
    from viper_sim.mavlink.vehicle import start_fleet

    cells = np.zeros((8, 8), np.uint8)
    cells[4, 5] = 1                                                     # a wall cell: x in [0.625, 0.75]
    occ = OccupancyMap(cells, cell_size=0.125, origin=(0.0625, 0.0625), name="pillar")
    # 0.03125 m from the wall; needed: its rotor tips, 0.046 m to a rotor axis plus the 2.25 cm propeller = 0.068 m
    with pytest.raises(ConfigError) as err:
        start_fleet(1, model="mujoco", occupancy_map=occ, starts_enu=[[0.59375, 0.5625, 0.0]],
                    port_base=free_udp_ports(1))
    msg = str(err.value)
    assert msg == ("vehicle 0's start at map (0.59, 0.56) m is 0.031 m (arena) from the wall at cell row 4, col 5; a "
                   "crazyflie2 needs 0.068 m (its rotor tips) at arena scale 1.")


class _PacedModel(_NoDrones):
    """No drones; each step takes ``costs[k]`` seconds of a fake wall clock and stops the fleet after the last."""

    def __init__(self, clock, t0, dt, costs, stop):
        super().__init__()
        self.clock, self.time, self.dt, self.costs, self.stop = clock, t0, dt, list(costs), stop
        self.starts = []

    def step(self):
        self.starts.append(self.clock.t)
        self.clock.t += self.costs.pop(0)
        self.time += self.dt
        if not self.costs:
            self.stop.set()


def test_the_fleet_paces_simulation_time_to_its_speed_and_restarts_the_pacing_when_a_second_behind(monkeypatch):
    import threading
    from types import SimpleNamespace

    import viper_sim.mavlink.vehicle.fleet as F

    fleet = F.VehicleFleet(_NoDrones(), np.zeros((0, 3)), port_base=20000, gcs_port=None, home=GeodeticHome(),
                           speed="max", signing_key=None, tlog_dir=None, params=[])
    fleet._thread.join(10.0)                            # its model broke at once; the loop is run here from now on
    clock = SimpleNamespace(t=1000.0, sleeps=[])
    monkeypatch.setattr(F, "time", SimpleNamespace(monotonic=lambda: clock.t,
                                                   sleep=lambda s: clock.sleeps.append((fleet.ticks, s))))

    def select(r, w, x, timeout):                       # nothing arrives: the wait sleeps out its timeout
        clock.t += timeout
        return [], [], []

    monkeypatch.setattr(F, "select", SimpleNamespace(select=select))

    def run(factor, t0, dt, costs):
        fleet._stop, fleet.factor, fleet.ticks, fleet.error = threading.Event(), factor, 0, None
        clock.t = 1000.0
        fleet.model = _PacedModel(clock, t0, dt, costs, fleet._stop)
        fleet._run()
        assert fleet.error is None
        return fleet.model.starts

    # twice real time from simulation time 5 s: each 0.25 s step is due 0.125 s of wall time after the last
    assert run(2.0, 5.0, 0.25, [0, 0, 0]) == [1000.0, 1000.125, 1000.25]
    # real time, a first step that takes 1.5 s for 0.5 s: exactly 1 s behind, not more: no new start; the next
    # steps run at once until the simulation catches up
    assert run(1.0, 0.0, 0.5, [1.5, 0, 0]) == [1000.0, 1001.5, 1001.5]
    # 1.25 s behind: pace from now, so the next step waits its 0.5 s
    assert run(1.0, 0.0, 0.5, [1.75, 0, 0]) == [1000.0, 1001.75, 1002.25]
    # as fast as it goes: no waiting, and a yield to the other threads (sleep(0)) after every 10th tick
    assert run(math.inf, 0.0, 0.5, [0] * 25) == [1000.0] * 25 and clock.sleeps == [(10, 0), (20, 0)]


def test_a_mujoco_fleet_flies_in_a_scene_of_its_map():
    from mavlink_peers import free_udp_ports

    from viper_sim.mavlink.models import MujocoModel
    from viper_sim.mavlink.vehicle import start_fleet

    cells = np.zeros((8, 8), np.uint8)
    cells[0, 7] = 1                                                      # one wall cell, far from the start
    occ = OccupancyMap(cells, cell_size=0.5, origin=(0.25, 0.25), name="one wall")
    with start_fleet(1, model="mujoco", occupancy_map=occ, starts_enu=[[1.0, 1.0, 0.0]],
                     port_base=free_udp_ports(1)) as fleet:
        assert isinstance(fleet.model, MujocoModel)
        scene = fleet.model.scene
        assert scene.occ_map is occ and scene.n_walls == 1 and scene.wall_height == 0.5   # the default height


def test_a_start_with_a_missing_coordinate_is_refused_in_one_sentence():
    from viper_sim.errors import ConfigError
    from viper_sim.mavlink.vehicle import start_fleet

    with pytest.raises(ConfigError) as err:
        start_fleet(1, starts_enu=[[None, 0.0, 0.0]])                # read as NaN: not finite
    assert str(err.value) == "starts_enu must be a finite (1, 3) array of arena metres, got shape (1, 3)."


def test_a_fleet_reports_four_battery_cells_only_above_half_a_kilogram(monkeypatch):
    from types import SimpleNamespace

    from mavlink_peers import free_udp_ports

    import viper_sim.sim.airframe as airframe
    from viper_sim.mavlink.vehicle import start_fleet

    real = airframe.load_airframe("crazyflie2")
    for mass, cells in ((0.5, 1), (0.5000001, 4)):                 # 1S up to 0.5 kg, 4S above
        monkeypatch.setattr(airframe, "load_airframe", lambda name, m=mass: SimpleNamespace(
            mass=m, rotor_xy=real.rotor_xy))
        with start_fleet(1, port_base=free_udp_ports(1)) as fleet:
            assert fleet.cells == cells, mass


def test_a_local_mission_item_without_an_altitude_is_never_flown_to_a_nan_point():
    # found by this test (sixth session): the item was acknowledged and flown to (x, y, NaN); a NaN altitude now
    # keeps the current one, as the global frames read it
    v, fleet, link = vehicle()
    ack = upload(v, link, [item(0, 10000, 0, math.nan)])          # 1 m north, altitude NaN
    result(v, link, ARM, 1.0)
    if ack.type == 0:                                              # taken: then it must be flown somewhere real
        result(v, link, MISSION_START)
        put(fleet, (1.0, 2.0, 1.0))
        for _ in range(3):
            v.tick()
    assert all(np.isfinite(o[2]).all() for o in fleet.model.orders if o[0] == "position")


def test_a_local_item_without_an_altitude_targets_its_point_at_the_current_altitude():
    v, fleet, link = vehicle(origin=(1.0, 2.0, 0.5))
    put(fleet, (1.5, 2.5, 1.25))
    nan_z = MissionItem(0, 1, 16, 0, 1, 0.0, 0.0, 0.0, math.nan, 10000, -5000, math.nan)   # LOCAL_NED, z NaN
    # 1 m north, 0.5 m west of the origin (1, 2, 0.5): arena (0.5, 3.0); the height kept: 1.25 m
    assert v.mission_protocol.item_target(nan_z).tolist() == [0.5, 3.0, 1.25]
    with_z = MissionItem(0, 1, 16, 0, 1, 0.0, 0.0, 0.0, math.nan, 10000, -5000, -1.0)       # 1 m above the origin
    assert v.mission_protocol.item_target(with_z).tolist() == [0.5, 3.0, 1.5]


def test_a_fleet_started_without_a_port_base_talks_from_px4_sitls_first_port(monkeypatch):
    import viper_sim.mavlink.vehicle.fleet as F

    made = []
    monkeypatch.setattr(F, "VehicleFleet", lambda model, origins, **kw: made.append(kw) or kw)   # no sockets
    F.start_fleet(1)
    assert made[0]["port_base"] == 14540 and made[0]["gcs_port"] is None
