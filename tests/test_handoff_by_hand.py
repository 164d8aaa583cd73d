"""The hand-off (mavlink/handoff.py) by hand, without sockets: each vehicle's link is a scripted autopilot that
answers what the hand-off writes at once (COMMAND_ACK with a chosen result, the mission protocol), through the
hand-off's own message handling. Pinned: every refusal of the constructor, the bookkeeping of what vehicles say
(system id, autopilot, armed bit, mode left, home units), every failure with its class, ``end`` and sentence (link
lost, crashed / failsafe, disarmed in flight, altitude loss at its boundary, command refused with the vehicle's last
words, no acknowledgement, control lost, landing failed with the disarm command), the take-off altitude PX4 and
ArduPilot each expect, the mission items sent (geodetic from the vehicle's home, relative altitude, ArduPilot's
home item), the modes asked for, target shapes, arrival and settling at their boundaries, the flight clock.

MAVLink numbers (commands, results, modes, frames) are written as the published literals.
"""

from __future__ import annotations

import collections
import math
import threading
import time

import numpy as np
import pytest

from viper_sim.errors import ConfigError, LinkError, PlanRefused
from viper_sim.maps import OccupancyMap
from viper_sim.mavlink import handoff as H
from viper_sim.mavlink.align import Alignment
from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.frames import GeodeticHome
from viper_sim.mavlink.handoff import (
    CommandRefused,
    ControlLost,
    Handoff,
    LandFailed,
    LinkLost,
    StepTimeout,
    VehicleCrashed,
    disarm_command,
)
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.safety import SafetyLimits

mavlink = mavutil.mavlink
EP = "udpin:127.0.0.1:14540"
ARM, TAKEOFF, LAND, SET_MODE, MISSION_START = 400, 22, 21, 176, 300
PX4_OFFBOARD, PX4_MISSION, PX4_HOLD = 6 << 16, (4 << 16) | (4 << 24), (4 << 16) | (3 << 24)


def room() -> OccupancyMap:
    """8 m x 8 m of free cells (0.5 m), no walls: the map's edge bounds it."""
    return OccupancyMap(np.zeros((16, 16), np.uint8), cell_size=0.5, origin=(0.25, 0.25), name="open")


class Autopilot:
    """One vehicle's link: what the hand-off writes is parsed and answered at once, as the vehicle would."""

    def __init__(self, sysid=1, autopilot=12):
        self.sysid, self.autopilot = sysid, autopilot
        self.mav = mavlink.MAVLink(self, srcSystem=255, srcComponent=190)   # the hand-off's encoder
        self.me = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.results: dict[int, list[int]] = {}   # command -> results to answer with, in turn (the last repeats)
        self.words: dict[int, str] = {}           # command -> STATUSTEXT said before its refusal
        self.sent: list = []
        self.items: list = []
        self.count = 0
        self.handoff = self.vehicle = None
        self.closed = False

    def close(self):
        self.closed = True

    def write(self, data):
        for m in self.parser.parse_buffer(bytes(data)) or []:
            self.sent.append(m)
            self.answer(m)

    def say(self, msg):
        self.handoff._on_message(self.vehicle, mavlink.MAVLink(None).decode(bytearray(msg.pack(self.me))))

    def answer(self, m):
        kind = m.get_type()
        if kind == "COMMAND_LONG":
            results = self.results.get(m.command, [0])
            result = results.pop(0) if len(results) > 1 else results[0]
            if result not in (0, 1) and m.command in self.words:
                self.say(self.me.statustext_encode(4, self.words[m.command].encode()))
            self.say(self.me.command_ack_encode(m.command, result, 0, 0, 255, 190))
        elif kind == "MISSION_COUNT":
            self.count, self.items = m.count, []
            self.say(self.me.mission_request_int_encode(255, 190, 0, 0))
        elif kind == "MISSION_ITEM_INT":
            self.items.append(m)
            if m.seq + 1 < self.count:
                self.say(self.me.mission_request_int_encode(255, 190, m.seq + 1, 0))
            else:
                self.say(self.me.mission_ack_encode(255, 190, 0, 0))

    def of(self, kind, command=None):
        return [m for m in self.sent if m.get_type() == kind and (command is None or m.command == command)]


def heartbeat(ap: Autopilot, armed=False, custom_mode=PX4_HOLD, state=3):
    ap.say(ap.me.heartbeat_encode(2, ap.autopilot, 1 | (128 if armed else 0), custom_mode, state))


def position(ap: Autopilot, ned, vel=(0.0, 0.0, 0.0), boot_ms=1000):
    ap.say(ap.me.local_position_ned_encode(boot_ms, *ned, *vel))


