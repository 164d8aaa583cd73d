"""The hand-off: a planner's plan flown by three MuJoCo vehicles, mission upload through a lossy link,
signing, and plans refused before a single packet leaves."""

from __future__ import annotations

import time

import numpy as np
import pytest
from mavlink_peers import HOST, LossyRelay, free_udp_ports

from viper_sim.errors import ConfigError, LinkError, PlanRefused
from viper_sim.maps import OccupancyMap
from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.handoff import Handoff
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.safety import SafetyLimits
from viper_sim.mavlink.vehicle import start_fleet

KEY = bytes(range(100, 132))
SENT_TYPES = ("COMMAND_LONG", "COMMAND_INT", "MISSION_COUNT", "MISSION_ITEM_INT", "SET_POSITION_TARGET_LOCAL_NED")


def ring_map() -> OccupancyMap:
    """16 m x 16 m: a wall around, a 4.8 m square island in the middle (one loop), start near a corner."""
    free = np.ones((40, 40), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    free[14:26, 14:26] = False
    return OccupancyMap.from_free(free, cell_size=0.4, origin=(0.2, 0.2), start=(6, 6), name="ring")


def endpoints(base: int, n: int) -> list[str]:
    return [f"udpin:{HOST}:{base + i}" for i in range(n)]


def telemetry_error_once_hovering(handoff, fleet, frame, timeout_s: float = 2.0) -> float:
    """Largest telemetry-vs-simulator distance (arena m), re-read until it is under 1 cm or the
    timeout ends (then the last value: a frame or scale error stays far above 1 cm)."""
    deadline = time.monotonic() + timeout_s
    while True:
        err = float(np.abs(frame.map_to_arena(handoff.positions_map_enu()) - fleet.truth_positions_enu()).max())
        if err < 0.01 or time.monotonic() > deadline:
            return err
        time.sleep(0.05)


def test_three_mujoco_vehicles_fly_a_planners_plan_telemetry_within_1cm_of_the_simulator():
    from viper_sim.planners import BeliefView, make_planner
    from viper_sim.pursuit import World, WorldConfig

    occ, scale, n = ring_map(), 0.5, 3
    world = World(occ, WorldConfig(n_agents=n, max_steps=16), seed=0)
    obs = world.reset(seed=0)
    planner = make_planner("greedy")
    planner.reset(0)
    view = BeliefView(world)
    starts = np.column_stack([world.agent_xy * scale, np.zeros(n)])
    base = free_udp_ports(n)
    limits = SafetyLimits(margin_m=0.08, alt_min_m=0.1, alt_max_m=0.45)
    with start_fleet(n, model="mujoco", occupancy_map=occ, arena_scale=scale, starts_enu=starts, port_base=base,
                     speed="max", params={"MPC_XY_CRUISE": 1.5, "MPC_ACC_HOR": 2.0}) as fleet:
        frame = ArenaFrame(scale, fleet.origins_enu)
        with Handoff(endpoints(base, n), occupancy_map=occ, frame=frame, limits=limits, mode="offboard",
                     altitude_m=0.3, acceptance_radius_m=0.03, step_timeout_s=30) as handoff:
            handoff.connect(10.0)
            handoff.takeoff()
            moved = 0.0
            for _ in range(2):
                actions = planner.plan(obs, view)
                nodes = [obs[i].neighbors[obs[i].current, actions[i]] for i in range(n)]
                targets = world.layout.xy[nodes]
                before = handoff.positions_map_enu()
                arrived = handoff.fly_to(targets)
                truth_map = frame.arena_to_map(fleet.truth_positions_enu())
                # telemetry vs the simulator, in arena metres: within 1 cm once the vehicles hover (just
                # after arrival they still creep, and under load a datagram is a few ms old)
                assert telemetry_error_once_hovering(handoff, fleet, frame) < 0.01
                assert np.linalg.norm(truth_map[:, :2] - targets, axis=1).max() < 0.03 / scale + 1e-9
                moved += float(np.linalg.norm(arrived[:, :2] - before[:, :2], axis=1).max())
                obs = world.step_to(arrived[:, :2]).observations
            assert moved > 3.0            # the planner really sent them somewhere (map metres)
            assert not fleet.model.crashed.any()
            handoff.land()
    assert all(not s["armed"] for s in fleet.status())


def test_mission_upload_completes_through_20_percent_loss_each_way():
    occ, n = ring_map(), 1
    base, client = free_udp_ports(1), free_udp_ports(1)
    with start_fleet(n, occupancy_map=occ, arena_scale=1.0, starts_enu=[[3.0, 3.0, 0.0]], port_base=base,
                     speed=4.0) as fleet, LossyRelay(base, client, loss=0.2, seed=3) as relay:
        frame = ArenaFrame(1.0, fleet.origins_enu)
        with Handoff([f"udpin:{HOST}:{client}"], occupancy_map=occ, frame=frame, limits=SafetyLimits(0.2, 0.1, 2.0),
                     mode="mission", altitude_m=0.3, acceptance_radius_m=0.1, step_timeout_s=20) as handoff:
            handoff.connect(10.0)
            handoff.takeoff()
            for target in ([4.0, 3.0], [4.0, 4.5]):
                pos = handoff.fly_to([target])
                assert pos[0, :2] == pytest.approx(target, abs=0.1)
        v = fleet.vehicles[0]
        assert v.received["MISSION_ITEM_INT"] >= 2 and len(v.mission) == 1
        # seed 3 drops the 5th datagram to the vehicle (and the 2nd to the client); every upload sends more
        assert relay.dropped["to_vehicle"] > 0 and relay.dropped["to_client"] > 0
        total = relay.dropped["to_client"] + relay.forwarded["to_client"]
        lost = relay.dropped["to_client"] / total
        # the relay drops each datagram with p = 0.2: within 4 standard errors of it for the count that passed
        assert abs(lost - 0.2) < 4.0 * (0.2 * 0.8 / total) ** 0.5


def test_refused_plans_never_reach_a_vehicle_and_signed_handoff_is_accepted(tmp_path):
    occ, n = ring_map(), 2
    base = free_udp_ports(n)
    starts = [[3.0, 3.0, 0.0], [4.0, 3.0, 0.0]]
    with start_fleet(n, occupancy_map=occ, starts_enu=starts, port_base=base, speed=4.0, signing_key=KEY) as fleet:
        frame = ArenaFrame(1.0, fleet.origins_enu)
        with Handoff(endpoints(base, n), occupancy_map=occ, frame=frame, limits=SafetyLimits(0.2, 0.1, 2.0),
                     mode="mission", altitude_m=0.5, step_timeout_s=10, signing_key=KEY, tlog_dir=tmp_path) as handoff:
            handoff.connect(10.0)
            handoff.takeoff()                      # signed commands: accepted
            assert all(s["armed"] for s in fleet.status())
            counts = [sum(v.received[t] for t in SENT_TYPES) for v in fleet.vehicles]
            bad_plans = {
                "inside a wall": [[7.0, 7.0], [4.0, 4.0]],                 # the island spans 5.6..10.4 m
                "outside the arena": [[3.0, 3.0], [17.0, 3.0]],
                "from a wall": [[0.5, 3.0], [4.0, 3.0]],                     # 0.1 m from the border wall
                "passes through a wall": [[3.0, 3.0], [8.0, 12.0]],         # agent 1 cuts across the island
            }
            for rule, targets in bad_plans.items():
                with pytest.raises(PlanRefused, match=rule):
                    handoff.fly_to(targets)
            with pytest.raises(PlanRefused, match="agent 0, waypoint 0 .* altitude 2.50 m"):
                handoff.fly_to([[3.0, 3.0, 2.5], [4.0, 3.0, 0.5]])
            assert [sum(v.received[t] for t in SENT_TYPES) for v in fleet.vehicles] == counts
            handoff.land()
    # the hand-off's own .tlog: what it sent (signed) and what it heard
    log = mavutil.mavlink_connection(str(tmp_path / "handoff_vehicle0.tlog"))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "LOCAL_POSITION_NED", "HOME_POSITION"} <= kinds


