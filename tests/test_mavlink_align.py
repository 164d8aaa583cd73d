"""Where the vehicles really stand: the team's frames measured at connection (HOME_POSITION and
LOCAL_POSITION_NED against the arena's geodetic tie), a motion-capture origin with a heading, drones
refused at a spawn that touches a wall, a refused arm that says why, and ArduPilot's GUIDED / AUTO."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mavlink_peers import HOST, free_udp_ports
from test_mavlink_handoff import ring_map

from viper_sim.errors import ConfigError, PlanRefused
from viper_sim.mavlink.align import Alignment, VehicleFix, align_team
from viper_sim.mavlink.arena import ArenaFrame, local_ned_to_arena, local_ned_to_map, map_to_local_ned
from viper_sim.mavlink.handoff import CommandRefused, Handoff
from viper_sim.mavlink.safety import SafetyLimits
from viper_sim.mavlink.vehicle import start_fleet

SCALE = 0.5


def handoff_for(base: int, n: int, occ, **kw) -> Handoff:
    return Handoff([f"udpin:{HOST}:{base + i}" for i in range(n)], occupancy_map=occ, frame=None, arena_scale=SCALE,
                   limits=SafetyLimits(0.05, 0.1, 1.0), mode=kw.pop("mode", "offboard"), altitude_m=0.4,
                   acceptance_radius_m=0.05, step_timeout_s=20, **kw)


def test_vehicles_standing_off_their_starts_are_measured_refused_by_starts_and_taken_as_they_stand():
    occ, n = ring_map(), 2
    starts_map = np.array([[3.0, 3.0], [3.0, 12.0]])
    # vehicle 0 stands 0.2 m (arena) east of its start, vehicle 1 0.6 m (arena) north of its start
    standing = (starts_map + [[0.4, 0.0], [0.0, 1.2]]) * SCALE
    base = free_udp_ports(n)
    with start_fleet(n, occupancy_map=occ, arena_scale=SCALE, starts_enu=np.c_[standing, np.zeros(n)],
                     port_base=base, speed="max") as fleet:
        with handoff_for(base, n, occ) as h:
            h.connect(10.0)
            with pytest.raises(PlanRefused) as err:
                h.align(Alignment("starts", tolerance_m=0.3), starts_map)
            msg = str(err.value)
            assert msg.startswith("align starts: vehicle 1 (") and "stands 0.60 m from its start" in msg
            assert msg.count(".") >= 1 and "\n" not in msg and "align_tolerance_m = 0.3 m" in msg
            team = h.align(Alignment("vehicles"), starts_map)
            # measured through HOME_POSITION's latitude / longitude (degE7: about a centimetre)
            assert team.measured_map[:, :2] * SCALE == pytest.approx(standing, abs=0.01)
            assert team.offsets_m == pytest.approx([0.2, 0.6], abs=0.01)
            assert team.frame.origins_enu[:, :2] == pytest.approx(fleet.origins_enu[:, :2], abs=0.01)
            record = team.to_dict()
            assert record["method"] == "vehicles" and record["max_offset_m"] == pytest.approx(0.6, abs=0.01)
            # in this frame telemetry is where the simulator has the drones
            assert h.positions_map_enu()[:, :2] * SCALE == pytest.approx(fleet.truth_positions_enu()[:, :2], abs=0.01)


def test_a_motion_capture_origin_with_a_heading_turns_every_local_frame():
    occ = ring_map()
    fix = VehicleFix(None, np.zeros(3), np.array([1.0, 0.0, -0.3]))   # 1 m along the capture frame's north
    team = align_team([fix], Alignment("origin", origin_map_xy=(4.0, 4.0), origin_heading_deg=90.0), SCALE, occ,
                      ["vehicle 0"], starts_map_xy=[[6.0, 4.0]])
    # the capture frame's north points to the map's east: 1 m (arena) = 2 m (map) east of (4, 4)
    assert team.measured_map[0] == pytest.approx([6.0, 4.0, 0.3])
    assert team.offsets_m == pytest.approx([0.0], abs=1e-9)
    frame = team.frame
    p = np.array([7.0, 5.0, 0.4])
    assert local_ned_to_map(frame, 0, map_to_local_ned(frame, 0, p)) == pytest.approx(p)
    with pytest.raises(PlanRefused, match="inside a wall"):
        align_team([VehicleFix(None, np.zeros(3), np.array([0.0, 2.0, 0.0]))], Alignment("origin", origin_map_xy=(
            4.0, 8.0)), SCALE, occ, ["vehicle 0"])     # 2 m (arena) east of (4, 8): map (8, 8), the island
    with pytest.raises(PlanRefused, match="reports no geodetic home"):
        align_team([fix], Alignment("vehicles"), SCALE, occ, ["vehicle 0"])
    with pytest.raises(ConfigError, match="vehicles.align must be one of starts, vehicles, origin"):
        Alignment("mocap")
    assert local_ned_to_arena(ArenaFrame(1.0, [[0, 0, 0]], [math.pi / 2]), 0, [1.0, 0.0, 0.0]) == pytest.approx(
        [1.0, 0.0, 0.0])


def test_mujoco_drones_touching_a_wall_at_spawn_are_refused_naming_the_wall():
    occ = ring_map()
    # the border wall's inner face is at map x = 0.4 (arena 0.2): a Crazyflie (0.068 m) centred 0.05 m from it
    with pytest.raises(ConfigError) as err:
        start_fleet(1, model="mujoco", occupancy_map=occ, arena_scale=SCALE, starts_enu=[[0.25, 3.0, 0.0]],
                    port_base=free_udp_ports(1))
    msg = str(err.value)
    assert msg.startswith("vehicle 0's start at map (0.50, 6.00) m is 0.050 m (arena) from the wall at cell row 14, "
                          "col 0; a crazyflie2 needs 0.068 m")
    assert "\n" not in msg


def test_a_refused_arm_says_why():
    occ, n = ring_map(), 1
    base = free_udp_ports(n)
    with start_fleet(n, occupancy_map=occ, arena_scale=SCALE, starts_enu=[[1.5, 1.5, 0.0]], port_base=base,
                     speed="max") as fleet:
        fleet.model.crashed[0] = True     # as a MuJoCo drone that touched something
        with handoff_for(base, n, occ) as h:
            h.connect(10.0)
            h.align(Alignment("vehicles"))
            with pytest.raises(CommandRefused) as err:
                h.takeoff()
    assert "refused arm (MAV_RESULT 2): Arming denied: crashed, touching an obstacle." in str(err.value)
    assert err.value.end == "refused"


@pytest.mark.parametrize("mode", ["offboard", "mission"])
def test_vehicles_presenting_as_ardupilot_fly_three_steps_in_guided_or_auto(mode):
    occ, n = ring_map(), 2
    base = free_udp_ports(n)
    starts = np.array([[3.0, 3.0], [5.0, 3.0]])
    with start_fleet(n, occupancy_map=occ, arena_scale=SCALE, starts_enu=np.c_[starts * SCALE, np.zeros(n)],
                     port_base=base, speed="max", autopilot="ardupilot") as fleet:
        with handoff_for(base, n, occ, mode=mode) as h:
            h.connect(10.0)
            assert h.autopilots() == ["ArduPilot", "ArduPilot"]
            h.align(Alignment("starts"), starts)
            h.takeoff()
            assert {s["mode"] for s in fleet.status()} == {"GUIDED"}
            for targets in ([[3.0, 5.0], [5.0, 5.0]], [[3.0, 3.0], [5.0, 3.0]], [[4.0, 2.0], [12.0, 3.0]]):
                arrived = h.fly_to(targets)
                assert arrived[:, :2] == pytest.approx(np.array(targets, float), abs=0.05 / SCALE)
                assert {s["mode"] for s in fleet.status()} == {"GUIDED" if mode == "offboard" else "AUTO"}
            if mode == "mission":   # item 0 is home, the waypoint is item 1
                assert all(len(v.mission) == 2 for v in fleet.vehicles)
            h.land()
    assert all(not s["armed"] for s in fleet.status())


def test_a_mujoco_vehicle_grazing_a_wall_is_a_crash_named_with_what_it_touched():
    from viper_sim.mavlink.handoff import VehicleCrashed

    occ, base = ring_map(), free_udp_ports(1)
    with start_fleet(1, model="mujoco", occupancy_map=occ, arena_scale=SCALE, starts_enu=[[1.5, 1.5, 0.0]],
                     port_base=base, speed="max") as fleet:
        with Handoff([f"udpin:{HOST}:{base}"], occupancy_map=occ, frame=None, arena_scale=SCALE,
                     limits=SafetyLimits(0.0, 0.1, 1.0), altitude_m=0.3, acceptance_radius_m=0.05,
                     step_timeout_s=20) as h:
            h.connect(10.0)
            h.align(Alignment("starts"), [[3.0, 3.0]])
            h.takeoff()
            # no margin asked: the plan passes, but it ends 0.01 m (arena) from the border wall, closer than the
            # Crazyflie's rotor tips reach
            with pytest.raises(VehicleCrashed) as err:
                h.fly_to([[6.0, 0.42]])
        assert fleet.model.crashed[0] and fleet.model.sim.crash_events[0].other.startswith("wall")
    msg = str(err.value)
    assert msg.startswith("hand-off: vehicle 0 (") and ": crash: touching wall" in msg and err.value.end == "crash"