def home(ap: Autopilot, lat=47.0, lon=8.0, alt=500.0, ned=(0.0, 0.0, 0.0)):
    ap.say(ap.me.home_position_encode(round(lat * 1e7), round(lon * 1e7), round(alt * 1000), *ned,
                                      [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0))


def handoff(n=1, autopilots=(12,), origins=None, **kw):
    """A hand-off whose vehicles are scripted autopilots, 'connected' without its thread."""
    origins = np.array([[1.0 + 2 * i, 1.0, 0.0] for i in range(n)]) if origins is None else np.asarray(origins, float)
    opts = dict(occupancy_map=room(), frame=ArenaFrame(1.0, origins), limits=SafetyLimits(0.1, 0.2, 2.0),
                mode="offboard", altitude_m=1.0, acceptance_radius_m=0.1, step_timeout_s=0.3)
    opts.update(kw)
    h = Handoff([f"udpin:127.0.0.1:{14540 + i}" for i in range(n)], **opts)
    aps = []
    for i in range(n):
        ap = Autopilot(sysid=i + 1, autopilot=autopilots[i % len(autopilots)])
        v = H._Vehicle(i, ap)
        ap.handoff, ap.vehicle = h, v
        h.vehicles.append(v)
        aps.append(ap)
        heartbeat(ap)
        home(ap)
        position(ap, (0.0, 0.0, 0.0))
    h._thread = threading.current_thread()   # connected (close() never joins the current thread)
    return h, aps


# --- construction ---------------------------------------------------------------------------------------------------
def test_constructor_refusals():
    ok = dict(occupancy_map=room(), frame=ArenaFrame(1.0, np.zeros((1, 3))), limits=SafetyLimits(0.1, 0.2, 2.0),
              altitude_m=1.0)
    with pytest.raises(ConfigError) as err:
        Handoff([EP], **{**ok, "mode": "teleport"})
    assert str(err.value) == "hand-off mode must be one of ('offboard', 'mission'), got 'teleport'."
    for bad in ([], (), EP):
        with pytest.raises(ConfigError) as err:
            Handoff(bad, **ok)
        assert str(err.value) == ("hand-off endpoints must be a non-empty list of connection strings, one per "
                                  "vehicle.")
    with pytest.raises(ConfigError, match="MAVLink connection 'nonsense'"):
        Handoff(["nonsense"], **ok)
    with pytest.raises(ConfigError, match=r"one origin per endpoint \(2\), or None with arena_scale, got "
                                          r"ArenaFrame\(arena_scale=1, origins_enu="):
        Handoff([EP, "udpin:127.0.0.1:14541"], **ok)
    with pytest.raises(ConfigError, match=r"one origin per endpoint \(1\), or None with arena_scale, got None\."):
        Handoff([EP], **{**ok, "frame": None})
    assert Handoff([EP], **{**ok, "frame": None, "arena_scale": 0.25}).arena_scale == 0.25
    for name in ("altitude_m", "acceptance_radius_m", "step_timeout_s", "settle_speed_m_s", "land_timeout_s",
                 "link_timeout_s"):
        for bad in (0, -1.0, math.inf, math.nan, True, "1"):
            with pytest.raises(ConfigError) as err:
                Handoff([EP], **{**ok, name: bad})
            assert str(err.value) == f"hand-off {name} must be a positive number, got {bad!r}."
    with pytest.raises(ConfigError) as err:
        Handoff([EP], **{**ok, "frame": None, "arena_scale": -2.0})
    assert str(err.value) == "hand-off arena_scale must be a positive number, got -2.0."
    for alt in (0.19, 2.01):
        with pytest.raises(ConfigError) as err:
            Handoff([EP], **{**ok, "altitude_m": alt})
        assert str(err.value) == f"hand-off altitude_m {alt:g} lies outside the safety limits [0.2, 2] m."
    for alt in (0.2, 2.0):
        assert Handoff([EP], **{**ok, "altitude_m": alt}).altitude_m == alt
    h = Handoff(["udp://:14540"], **ok)
    assert h.endpoints == ["udpin:0.0.0.0:14540"]                       # normalised
    assert h.land_timeout == h.step_timeout == 30.0 and h.radius == 0.1 and h.link_timeout == 3.0


def test_failure_classes_and_their_report_names():
    assert {c.__name__: c.end for c in (StepTimeout, ControlLost, VehicleCrashed, LinkLost, CommandRefused,
                                        LandFailed)} == {
        "StepTimeout": "timeout", "ControlLost": "link_lost", "VehicleCrashed": "crash", "LinkLost": "link_lost",
        "CommandRefused": "refused", "LandFailed": "land_failed"}
    for c in (StepTimeout, ControlLost, VehicleCrashed, LinkLost, CommandRefused, LandFailed):
        assert issubclass(c, LinkError)
    e = LandFailed("still armed", ["x"])
    assert str(e) == "still armed" and e.disarm_commands == ["x"]
    assert disarm_command(EP, 3) == f'mavproxy.py --master {EP} --target-system 3 --cmd "disarm force"'
    assert disarm_command(EP, None) == f'mavproxy.py --master {EP} --cmd "disarm force"'


def test_mode_parameters_per_autopilot():
    assert H._Px4Modes.mode_params(PX4_OFFBOARD) == (1, 6, 0)
    assert H._Px4Modes.mode_params(PX4_MISSION) == (1, 4, 4)
    assert H._ArduPilotModes.mode_params(4) == (1, 4, 0)
    assert (H._Px4Modes.setpoints, H._Px4Modes.missions, H._Px4Modes.first_item) == (PX4_OFFBOARD, PX4_MISSION, 0)
    assert (H._ArduPilotModes.setpoints, H._ArduPilotModes.missions, H._ArduPilotModes.first_item) == (4, 3, 1)
    assert H.GCS_SYSTEM == 255 and H.GCS_COMPONENT == 190
    assert H.MASK_POSITION_ONLY == 0b110111111000      # x, y, z used; velocity, acceleration, yaw, yaw rate not


# --- what the vehicles say ------------------------------------------------------------------------------------------
def test_bookkeeping_of_what_a_vehicle_says():
    h = Handoff([EP], occupancy_map=room(), frame=ArenaFrame(1.0, np.zeros((1, 3))),
                limits=SafetyLimits(0.1, 0.2, 2.0), altitude_m=1.0)
    ap = Autopilot(sysid=7, autopilot=3)
    v = H._Vehicle(0, ap)
    ap.handoff, ap.vehicle = h, v
    gcs = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    h._on_message(v, mavlink.MAVLink(None).decode(bytearray(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs))))
    assert v.sysid is None                                          # another ground station is not the vehicle
    position(ap, (1.0, 2.0, -3.0))
    assert v.position_ned is None                                   # not before its heartbeat
    heartbeat(ap, armed=True, custom_mode=4, state=4)
    assert (v.sysid, v.compid, v.autopilot, v.modes) == (7, 1, 3, H._ArduPilotModes)
    assert v.armed and v.custom_mode == 4 and v.system_status == 4
    position(ap, (1.0, 2.0, -3.0), vel=(0.1, 0.2, 0.3), boot_ms=12345)
    assert v.position_ned.tolist() == [1.0, 2.0, -3.0] and v.velocity_ned.tolist() == pytest.approx([0.1, 0.2, 0.3])
    assert v.boot_s == 12.345 and v.position_count == 1
    home(ap, lat=-33.8688, lon=151.2093, alt=58.25, ned=(0.5, -0.5, 0.0))
    assert v.home == pytest.approx((-33.8688, 151.2093, 58.25)) and v.home_ned.tolist() == [0.5, -0.5, 0.0]
    ap.say(ap.me.statustext_encode(4, b"PreArm: low battery"))
    assert v.statustexts == ["PreArm: low battery"]
    ap.say(ap.me.extended_sys_state_encode(0, 2))
    assert v.landed_state == 2
    ap.say(ap.me.mission_item_reached_encode(3))
    assert v.reached == {3}
    ap.say(ap.me.command_ack_encode(400, 0, 0, 0, 254, 1))          # for another ground station: not ours
    ap.say(ap.me.command_ack_encode(400, 0, 0, 0, 255, 190))
    ap.say(ap.me.command_ack_encode(400, 0, 0, 0, 0, 0))            # broadcast: ours too
    assert [m.target_system for m in h._drain(v)] == [255, 0]
    heartbeat(ap, armed=False, custom_mode=4)
    assert not v.armed
    # another vehicle on the same link (system 8) changes nothing
    other = mavlink.MAVLink(None, srcSystem=8, srcComponent=1)
    for msg in (other.heartbeat_encode(2, 3, 128, 9, 6), other.local_position_ned_encode(0, 9, 9, 9, 0, 0, 0)):
        h._on_message(v, mavlink.MAVLink(None).decode(bytearray(msg.pack(other))))
    assert v.sysid == 7 and not v.armed and v.custom_mode == 4 and v.position_ned.tolist() == [1.0, 2.0, -3.0]
    # once the hand-off holds a mode, a heartbeat with another marks it left (the first other one counts)
    v.mode_held = 4
    heartbeat(ap, custom_mode=4)
    assert v.left_for is None
    heartbeat(ap, custom_mode=5)
    heartbeat(ap, custom_mode=9)
    assert v.left_for == 5