def test_dry_run_needs_no_link_and_names_agent_waypoint_rule():
    occ = ring_map()
    frame = ArenaFrame(0.5, [[1.5, 1.5, 0.0], [2.0, 1.5, 0.0]])
    handoff = Handoff(["udpin:127.0.0.1:9", "udpin:127.0.0.1:10"], occupancy_map=occ, frame=frame,
                      limits=SafetyLimits(0.1, 0.1, 1.0), altitude_m=0.3)
    good = [np.array([[3.0, 3.0, 0.3], [3.0, 12.0, 0.3]]), np.array([[4.0, 3.0, 0.3]])]
    local = handoff.dry_run(good)
    # agent 0: map (3, 12) -> arena (1.5, 6.0) -> 4.5 m north of its origin, 0 east, 0.3 up
    assert local[0][1] == pytest.approx([4.5, 0.0, -0.3])
    bad = [good[0], np.array([[4.0, 8.0, 0.3], [12.0, 8.0, 0.3]])]
    with pytest.raises(PlanRefused, match=r"agent 1, waypoint 1 at \(12.00, 8.00, 0.30\) map m: the straight "
                                          r"segment from \(4.00, 8.00\) passes through a wall"):
        handoff.dry_run(bad)
    with pytest.raises(LinkError, match="connect"):
        handoff.fly_to([[3.0, 3.0], [4.0, 3.0]])
    with pytest.raises(ConfigError, match="not understood"):
        Handoff(["bogus:1"], occupancy_map=occ, frame=ArenaFrame(1.0, [[0, 0, 0]]), limits=SafetyLimits(),
                altitude_m=0.3)
    with pytest.raises(ConfigError, match="outside the safety limits"):
        Handoff(["udpin:127.0.0.1:9"], occupancy_map=occ, frame=ArenaFrame(1.0, [[0, 0, 0]]),
                limits=SafetyLimits(0.1, 0.1, 1.0), altitude_m=3.0)


