"""Frames (map <-> arena <-> local NED), the safety rules, connection strings and link-level signing."""

from __future__ import annotations

import time

import numpy as np
import pytest
from mavlink_peers import HOST, free_udp_ports

from viper_sim.errors import ConfigError, PlanRefused
from viper_sim.maps import OccupancyMap
from viper_sim.mavlink.arena import ArenaFrame, local_ned_to_map, map_to_local_ned
from viper_sim.mavlink.link import open_link, parse_endpoint
from viper_sim.mavlink.safety import SafetyLimits, check_plan
from viper_sim.typed_config import from_dict


def room() -> OccupancyMap:
    """4 m x 4 m (10 x 10 cells of 0.4 m), walled, with a pillar at cells rows 3-6, col 5 (x 2.0-2.4, y 1.2-2.8)."""
    cells = np.zeros((10, 10), np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 1
    cells[3:7, 5] = 1
    return OccupancyMap(cells, cell_size=0.4, origin=(0.2, 0.2), name="room")


def test_arena_frame_scales_the_map_and_swaps_to_each_vehicles_ned():
    frame = ArenaFrame(0.1, [[1.0, 2.0, 0.01], [3.0, 2.0, 0.0]])
    p_map = np.array([20.0, 30.0, 0.5])
    assert frame.map_to_arena(p_map) == pytest.approx([2.0, 3.0, 0.5])          # height is not scaled
    assert map_to_local_ned(frame, 0, p_map) == pytest.approx([1.0, 1.0, -0.49])  # north, east, down
    assert map_to_local_ned(frame, 1, p_map) == pytest.approx([1.0, -1.0, -0.5])
    for i in range(2):
        assert local_ned_to_map(frame, i, map_to_local_ned(frame, i, p_map)) == pytest.approx(p_map)
    with pytest.raises(ConfigError, match="arena_scale must be a positive number"):
        ArenaFrame(0.0, [[0, 0, 0]])
    with pytest.raises(ConfigError, match=r"\(n, 3\)"):
        ArenaFrame(1.0, [[0, 0]])


def test_each_rule_refuses_with_agent_waypoint_and_rule():
    m, frame, limits = room(), ArenaFrame(1.0, np.zeros((2, 3))), SafetyLimits(margin_m=0.1, alt_min_m=0.2,
                                                                            alt_max_m=1.5)
    good = [[[1.0, 1.0, 1.0], [1.0, 3.0, 1.0]], [[3.0, 1.0, 1.0]]]
    assert len(check_plan(good, m, frame, limits)) == 2
    cases = {
        "agent 1, waypoint 0 at \\(2.20, 2.00, 1.00\\) map m: inside a wall \\(cell row 5, col 5\\)": [[2.2, 2.0, 1.0]],
        "agent 1, waypoint 0 .*: outside the arena": [[5.0, 1.0, 1.0]],
        "agent 1, waypoint 0 .*: 0.050 m from a wall, closer than the margin 0.1 m": [[0.45, 1.0, 1.0]],
        "agent 1, waypoint 0 .*: altitude 1.60 m outside \\[0.2, 1.5\\] m": [[1.0, 1.0, 1.6]],
        "agent 1, waypoint 1 .*: the straight segment from \\(1.00, 2.00\\) passes through a wall":
            [[1.0, 2.0, 1.0], [3.0, 2.0, 1.0]],
        "agent 1, waypoint 1 .*: the straight segment from \\(1.95, 1.00\\) passes 0.050 m from a wall":
            [[1.95, 1.0, 1.0], [1.95, 3.2, 1.0]],
    }
    for rule, agent1 in cases.items():
        with pytest.raises(PlanRefused, match=rule):
            check_plan([good[0], agent1], m, frame, limits)
    # the first segment starts at the current position: a start near a wall may leave it
    assert check_plan([[[1.0, 1.0, 1.0]], [[3.0, 1.0, 1.0]]], m, frame, limits,
                      starts_map_enu=[[0.45, 1.0, 0.0], [3.0, 1.0, 0.0]])
    with pytest.raises(PlanRefused, match="agent 0, waypoint 0 .* passes through a wall"):
        check_plan([[[3.0, 2.0, 1.0]], [[3.0, 1.0, 1.0]]], m, frame, limits,
                   starts_map_enu=[[1.0, 2.0, 0.0], [3.0, 1.0, 0.0]])


def test_margins_are_arena_metres_and_a_diagonal_corner_is_caught():
    m = room()
    limits = SafetyLimits(margin_m=0.1, alt_min_m=0.0, alt_max_m=2.0)
    near = [[[1.7, 2.0, 1.0]]]            # 0.3 map m from the pillar's face at x = 2.0
    assert check_plan(near, m, ArenaFrame(1.0, np.zeros((1, 3))), limits)
    with pytest.raises(PlanRefused, match="0.075 m from a wall"):   # at scale 0.25: 0.3 map m = 0.075 arena m
        check_plan(near, m, ArenaFrame(0.25, np.zeros((1, 3))), limits)
    # a segment that clips the pillar's corner (2.0, 1.2) although both ends are clear
    with pytest.raises(PlanRefused, match="passes through a wall"):
        check_plan([[[1.9, 1.4, 1.0], [2.2, 1.1, 1.0]]], m, ArenaFrame(1.0, np.zeros((1, 3))),
                   SafetyLimits(margin_m=0.0, alt_min_m=0.0, alt_max_m=2.0))


def test_bad_plans_and_limits_are_refused_in_one_sentence():
    m, frame = room(), ArenaFrame(1.0, np.zeros((2, 3)))
    with pytest.raises(PlanRefused, match="it has 1 agents, the arena frame has 2 vehicles"):
        check_plan([[[1.0, 1.0, 1.0]]], m, frame, SafetyLimits())
    with pytest.raises(PlanRefused, match="agent 1, waypoint 0 is not a finite point"):
        check_plan([[[1.0, 1.0, 1.0]], [[np.nan, 1.0, 1.0]]], m, frame, SafetyLimits())
    with pytest.raises(ConfigError, match="alt_min_m .* must not exceed"):
        SafetyLimits(margin_m=0.1, alt_min_m=2.0, alt_max_m=1.0)
    with pytest.raises(ConfigError, match=r"safety.margin_m must be in \[0, 100\], got -1.0"):
        from_dict(SafetyLimits, {"margin_m": -1.0}, "safety")


def test_connection_strings_and_signed_links():
    assert str(parse_endpoint("udpin://127.0.0.1:14540")) == "udpin:127.0.0.1:14540"
    assert str(parse_endpoint("udp::14550")) == "udpin:0.0.0.0:14550"
    assert str(parse_endpoint("/dev/ttyACM0:921600")) == "serial:/dev/ttyACM0:921600"
    assert str(parse_endpoint("tcp:192.168.1.5:5760")) == "tcp:192.168.1.5:5760"
    for bad in ("", "udpin:127.0.0.1", "carrier-pigeon:1:2", "udpout:127.0.0.1:70000", "serial:"):
        with pytest.raises(ConfigError, match="MAVLink connection"):
            parse_endpoint(bad)
    with pytest.raises(ConfigError, match="signing key must be 32 bytes"):
        open_link("udpin:127.0.0.1:9", source_system=1, signing_key=b"short")
    port = free_udp_ports(1)
    key = bytes(range(32))
    rx = open_link(f"udpin:{HOST}:{port}", source_system=1, signing_key=key)
    good = open_link(f"udpout:{HOST}:{port}", source_system=2, signing_key=key)
    plain = open_link(f"udpout:{HOST}:{port}", source_system=3)
    try:
        plain.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        plain.mav.heartbeat_send(6, 8, 0, 0, 0)                  # unsigned heartbeats are let through
        good.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        time.sleep(0.1)
        got, deadline = [], time.monotonic() + 1.0
        while len(got) < 3 and time.monotonic() < deadline:
            msg = rx.recv_msg()
            if msg is None:
                time.sleep(0.01)
            else:
                got.append((msg.get_type(), msg.get_srcSystem() if msg.get_type() != "BAD_DATA" else None))
        assert sorted(got, key=str) == sorted([("BAD_DATA", None), ("HEARTBEAT", 3), ("COMMAND_LONG", 2)], key=str)
    finally:
        for link in (rx, good, plain):
            link.close()


def test_fast_telemetry_euler_matches_the_quaternion_path():
    from viper_sim.mavlink.frames import euler_ned_frd, euler_ned_frd_of_enu_flu, quat_enu_flu_to_ned_frd

    rng = np.random.default_rng(0)
    for q in rng.normal(size=(200, 4)):
        q /= np.linalg.norm(q)
        slow = np.array(euler_ned_frd(quat_enu_flu_to_ned_frd(q)))
        fast = np.array(euler_ned_frd_of_enu_flu(q))
        assert np.abs((slow - fast + np.pi) % (2 * np.pi) - np.pi).max() < 1e-9
    # level, nose to the east (ENU yaw 0): NED heading +90 degrees
    assert euler_ned_frd_of_enu_flu([1.0, 0.0, 0.0, 0.0]) == pytest.approx((0.0, 0.0, np.pi / 2))