# --- health ---------------------------------------------------------------------------------------------------------
def test_silence_is_a_lost_link():
    h, (ap,) = handoff()
    v = h.vehicles[0]
    h._check_health()
    v.last_heard = time.monotonic() - 5.0
    with pytest.raises(LinkLost) as err:
        h._check_health()
    assert str(err.value).startswith(f"hand-off: vehicle 0 ({EP}) has been silent for 5.0 s (no MAVLink message "
                                     "within 3 s): link lost.")
    v.last_heard = time.monotonic() - 2.9
    h._check_health()                                               # within the link timeout


def test_crash_checks_apply_in_flight_only():
    h, (ap,) = handoff(altitude_m=1.25)                             # the 40 % line: 0.5 m, exact in float32
    heartbeat(ap, armed=False, state=5)
    h._check_health()                                               # on the ground: nothing is a crash
    h._airborne = True
    ap.say(ap.me.statustext_encode(2, b"crash: touching wall_3"))
    with pytest.raises(VehicleCrashed) as err:
        h._check_health()
    assert str(err.value) == (f"hand-off: vehicle 0 ({EP}) reports MAV_STATE_CRITICAL in flight (crashed or in "
                              "failsafe): crash: touching wall_3.")
    heartbeat(ap, armed=True, state=6)
    with pytest.raises(VehicleCrashed, match="reports MAV_STATE_EMERGENCY in flight"):
        h._check_health()
    heartbeat(ap, armed=False, state=4)
    with pytest.raises(VehicleCrashed) as err:
        h._check_health()
    assert str(err.value) == f"hand-off: vehicle 0 ({EP}) disarmed in flight: crash: touching wall_3."
    heartbeat(ap, armed=True, state=4)
    position(ap, (0.0, 0.0, -0.5))                                  # 0.5 m up, flying at 1.25: 40 %, not below
    h._check_health()
    position(ap, (0.0, 0.0, -0.49))
    with pytest.raises(VehicleCrashed) as err:
        h._check_health()
    assert str(err.value) == (f"hand-off: vehicle 0 ({EP}) lost altitude in flight: 0.49 m up, flying at 1.25 m: "
                              "crash: touching wall_3.")


def test_altitude_is_read_in_the_arena_through_each_vehicles_origin():
    h, (ap,) = handoff(origins=[[0.0, 0.0, 0.5]])                   # its local frame starts 0.5 m up
    h._airborne = True
    heartbeat(ap, armed=True, state=4)
    position(ap, (0.0, 0.0, 0.0))                                   # at its origin: 0.5 m up, above 0.4
    h._check_health()
    position(ap, (0.0, 0.0, 0.2))                                   # 0.2 m below its origin: 0.3 m up
    with pytest.raises(VehicleCrashed, match="0.30 m up"):
        h._check_health()


# --- commands -------------------------------------------------------------------------------------------------------
def test_a_refused_command_names_the_vehicle_the_result_and_its_words():
    h, (ap,) = handoff()
    ap.results[ARM] = [2]
    ap.words[ARM] = "Arming denied: crashed, touching wall_1"
    with pytest.raises(CommandRefused) as err:
        h._commands(ARM, lambda v: (1,), what="arm")
    assert str(err.value) == (f"hand-off: vehicle 0 ({EP}) refused arm (MAV_RESULT 2): Arming denied: crashed, "
                              "touching wall_1.")
    (cmd,) = ap.of("COMMAND_LONG")
    assert (cmd.command, cmd.param1, cmd.target_system, cmd.target_component, cmd.confirmation) == (ARM, 1.0, 1, 1,
                                                                                                     0)


def test_temporarily_rejected_is_asked_again_until_accepted():
    h, (ap,) = handoff(step_timeout_s=5.0)
    ap.results[ARM] = [1, 1, 0]                                     # TEMPORARILY_REJECTED twice, then ACCEPTED
    h._commands(ARM, lambda v: (1,), what="arm")
    sent = ap.of("COMMAND_LONG", ARM)
    assert len(sent) == 3 and [m.confirmation for m in sent] == [0, 1, 2]   # each resend counts up


def test_no_acknowledgement_is_a_lost_link():
    h, (ap,) = handoff(step_timeout_s=0.2)
    ap.answer = lambda m: None                                      # a vehicle that hears nothing
    with pytest.raises(LinkLost) as err:
        h._commands(ARM, lambda v: (1,), what="arm")
    assert str(err.value) == f"hand-off: no COMMAND_ACK for arm within 0.2 s from vehicle 0 ({EP})."


def test_offboard_denied_is_asked_again_then_named():
    h, (ap,) = handoff(step_timeout_s=0.4)
    ap.results[SET_MODE] = [2]
    ap.words[SET_MODE] = "offboard refused: no setpoint stream"
    with pytest.raises(CommandRefused) as err:
        h._set_mode("setpoints")
    assert str(err.value) == (f"hand-off: vehicle 0 ({EP}) refused set mode OFFBOARD for 0.4 s (MAV_RESULT 2): "
                              "offboard refused: no setpoint stream.")
    assert len(ap.of("COMMAND_LONG", SET_MODE)) >= 2                 # asked again while it flows
    m = ap.of("COMMAND_LONG", SET_MODE)[0]
    assert (m.param1, m.param2, m.param3) == (1.0, 6.0, 0.0)
    h, (ap,) = handoff(step_timeout_s=0.4)
    ap.results[SET_MODE] = [2]
    with pytest.raises(CommandRefused, match=r"refused set mode MISSION \(MAV_RESULT 2\)\.$"):
        h._set_mode("missions")                                     # MISSION is not asked again


# --- take-off ---------------------------------------------------------------------------------------------------------
def test_takeoff_altitude_px4_amsl_and_ardupilot_above_home():
    h, aps = handoff(n=2, autopilots=(12, 3), origins=[[1.0, 1.0, 0.0], [3.0, 1.0, 0.25]])
    # each vehicle is at its home, already at the flight altitude (so the climb wait ends at once)
    for ap, z0 in zip(aps, (0.0, 0.25)):
        home(ap, alt=500.0)
        position(ap, (0.0, 0.0, -(1.0 - z0)))
    pos = h.takeoff()
    px4_ap, ardu_ap = aps
    assert not px4_ap.of("COMMAND_LONG", SET_MODE)                  # PX4 takes off from any mode
    (guided,) = ardu_ap.of("COMMAND_LONG", SET_MODE)               # ArduCopter: GUIDED (4) first
    assert (guided.param1, guided.param2) == (1.0, 4.0)
    assert [m.param1 for m in px4_ap.of("COMMAND_LONG", ARM)] == [1.0]
    (t_px4,) = px4_ap.of("COMMAND_LONG", TAKEOFF)
    (t_ardu,) = ardu_ap.of("COMMAND_LONG", TAKEOFF)
    assert t_px4.param7 == pytest.approx(501.0)                     # home 500 m AMSL + 1 m
    assert t_ardu.param7 == pytest.approx(0.75)                     # above its home, which is 0.25 m up
    assert h._airborne and all(v.armed for v in h.vehicles)
    assert pos == pytest.approx(np.array([[1.0, 1.0, 1.0], [3.0, 1.0, 1.0]]))   # map ENU (scale 1)