def test_the_ground_side_parses_each_udp_datagram_on_its_own():
    """A datagram that ends inside a frame must not swallow the next one (as a byte-stream parse would)."""
    import socket
    import time

    from viper_sim.mavlink.link import open_link, recv_next

    def heartbeat_bytes() -> bytes:
        enc = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        enc.robust_parsing = True
        return enc.heartbeat_encode(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4,
                                    0, 0, 0).pack(enc)

    def received(read) -> list[str]:
        port = free_udp_ports(1)
        link = open_link(f"udpin:{HOST}:{port}", source_system=255)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.sendto(b"\xfd\xff\x00\x00\x00", (HOST, port))  # a header promising 255 bytes that never come
            sock.sendto(heartbeat_bytes(), (HOST, port))
            kinds: list[str] = []
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline and "HEARTBEAT" not in kinds:
                kinds += [m.get_type() for m in (read(link) or [])]
                time.sleep(0.01)
            return kinds
        finally:
            sock.close()
            link.close()

    assert "HEARTBEAT" in received(recv_next)
    assert "HEARTBEAT" not in received(lambda link: [m] if (m := link.recv_msg()) else None)  # the old way


def test_an_offboard_refusal_is_asked_again_and_a_lasting_one_named_in_one_sentence():
    """PX4 denies OFFBOARD while it has not seen the setpoint stream (a stall of the ground side can
    open a gap); the hand-off keeps streaming and asks again, as a ground station does."""
    from viper_sim.mavlink import px4

    occ, n = ring_map(), 1

    def deny(vehicle, times: int) -> list[int]:
        real, left = vehicle.set_mode, [times]

        def set_mode(main, sub):
            if px4.custom_mode(main, sub) == px4.OFFBOARD and left[0] > 0:
                left[0] -= 1
                vehicle.say("offboard refused: no setpoint stream")
                return mavutil.mavlink.MAV_RESULT_DENIED
            return real(main, sub)

        vehicle.set_mode = set_mode
        return left

    for times, timeout in ((2, 10.0), (10**6, 1.5)):
        base = free_udp_ports(n)
        with start_fleet(n, occupancy_map=occ, arena_scale=1.0, starts_enu=[[3.0, 3.0, 0.0]], port_base=base,
                         speed=4.0) as fleet:
            left = deny(fleet.vehicles[0], times)
            frame = ArenaFrame(1.0, fleet.origins_enu)
            with Handoff(endpoints(base, n), occupancy_map=occ, frame=frame, limits=SafetyLimits(0.2, 0.1, 2.0),
                         mode="offboard", altitude_m=0.3, acceptance_radius_m=0.1, step_timeout_s=timeout) as handoff:
                handoff.connect(10.0)
                handoff.takeoff()
                if times == 2:
                    assert handoff.fly_to([[4.0, 3.0]])[0, :2] == pytest.approx([4.0, 3.0], abs=0.1)
                    assert fleet.status()[0]["mode"] == "OFFBOARD"
                    assert left == [0]  # both refusals were met, and answered by asking again
                else:
                    with pytest.raises(LinkError) as err:
                        handoff.fly_to([[4.0, 3.0]])
                    msg = str(err.value)
                    assert "refused set mode OFFBOARD for 1.5 s" in msg and "no setpoint stream" in msg
                    assert msg.startswith("hand-off: vehicle 0") and msg.endswith(".") and "\n" not in msg