def test_takeoff_that_does_not_climb_times_out_naming_the_height():
    h, (ap,) = handoff(step_timeout_s=0.2)
    with pytest.raises(StepTimeout) as err:
        h.takeoff()
    assert str(err.value) == (f"hand-off: the take-off did not reach 1 m within step_timeout_s = 0.2 s (wall time: the "
                              f"vehicle's time_boot_ms did not advance): vehicle 0 ({EP}) is 0.00 m up.")


def test_takeoff_into_the_ceiling_is_refused_before_anything_is_sent():
    h, (ap,) = handoff(limits=SafetyLimits(0.1, 0.2, 2.0), altitude_m=1.0)
    position(ap, (0.0, 0.0, 0.0))
    h.map = OccupancyMap(np.ones((16, 16), np.uint8), cell_size=0.5, origin=(0.25, 0.25))   # all wall
    with pytest.raises(PlanRefused, match="inside a wall"):
        h.takeoff()
    assert ap.sent == []


# --- flying ---------------------------------------------------------------------------------------------------------
def test_mission_items_from_each_vehicles_home():
    h, aps = handoff(n=2, autopilots=(12, 3), origins=[[1.0, 1.0, 0.0], [3.0, 1.0, 0.0]], mode="mission")
    for ap in aps:
        heartbeat(ap, armed=True, custom_mode=PX4_HOLD, state=4)
        home(ap, lat=47.0, lon=8.0, alt=500.0, ned=(0.0, 0.0, 0.0))
    # vehicle 0 flies from map (1, 1) to (1, 3) at 1 m: 2 m north of its home; vehicle 1 from (3, 1) to (4, 1): east
    position(aps[0], (2.0, 0.0, -1.0))                             # already there: the wait ends at once
    position(aps[1], (0.0, 1.0, -1.0))
    h.fly_to([[1.0, 3.0], [4.0, 1.0]])
    tie = GeodeticHome(47.0, 8.0, 500.0)
    (item,) = aps[0].items
    lat, lon, _ = tie.enu_to_geodetic([0.0, 2.0, 0.0])
    assert (item.seq, item.frame, item.command, item.current, item.autocontinue) == (0, 6, 16, 1, 1)
    assert (item.x, item.y) == (round(lat * 1e7), round(lon * 1e7)) and item.z == pytest.approx(1.0)
    assert item.param2 == pytest.approx(0.1)                        # the acceptance radius
    home_item, item = aps[1].items                                  # ArduPilot: item 0 is home
    assert (home_item.seq, home_item.x, home_item.y, home_item.z) == (0, 470000000, 80000000, 0.0)
    lat, lon, _ = tie.enu_to_geodetic([1.0, 0.0, 0.0])
    assert item.seq == 1 and (item.x, item.y) == (round(lat * 1e7), round(lon * 1e7)) and item.z == 1.0
    (m0,) = aps[0].of("COMMAND_LONG", SET_MODE)
    assert (m0.param1, m0.param2, m0.param3) == (1.0, 4.0, 4.0)     # PX4 AUTO.MISSION
    (m1,) = aps[1].of("COMMAND_LONG", SET_MODE)
    assert (m1.param1, m1.param2) == (1.0, 3.0)                     # ArduCopter AUTO
    assert len(aps[1].of("COMMAND_LONG", MISSION_START)) == 1 and not aps[0].of("COMMAND_LONG", MISSION_START)
    assert [v.mode_held for v in h.vehicles] == [PX4_MISSION, 3]


def test_mission_relative_altitude_is_from_the_vehicles_home():
    h, (ap,) = handoff(mode="mission", origins=[[1.0, 1.0, 0.0]])
    heartbeat(ap, armed=True, state=4)
    home(ap, ned=(0.5, 0.0, -0.25))                                 # home 0.5 m north, 0.25 m up of the origin
    position(ap, (2.0, 0.0, -1.0))
    h.fly_to([[1.0, 3.0, 1.0]])
    (item,) = ap.items
    lat, lon, _ = GeodeticHome(47.0, 8.0, 500.0).enu_to_geodetic([0.0, 1.5, 0.0])
    assert (item.x, item.y) == (round(lat * 1e7), round(lon * 1e7)) and item.z == pytest.approx(0.75)


def test_a_refused_mission_is_named():
    h, (ap,) = handoff(mode="mission")
    heartbeat(ap, armed=True, state=4)
    position(ap, (0.0, 0.0, -1.0))
    ap.answer_items = ap.answer

    def refuse(m):
        if m.get_type() == "MISSION_ITEM_INT":
            ap.say(ap.me.statustext_encode(4, b"mission: item outside the fence"))
            ap.say(ap.me.mission_ack_encode(255, 190, 10, 0))      # MAV_MISSION_INVALID_PARAM5_X
        else:
            ap.answer_items(m)

    ap.answer = refuse
    with pytest.raises(CommandRefused) as err:
        h.fly_to([[0.5, 1.0, 1.0]])
    assert str(err.value) == (f"hand-off: vehicle 0 ({EP}) refused the mission (MAV_MISSION_RESULT 10): mission: "
                              "item outside the fence.")


def test_offboard_step_streams_the_target_in_local_ned():
    h, (ap,) = handoff(origins=[[1.0, 1.0, 0.0]])
    heartbeat(ap, armed=True, custom_mode=PX4_OFFBOARD, state=4)    # in OFFBOARD already (an earlier step)
    position(ap, (1.0, 2.0, -1.0))                                  # at map (3, 2, 1): arrived at once
    assert h.fly_to([[3.0, 2.0]]) == pytest.approx(np.array([[3.0, 2.0, 1.0]]))
    sp = ap.of("SET_POSITION_TARGET_LOCAL_NED")
    assert sp and (sp[0].x, sp[0].y, sp[0].z) == (1.0, 2.0, -1.0)   # north, east, down of its origin
    assert (sp[0].coordinate_frame, sp[0].type_mask, sp[0].target_system) == (1, 0b110111111000, 1)
    assert not ap.of("COMMAND_LONG")                                # no mode change needed
    assert h.vehicles[0].mode_held == PX4_OFFBOARD


def test_a_plan_through_a_wall_sends_nothing():
    h, (ap,) = handoff()
    heartbeat(ap, armed=True, custom_mode=PX4_OFFBOARD, state=4)
    position(ap, (0.0, 0.0, -1.0))
    with pytest.raises(PlanRefused, match="outside the arena"):
        h.fly_to([[9.0, 1.0]])
    assert ap.sent == []


def test_leaving_the_mode_ends_the_step_with_what_the_vehicle_said():
    h, (ap,) = handoff()
    v = h.vehicles[0]
    heartbeat(ap, armed=True, custom_mode=PX4_OFFBOARD, state=4)
    position(ap, (0.0, 0.0, -1.0))
    h._hold_mode("setpoints", h.vehicles)
    ap.say(ap.me.statustext_encode(2, b"offboard setpoints lost: HOLD (failsafe)"))
    heartbeat(ap, armed=True, custom_mode=PX4_HOLD, state=4)
    with pytest.raises(ControlLost) as err:
        h._check_control(h.vehicles, np.array([[3.0, 4.0, -1.0]]))
    assert str(err.value) == (f"hand-off: vehicle 0 ({EP}) left OFFBOARD for HOLD 5.00 m from its waypoint: "
                              "offboard setpoints lost: HOLD (failsafe); its failsafe or a pilot took over, and the "
                              "hand-off never takes a vehicle back: the mission stops here.")
    with pytest.raises(ControlLost, match=r"left OFFBOARD for HOLD: offboard"):
        h._check_control(h.vehicles, None)
    # a mission whose item was reached loiters: not a loss of control
    v.mode_held, v.left_for = PX4_MISSION, PX4_HOLD
    v.reached = {0}
    h._check_control(h.vehicles, None)
    v.reached = set()
    with pytest.raises(ControlLost, match="left MISSION for HOLD"):
        h._check_control(h.vehicles, None)


def test_targets_arrival_and_settling():
    h, aps = handoff(n=2)
    assert h._targets([[1.0, 2.0], [3.0, 4.0]]).tolist() == [[1.0, 2.0, 1.0], [3.0, 4.0, 1.0]]   # altitude_m
    assert h._targets([[1.0, 2.0, 0.5], [3.0, 4.0, 0.7]]).tolist() == [[1.0, 2.0, 0.5], [3.0, 4.0, 0.7]]
    for bad in ([1.0, 2.0], [[1.0, 2.0]], [[1.0], [2.0]], np.zeros((2, 4)), np.zeros((2, 2, 1))):
        with pytest.raises(ConfigError) as err:
            h._targets(bad)
        assert str(err.value) == (f"hand-off targets must be an (2, 2) or (2, 3) array of map-ENU points, got shape "
                                  f"{np.asarray(bad, float).shape}.")
    v = h.vehicles[0]
    position(aps[0], (0.0, 0.125, 0.0), vel=(0.0, 0.0, 0.0))
    assert not h._arrived(v, np.zeros(3))                            # 0.125 m away, radius 0.1
    h.radius = 0.125
    assert h._arrived(v, np.zeros(3))                                # on the radius: arrived
    position(aps[0], (0.0, 0.125, 0.0), vel=(0.0, 0.0625, 0.0))
    assert not h._arrived(v, np.zeros(3))                            # moving faster than 0.05 m/s
    h.settle_speed = 0.0625
    assert h._arrived(v, np.zeros(3)) and h._settled(v)
    v.position_ned = None
    assert not h._arrived(v, np.zeros(3))


def test_a_step_that_does_not_arrive_names_the_gap_and_the_waypoint():
    h, (ap,) = handoff(step_timeout_s=0.2)
    heartbeat(ap, armed=True, custom_mode=PX4_OFFBOARD, state=4)
    position(ap, (0.0, 0.0, -1.0))                                   # map (1, 1, 1); the target (4, 5, 1)
    with pytest.raises(StepTimeout) as err:
        h.fly_to([[4.0, 5.0]])
    assert str(err.value).startswith("hand-off: not arrived within step_timeout_s = 0.2 s (wall time: ")
    assert str(err.value).endswith(f": vehicle 0 ({EP}) is 5.00 m from its waypoint (map (4.00, 5.00) m).")


# --- landing --------------------------------------------------------------------------------------------------------
def test_landing_px4_command_ardupilot_mode_and_the_disarm_when_still_armed():
    h, aps = handoff(n=2, autopilots=(12, 3), land_timeout_s=0.2)
    for ap in aps:
        heartbeat(ap, armed=True, custom_mode=PX4_OFFBOARD, state=4)
    with pytest.raises(LandFailed) as err:
        h.land()
    (land,) = aps[0].of("COMMAND_LONG", LAND)
    assert land.command == LAND
    (mode,) = aps[1].of("COMMAND_LONG", SET_MODE)
    assert (mode.param1, mode.param2) == (1.0, 9.0)                  # ArduCopter LAND
    cmds = [disarm_command("udpin:127.0.0.1:14540", 1), disarm_command("udpin:127.0.0.1:14541", 2)]
    assert err.value.disarm_commands == cmds
    assert str(err.value).startswith("hand-off: vehicle 0 (udpin:127.0.0.1:14540), vehicle 1 (udpin:127.0.0.1:14541) "
                                     "still armed 0.2 s after the landing command (wall time")
    assert str(err.value).endswith(f"disarm by hand once it is on the ground: {cmds[0]}; {cmds[1]}")
    assert not h._airborne and all(v.mode_held is None and v.setpoint_ned is None for v in h.vehicles)


def test_landing_done_when_disarmed_and_a_refused_landing_says_how_to_disarm():
    h, (ap,) = handoff()
    heartbeat(ap, armed=False, state=3)
    h.land()                                                         # disarmed: done
    h, (ap,) = handoff()
    heartbeat(ap, armed=True, state=4)
    ap.results[LAND] = [4]
    with pytest.raises(LandFailed) as err:
        h.land()
    cmd = disarm_command(EP, 1)
    assert str(err.value) == (f"hand-off: vehicle 0 ({EP}) refused land (MAV_RESULT 4); the landing failed, disarm by "
                              f"hand once on the ground: {cmd}")
    assert err.value.disarm_commands == [cmd]


# --- the caller's view ----------------------------------------------------------------------------------------------
def test_calls_out_of_order_and_the_dry_run():
    ok = dict(occupancy_map=room(), limits=SafetyLimits(0.1, 0.2, 2.0), altitude_m=1.0)
    h = Handoff([EP], frame=None, arena_scale=0.5, **ok)
    for call in (h.positions_map_enu, h.takeoff, h.land, h.fixes):
        with pytest.raises(LinkError, match=r"hand-off: call connect\(\) first\."):
            call()
    with pytest.raises(LinkError, match=r"hand-off: a dry run needs the arena frame \(given, or measured by "
                                        r"align\(\)\)\."):
        h.dry_run([[[1.0, 1.0, 1.0]]])
    h._thread = threading.current_thread()
    with pytest.raises(LinkError, match=r"hand-off: call align\(\) after connect\(\): the arena frame is not known"):
        h.positions_map_enu()
    h = Handoff([EP], frame=ArenaFrame(0.5, [[1.0, 1.0, 0.0]], [math.pi / 2]), **ok)
    # map (4, 2, 1) = arena (2, 1, 1): 1 m east of the origin = the local frame's north (heading 90)
    (local,) = h.dry_run([[[4.0, 2.0, 1.0]]])
    assert local == pytest.approx(np.array([[1.0, 0.0, -1.0]]))
    with pytest.raises(PlanRefused):
        h.dry_run([[[4.0, 2.0, 5.0]]])