def test_flight_waits_count_the_vehicles_own_clock_so_a_simulation_slower_than_real_time_is_not_cut_short():
    occ, base = ring_map(), free_udp_ports(1)
    # 0.3 x real time (a loaded computer's simulation): the 1 m step needs about 2 s of flight, 7 s of wall time
    with start_fleet(1, occupancy_map=occ, arena_scale=1.0, starts_enu=[[3.0, 3.0, 0.0]], port_base=base,
                     speed=0.3) as fleet:
        frame = ArenaFrame(1.0, fleet.origins_enu)
        with Handoff(endpoints(base, 1), occupancy_map=occ, frame=frame, limits=SafetyLimits(0.2, 0.1, 2.0),
                     mode="offboard", altitude_m=0.3, acceptance_radius_m=0.1, step_timeout_s=4.0) as handoff:
            handoff.connect(10.0)
            handoff.takeoff()
            wall0, sim0 = time.monotonic(), fleet.sim_time
            assert handoff.fly_to([[4.0, 3.0]])[0, :2] == pytest.approx([4.0, 3.0], abs=0.1)
            wall_s, sim_s = time.monotonic() - wall0, fleet.sim_time - sim0
    assert sim_s < 4.0 < wall_s   # within the vehicle's 4 s; a wall-clock timeout would have refused it


def test_the_flight_clock_follows_time_boot_ms_skips_a_reboot_and_falls_back_to_wall_time():
    from types import SimpleNamespace

    from viper_sim.mavlink.handoff import _FlightClock

    running, rebooting, frozen = (SimpleNamespace(index=i, boot_s=b) for i, b in enumerate((100.0, 50.0, 0.0)))
    clock = _FlightClock([running, rebooting, frozen])
    running.boot_s, rebooting.boot_s = 101.5, 52.0
    assert clock.elapsed(running) == 1.5 and clock.elapsed(rebooting) == 2.0
    rebooting.boot_s = 0.5                        # rebooted: the jump back adds nothing, its clock counts on
    assert clock.elapsed(rebooting) == 2.0
    rebooting.boot_s = 1.5
    assert clock.elapsed(rebooting) == 3.0
    rebooting.boot_s = 41.5                       # a jump ahead counts one link timeout (3 s) at most
    assert clock.elapsed(rebooting) == 6.0
    assert clock.elapsed(frozen) == pytest.approx(clock.wall(), abs=0.1)   # time_boot_ms stuck at 0: wall time
    assert "own clock" in clock.says([running]) and "did not advance" in clock.says([running, frozen])