def test_the_flight_clock_counts_the_vehicles_own_time():
    class V:
        def __init__(self, index, boot_s):
            self.index, self.boot_s = index, boot_s

    a = V(0, 10.0)
    clock = H._FlightClock([a], jump_s=3.0)
    a.boot_s = 10.5
    assert clock.elapsed(a) == pytest.approx(0.5)
    a.boot_s = 20.0                                                  # a jump ahead: at most the link timeout
    assert clock.elapsed(a) == pytest.approx(3.5)
    a.boot_s = 1.0                                                   # back (a reboot): adds nothing
    assert clock.elapsed(a) == pytest.approx(3.5)
    a.boot_s = 1.25
    assert clock.elapsed(a) == pytest.approx(3.75)
    assert clock.says([a]).startswith(" (counted on the vehicle's own clock, time_boot_ms: ")
    b = V(1, None)                                                   # no clock: wall time
    clock = H._FlightClock([b])
    assert clock.jump_s == 3.0
    assert 0.0 <= clock.elapsed(b) == pytest.approx(clock.wall(), abs=0.05)
    assert clock.says([b]) == " (wall time: the vehicle's time_boot_ms did not advance)"
    c = V(2, 5.0)
    clock = H._FlightClock([c])
    assert clock.elapsed(c) < 0.05                                   # not moved yet: wall time so far


# --- fifth session (issue 27 mutation survivors) ----------------------------------------------------------------------


def test_a_vehicle_that_never_answers_the_connection_is_named_with_what_is_missing():
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # a free UDP port: nothing will ever send to it
    h = Handoff([f"udpin:127.0.0.1:{port}"], occupancy_map=room(), frame=ArenaFrame(1.0, np.array([[1.0, 1.0, 0.0]])),
                limits=SafetyLimits(0.1, 0.2, 2.0), mode="offboard", altitude_m=1.0)
    with pytest.raises(LinkLost) as err:
        h.connect(timeout_s=0.2)
    assert str(err.value) == f"hand-off: no answer within 0.2 s from udpin:127.0.0.1:{port} (no heartbeat)."


def test_refusals_during_takeoff_name_the_command():
    h, (ap,) = handoff()
    ap.results[ARM] = [2]
    with pytest.raises(CommandRefused) as err:
        h.takeoff()
    assert str(err.value) == f"hand-off: vehicle 0 ({EP}) refused arm (MAV_RESULT 2)."
    h, (ap,) = handoff()
    ap.results[TAKEOFF] = [4]
    with pytest.raises(CommandRefused) as err:
        h.takeoff()
    assert str(err.value) == f"hand-off: vehicle 0 ({EP}) refused takeoff (MAV_RESULT 4)."
    h, (ap,) = handoff(autopilots=(3,))  # ArduCopter: GUIDED first
    ap.results[SET_MODE] = [2]
    with pytest.raises(CommandRefused) as err:
        h.takeoff()
    assert str(err.value) == f"hand-off: vehicle 0 ({EP}) refused set mode GUIDED (MAV_RESULT 2)."


def test_a_refused_mission_start_is_named():
    h, (ap,) = handoff(autopilots=(3,), mode="mission")
    heartbeat(ap, armed=True, custom_mode=4, state=4)
    home(ap, lat=47.0, lon=8.0, alt=500.0)
    position(ap, (2.0, 0.0, -1.0))
    ap.results[MISSION_START] = [2]
    with pytest.raises(CommandRefused) as err:
        h.fly_to([[1.0, 3.0]])
    assert str(err.value) == f"hand-off: vehicle 0 ({EP}) refused mission start (MAV_RESULT 2)."


def test_mission_items_hold_nothing_and_pass_through_their_waypoint():
    h, (ap,) = handoff(mode="mission")
    heartbeat(ap, armed=True, custom_mode=PX4_HOLD, state=4)
    position(ap, (2.0, 0.0, -1.0))
    h.fly_to([[1.0, 3.0]])
    (item,) = ap.items
    # NAV_WAYPOINT: param1 hold 0 s, param2 acceptance radius, param3 pass radius 0 (through the point), yaw unset
    assert (item.param1, item.param2, item.param3) == (0.0, pytest.approx(0.1), 0.0) and math.isnan(item.param4)
    assert item.mission_type == 0


def test_setpoints_stream_as_position_only_frames_and_are_counted():
    h, (ap,) = handoff()
    v = h.vehicles[0]
    v.setpoint_ned = np.array([1.0, 2.0, -1.0])
    before = v.stream_count
    h._stream(v)
    h._stream(v)
    assert v.stream_count == before + 2
    sp = ap.of("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert sp.time_boot_ms == 0 and (sp.x, sp.y, sp.z) == (1.0, 2.0, -1.0)
    assert (sp.vx, sp.vy, sp.vz, sp.afx, sp.afy, sp.afz, sp.yaw, sp.yaw_rate) == (0, 0, 0, 0, 0, 0, 0, 0)


def test_positions_are_counted_and_the_fixes_are_what_each_vehicle_said():
    h, (ap,) = handoff()
    v = h.vehicles[0]
    n = v.position_count
    position(ap, (0.5, -0.5, -1.0))
    position(ap, (0.75, -0.5, -1.0))
    assert v.position_count == n + 2
    home(ap, lat=47.5, lon=8.25, alt=400.0, ned=(0.25, 0.0, 0.0))
    (fix,) = h.fixes()
    assert fix.home_geodetic == pytest.approx((47.5, 8.25, 400.0))
    assert fix.home_local_ned.tolist() == [0.25, 0.0, 0.0] and fix.position_ned.tolist() == [0.75, -0.5, -1.0]


def test_a_mission_upload_that_is_never_answered_times_out_naming_the_vehicles():
    h, (ap,) = handoff(mode="mission", step_timeout_s=0.3)
    heartbeat(ap, armed=True, custom_mode=PX4_HOLD, state=4)
    position(ap, (2.0, 0.0, -1.0))
    answer = ap.answer
    ap.answer = lambda m: None if m.get_type() == "MISSION_COUNT" else answer(m)  # never asks for an item
    with pytest.raises(LinkLost) as err:
        h.fly_to([[1.0, 3.0]])
    assert str(err.value) == "hand-off: mission upload to vehicle(s) [0] did not finish within 0.3 s."
    assert ap.of("MISSION_COUNT") and not ap.items


# --- sixth session (issue 27 mutation survivors, second pass) ---------------------------------------------------------
# Most of these run the hand-off on a fake clock: ``sleep`` moves it on at once (and may let a vehicle speak), so
# every wait, resend and stream happens at a known time whatever the machine's load.


class FakeTime:
    """Stands in for the ``time`` module inside mavlink/handoff.py only."""

    def __init__(self, t0: float = 1024.0) -> None:
        self.t = t0                      # 1024 + k / 64 is exact in binary floating point
        self.on_sleep = None

    def monotonic(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt
        if self.on_sleep is not None:
            self.on_sleep()


@pytest.fixture
def clock(monkeypatch):
    fake = FakeTime()
    monkeypatch.setattr(H, "time", fake)
    return fake


class LinkedAutopilot(Autopilot):
    """A vehicle behind a link: what it says waits on the link until the hand-off's own thread reads it."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.waiting: collections.deque = collections.deque()

    def say(self, msg):
        self.waiting.append(mavlink.MAVLink(None).decode(bytearray(msg.pack(self.me))))

    def recv_msg(self):
        return self.waiting.popleft() if self.waiting else None


def test_the_link_thread_says_a_heartbeat_each_second_and_streams_setpoints_at_20_hz(clock):
    h, (ap,) = handoff()
    v = h.vehicles[0]
    t0 = clock.t

    def recv_msg():                                  # nothing waits on the link; each round takes 1/64 s
        clock.t += 1 / 64
        if clock.t >= t0 + 3.0:
            h._stop.set()
        return None

    ap.recv_msg = recv_msg
    v.setpoint_ned = np.array([1.0, 2.0, -1.0])      # a setpoint the thread may see before fly_to's first stream
    h._run()                                         # rounds k = 0 .. 191 at t0 + k / 64
    beats = ap.of("HEARTBEAT")
    # due when a second has passed since the last: rounds 0, 64 and 128
    assert len(beats) == 3
    for b in beats:                                  # a ground station: MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, ACTIVE
        assert (b.type, b.autopilot, b.base_mode, b.custom_mode, b.system_status) == (6, 8, 0, 0, 4)
        assert (b.get_srcSystem(), b.get_srcComponent()) == (255, 190)
    sp = ap.of("SET_POSITION_TARGET_LOCAL_NED")
    # due when 0.05 s have passed since the last, checked after each round's 1/64 s: every 4th round, 48 in 3 s
    assert len(sp) == 48
    assert all((m.x, m.y, m.z) == (1.0, 2.0, -1.0) for m in sp)


def test_a_command_accepted_after_a_slow_send_is_sent_once(clock):
    h, (ap,) = handoff(step_timeout_s=5.0)
    write = ap.write

    def slow_write(data):                            # the link takes 0.5 s to take the bytes; the answer is at once
        clock.t += 0.5
        write(data)

    ap.write = slow_write
    h._commands(ARM, lambda v: (1,), what="arm")     # accepted: nothing is resent to a vehicle no longer pending
    assert [m.confirmation for m in ap.of("COMMAND_LONG", ARM)] == [0]


def test_an_unanswered_mission_count_is_said_again_after_each_silence_of_the_retry_time(clock):
    h, (ap,) = handoff(mode="mission", step_timeout_s=1.0)
    said_at = []
    answer = ap.answer

    def deaf(m):
        if m.get_type() == "MISSION_COUNT":
            said_at.append(clock.t)
        else:
            answer(m)

    ap.answer = deaf
    with pytest.raises(LinkLost, match=r"mission upload to vehicle\(s\) \[0\] did not finish within 1 s"):
        h._upload([[(470000000, 80000000, 1.0)]])
    # said at once, then again after each 0.3 s of silence (checked every 2 ms) until the 1 s timeout: 4 times
    assert len(said_at) == 4
    assert np.diff(said_at) == pytest.approx([0.3, 0.3, 0.3], abs=0.0025)
    (m, *_) = ap.of("MISSION_COUNT")
    assert (m.target_system, m.target_component, m.count, m.mission_type) == (1, 1, 1, 0)


def test_a_mission_item_lost_on_the_way_is_sent_again_and_the_upload_finishes(clock):
    h, (ap,) = handoff(mode="mission", step_timeout_s=5.0)
    item_at = []
    answer = ap.answer

    def lossy(m):
        if m.get_type() == "MISSION_ITEM_INT":
            item_at.append(clock.t)
            if len(item_at) == 1:
                return                               # the first copy is lost
        answer(m)

    ap.answer = lossy
    h._upload([[(470000000, 80000000, 1.0)]])
    assert len(item_at) == 2 and item_at[1] - item_at[0] == pytest.approx(0.3, abs=0.0025)
    (item,) = ap.items                               # the copy that got through
    assert (item.seq, item.x, item.y, item.z) == (0, 470000000, 80000000, 1.0)


def test_offboard_asks_for_the_mode_after_three_setpoints_only_of_the_vehicles_not_in_it(clock):
    h, aps = handoff(n=2)                            # origins map (1, 1) and (3, 1)
    heartbeat(aps[0], armed=True, custom_mode=PX4_HOLD, state=4)
    heartbeat(aps[1], armed=True, custom_mode=PX4_OFFBOARD, state=4)
    for ap in aps:                                   # both at their targets already: map (x, 2, 1) = local (1, 0, -1)
        position(ap, (1.0, 0.0, -1.0))
    clock.on_sleep = lambda: position(aps[0], (1.0, 0.0, -1.0))   # vehicle 0 reports a position each round
    t_start = clock.t
    h.fly_to([[1.0, 2.0], [3.0, 2.0]])
    t_end = clock.t
    kinds = [m.get_type() for m in aps[0].sent]
    first_mode = kinds.index("COMMAND_LONG")
    assert aps[0].sent[first_mode].command == SET_MODE
    assert kinds[:first_mode] == ["SET_POSITION_TARGET_LOCAL_NED"] * 3     # three setpoints, then OFFBOARD
    assert not aps[1].of("COMMAND_LONG")             # in OFFBOARD already: no wait for its stream, no mode change
    assert 0.0 < h.last_ack_latency_s <= t_end - t_start


def test_a_vehicle_that_leaves_offboard_while_flying_ends_the_step_and_older_words_are_not_its_last(clock):
    h, (ap,) = handoff()
    heartbeat(ap, armed=True, custom_mode=PX4_OFFBOARD, state=4)
    position(ap, (0.0, 0.0, -1.0))                   # map (1, 1, 1); the target (1, 2, 1) lies 1 m north
    ap.say(ap.me.statustext_encode(6, b"Takeoff complete"))   # said before this step
    clock.on_sleep = lambda: heartbeat(ap, armed=True, custom_mode=PX4_HOLD, state=4)
    with pytest.raises(ControlLost) as err:
        h.fly_to([[1.0, 2.0]])
    assert str(err.value) == (f"hand-off: vehicle 0 ({EP}) left OFFBOARD for HOLD 1.00 m from its waypoint; its "
                              "failsafe or a pilot took over, and the hand-off never takes a vehicle back: the "
                              "mission stops here.")


def test_vehicles_that_never_take_the_stream_are_named_in_one_sentence(clock):
    h, aps = handoff(n=2)                            # both in HOLD; no position report, so one setpoint each
    for ap in aps:
        position(ap, (0.0, 0.0, -1.0))
    with pytest.raises(LinkLost) as err:
        h.fly_to([[1.0, 2.0], [3.0, 2.0]])
    assert str(err.value) == ("hand-off: vehicle 0 (udpin:127.0.0.1:14540), vehicle 1 (udpin:127.0.0.1:14541) did "
                              "not receive the setpoint stream within 0.3 s.")
    assert not aps[0].of("COMMAND_LONG") and not aps[1].of("COMMAND_LONG")


def test_a_mission_step_that_does_not_arrive_names_the_gap_and_the_waypoint(clock):
    h, (ap,) = handoff(mode="mission")
    heartbeat(ap, armed=True, custom_mode=PX4_HOLD, state=4)
    position(ap, (0.0, 0.0, -1.0))                   # map (1, 1, 1); the target (1, 3, 1) lies 2 m north
    with pytest.raises(StepTimeout) as err:
        h.fly_to([[1.0, 3.0]])
    assert str(err.value) == (f"hand-off: not arrived within step_timeout_s = 0.3 s (wall time: the vehicle's "
                              f"time_boot_ms did not advance): vehicle 0 ({EP}) is 2.00 m from its waypoint (map "
                              "(1.00, 3.00) m).")


def test_only_px4_vehicles_get_the_land_command_and_they_land_where_they_are(clock):
    h, aps = handoff(n=2, autopilots=(12, 3))
    for ap in aps:
        heartbeat(ap, armed=False, state=3)          # disarmed: the wait ends at once
    h.land()
    (land,) = aps[0].of("COMMAND_LONG", LAND)
    # MAV_CMD_NAV_LAND: abort altitude 0 (default), precision landing off, param3 empty; yaw, lat, lon, alt NaN:
    # where it is
    assert (land.param1, land.param2, land.param3) == (0.0, 0.0, 0.0)
    assert all(math.isnan(p) for p in (land.param4, land.param5, land.param6, land.param7))
    assert not aps[1].of("COMMAND_LONG", LAND)       # ArduCopter lands by its LAND mode
    (mode,) = aps[1].of("COMMAND_LONG", SET_MODE)
    assert (mode.param1, mode.param2) == (1.0, 9.0)


def test_align_measures_the_frame_and_the_hand_off_flies_in_it_from_then_on():
    h, (ap,) = handoff(frame=None, arena_scale=0.5)
    position(ap, (0.5, 0.0, 0.0))                    # half an arena metre north of its local origin
    team = h.align(Alignment(method="origin", origin_map_xy=(2.0, 3.0)), starts_map_xy=[[2.0, 3.0]])
    assert h.frame is team.frame and h.aligned is team
    # the origin: map (2, 3) = arena (1, 1.5); the vehicle: arena (1, 2) = map (2, 4), 0.5 arena m from its start
    assert team.frame.origins_enu.tolist() == [[1.0, 1.5, 0.0]]
    assert team.measured_map.tolist() == [[2.0, 4.0, 0.0]]
    assert team.offsets_m.tolist() == [0.5]
    assert team.names == [f"vehicle 0 ({EP})"]
    assert h.positions_map_enu().tolist() == [[2.0, 4.0, 0.0]]


def _connect_with(monkeypatch, aps, **kw):
    opened = []

    def open_link(conn, **opts):
        opened.append((conn, opts))
        return aps[len(opened) - 1]

    monkeypatch.setattr(H, "open_link", open_link)
    h = Handoff([f"udpin:127.0.0.1:{14540 + i}" for i in range(len(aps))], occupancy_map=room(),
                frame=ArenaFrame(1.0, np.array([[1.0 + 2 * i, 1.0, 0.0] for i in range(len(aps))])),
                limits=SafetyLimits(0.1, 0.2, 2.0), altitude_m=1.0, **kw)
    return h, opened


def test_connect_names_what_each_vehicle_did_not_say(monkeypatch):
    aps = [LinkedAutopilot(sysid=i + 1) for i in range(3)]
    heartbeat(aps[0])                                # a heartbeat only
    heartbeat(aps[1])                                # a heartbeat and a position, no home
    position(aps[1], (0.0, 0.0, 0.0))
    h, _ = _connect_with(monkeypatch, aps)           # the third says nothing
    with pytest.raises(LinkLost) as err:
        h.connect(timeout_s=0.3)
    assert str(err.value) == ("hand-off: no answer within 0.3 s from udpin:127.0.0.1:14540 (no position), "
                              "udpin:127.0.0.1:14541 (no home position), udpin:127.0.0.1:14542 (no heartbeat).")
    assert all(ap.closed for ap in aps)
    # the two that were heard are asked for their home: MAV_CMD_REQUEST_MESSAGE (512) of HOME_POSITION (242)
    for ap in aps[:2]:
        asks = ap.of("COMMAND_LONG", 512)
        assert asks and all(m.param1 == 242.0 for m in asks)
    assert not aps[2].of("COMMAND_LONG")           # never heard: nothing asked of it


def test_connect_returns_once_each_vehicle_said_heartbeat_position_and_home(monkeypatch):
    ap = LinkedAutopilot(sysid=4)
    heartbeat(ap)
    position(ap, (0.0, 0.0, 0.0))
    home(ap)
    h, opened = _connect_with(monkeypatch, [ap])
    with h.connect(timeout_s=5.0):
        assert h._thread.name == "viper-handoff" and h._thread.daemon and h._thread.is_alive()
        assert h.vehicles[0].sysid == 4 and h.vehicles[0].home == pytest.approx((47.0, 8.0, 500.0))
        assert opened == [(EP, dict(source_system=255, source_component=190, tlog_path=None, signing_key=None,
                                    link_id=1))]
    assert ap.closed and h._thread is None


def test_a_target_with_a_missing_coordinate_is_refused_as_not_finite_before_anything_is_sent():
    h, (ap,) = handoff()
    heartbeat(ap, armed=True, custom_mode=PX4_OFFBOARD, state=4)
    position(ap, (0.0, 0.0, -1.0))
    with pytest.raises(PlanRefused) as err:
        h.fly_to([[None, 2.0]])                                      # read as NaN
    assert str(err.value) == "plan refused: agent 0, waypoint 0 is not a finite point: [nan, 2.0, 1.0]."
    assert ap.sent == []
