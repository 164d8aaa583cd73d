"""The simulated vehicle's protocol, spoken to with plain pymavlink: messages, commands, mission,
parameters, offboard and its failsafe, geofence, TIMESYNC, signing, garbage on the line, .tlog."""

from __future__ import annotations

import math
import random
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from mavlink_peers import HOST, free_udp_ports, fuzz_packets, wait_for

from viper_sim.errors import ConfigError
from viper_sim.mavlink import px4
from viper_sim.mavlink.link import mavutil, open_link
from viper_sim.mavlink.vehicle import CAPABILITIES, SENSORS, start_fleet

mavlink = mavutil.mavlink
KEY = bytes(range(1, 33))


class Client:
    """A ground station on udpin at the vehicle's client port."""

    def __init__(self, port: int, *, signing_key=None, source_system: int = 254) -> None:
        self.link = open_link(f"udpin:{HOST}:{port}", source_system=source_system, source_component=190,
                              signing_key=signing_key)
        self.heartbeat = self.recv("HEARTBEAT", 5.0)
        self.sysid = self.heartbeat.get_srcSystem()

    def recv(self, kind, timeout_s: float = 2.0, cond=lambda m: True):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.link.recv_match(type=kind, blocking=True, timeout=0.05)
            if m is not None and cond(m):
                return m
        raise AssertionError(f"no {kind} within {timeout_s} s")

    def command(self, cmd: int, *params, timeout_s: float = 2.0, attempts: int = 3, stream_ned=None) -> int:
        """COMMAND_LONG as a ground station sends it: resent (confirmation 1, 2, ...) when no ACK came in time,
        as the MAVLink command protocol expects over a lossy link (a loaded machine's full socket buffer drops
        datagrams on loopback too). stream_ned: keep streaming this position setpoint while waiting, as an
        offboard ground station does (its stream never pauses for a command)."""
        p = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(attempts):
            self.link.mav.command_long_send(self.sysid, 1, cmd, confirmation, *p)
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                if stream_ned is not None:
                    _send_setpoint(self, stream_ned)
                m = self.link.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.02)
                if m is not None and m.command == cmd:
                    return m.result
        raise AssertionError(f"no COMMAND_ACK for command {cmd} after {attempts} attempt(s) of {timeout_s} s")

    def mode(self) -> int:
        return self.recv("HEARTBEAT", 3.0).custom_mode

    def close(self) -> None:
        self.link.close()


@pytest.fixture
def vehicle():
    base = free_udp_ports(2)
    with start_fleet(2, port_base=base, speed=4.0) as fleet:
        client = Client(base)
        yield fleet, client
        client.close()
    assert not fleet.running


def test_heartbeat_ids_status_bits_version_home(vehicle):
    fleet, c = vehicle
    hb = c.heartbeat
    assert (c.sysid, hb.get_srcComponent(), hb.autopilot, hb.type) == (1, 1, mavlink.MAV_AUTOPILOT_PX4,
                                                                       mavlink.MAV_TYPE_QUADROTOR)
    assert hb.custom_mode == px4.HOLD == 50593792 and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    status = c.recv("SYS_STATUS")
    for bit in (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, mavlink.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW,
                mavlink.MAV_SYS_STATUS_PREARM_CHECK):
        assert status.onboard_control_sensors_present & status.onboard_control_sensors_health & bit
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    version = c.recv("AUTOPILOT_VERSION")
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert version.capabilities & cap
    assert version.capabilities == CAPABILITIES and status.onboard_control_sensors_health == SENSORS
    home = c.recv("HOME_POSITION", 5.0)
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)
    # vehicle 1 stands 1 m east of vehicle 0: its own home is 1 m east in longitude
    c2 = Client(fleet.port_base + 1, source_system=253)
    home2 = c2.recv("HOME_POSITION", 5.0)
    east = (home2.longitude - home.longitude) * 1e-7 * math.pi / 180 * 6388838.0 * math.cos(math.radians(47.397742))
    assert c2.sysid == 2 and east == pytest.approx(1.0, abs=0.02)
    c2.close()
    assert c.recv("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert c.recv("BATTERY_STATUS").battery_remaining == 100
    assert c.recv("MISSION_CURRENT").mission_state == mavlink.MISSION_STATE_NO_MISSION


def test_arm_takeoff_reposition_land_and_message_interval(vehicle):
    fleet, c = vehicle
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED   # not armed yet
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 0.6) == 0
    wait_for(lambda: abs(fleet.truth_positions_enu()[0, 2] - 0.6) < 0.02, 10, "take-off to 0.6 m")
    assert c.recv("EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_DENIED   # in the air
    # reposition (COMMAND_INT, local NED): 0.5 m north, 0.3 m east
    c.link.mav.command_int_send(1, 1, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0,
                                math.nan, 5000, 3000, -0.6)
    assert c.recv("COMMAND_ACK", 2.0, lambda m: m.command == mavlink.MAV_CMD_DO_REPOSITION).result == 0
    wait_for(lambda: np.allclose(fleet.truth_positions_enu()[0], [0.3, 0.5, 0.6], atol=0.02), 10, "reposition")
    pos = c.recv("LOCAL_POSITION_NED", 2.0, lambda m: abs(m.x - 0.5) < 0.02)
    assert (pos.y, pos.z) == pytest.approx((0.3, -0.6), abs=0.02)
    gpos = c.recv("GLOBAL_POSITION_INT")
    assert gpos.relative_alt == pytest.approx(600, abs=20) and gpos.alt == pytest.approx(488600, abs=20)
    # 50 Hz attitude on request: count them over a second of simulation time
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000) == 0
    first = c.recv("ATTITUDE")
    stamps = [first.time_boot_ms]
    while stamps[-1] - stamps[0] < 1000:
        stamps.append(c.recv("ATTITUDE").time_boot_ms)
    assert 48 <= len(stamps) - 1 <= 52
    assert c.command(mavlink.MAV_CMD_NAV_LAND) == 0
    wait_for(lambda: not fleet.status()[0]["armed"], 10, "landing and disarming")
    wait_for(lambda: fleet.truth_positions_enu()[0, 2] < 0.01, 2, "resting on the floor")
    assert c.command(0xFFFF - 1) == mavlink.MAV_RESULT_UNSUPPORTED


def _upload(c: Client, items, timeout_s: float = 3.0):
    """Upload (frame, command, x, y, z) items; returns the MISSION_ACK type."""
    c.link.mav.mission_count_send(1, 1, len(items), 0)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = c.link.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=0.1)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m.type
        frame, cmd, x, y, z = items[m.seq]
        c.link.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, 0, 0.1, 0, math.nan, x, y, z, 0)
    raise AssertionError("mission upload did not finish")


def test_mission_upload_download_fly_reached_and_geofence(vehicle):
    fleet, c = vehicle
    ned = mavlink.MAV_FRAME_LOCAL_NED
    items = [(ned, mavlink.MAV_CMD_NAV_WAYPOINT, 10000, 0, -0.5),
             (ned, mavlink.MAV_CMD_NAV_WAYPOINT, 10000, 10000, -0.5),
             (ned, mavlink.MAV_CMD_NAV_LAND, 10000, 10000, 0.0)]
    assert _upload(c, items) == mavlink.MAV_MISSION_ACCEPTED
    # download what was stored
    c.link.mav.mission_request_list_send(1, 1, 0)
    assert c.recv("MISSION_COUNT").count == 3
    c.link.mav.mission_request_int_send(1, 1, 1, 0)
    item = c.recv("MISSION_ITEM_INT")
    assert (item.seq, item.x, item.y, item.z) == (1, 10000, 10000, pytest.approx(-0.5))
    c.link.mav.mission_ack_send(1, 1, 0, 0)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_AUTO, px4.SUB_MISSION) == 0
    assert c.mode() == px4.MISSION == 67371008
    reached = [c.recv("MISSION_ITEM_REACHED", 15.0).seq for _ in range(3)]
    assert reached == [0, 1, 2]
    wait_for(lambda: not fleet.status()[0]["armed"], 10, "landing at the mission's end")
    assert fleet.truth_positions_enu()[0] == pytest.approx([1.0, 1.0, 0.0], abs=0.11)
    # clear, then a fence: an item 2 m north of a fence at 1.5 m is refused with the result naming x
    c.link.mav.mission_clear_all_send(1, 1, 0)
    assert c.recv("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    c.link.mav.param_set_send(1, 1, b"GF_N_MAX", 1.5, mavlink.MAV_PARAM_TYPE_REAL32)
    assert c.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "GF_N_MAX").param_value == 1.5
    assert _upload(c, [(ned, mavlink.MAV_CMD_NAV_WAYPOINT, 20000, 0, -0.5)]) == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert _upload(c, [(ned, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, -150.0)]) == mavlink.MAV_MISSION_INVALID_PARAM7
    c.link.mav.mission_request_list_send(1, 1, 0)
    assert c.recv("MISSION_COUNT").count == 0     # the refused uploads left nothing behind


def test_params_list_read_set_and_refuse_out_of_range(vehicle):
    _, c = vehicle
    c.link.mav.param_request_list_send(1, 1)
    got = {}
    while len(got) < len(px4.PARAMS):
        m = c.recv("PARAM_VALUE")
        got[m.param_id] = (m.param_index, m.param_count)
    assert set(got) == set(px4.PARAMS) and {v[1] for v in got.values()} == {len(px4.PARAMS)}
    c.link.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 0.8, mavlink.MAV_PARAM_TYPE_REAL32)
    assert c.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == pytest.approx(0.8)
    c.link.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", -3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert c.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T").param_value == 1.0   # kept
    c.link.mav.param_request_read_send(1, 1, b"GF_ENABLE", -1)
    m = c.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "GF_ENABLE")
    assert m.param_type == px4.INT32 and px4.decode_param(m.param_value, px4.INT32) == 1   # bytewise integer
    c.link.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.LAND)   # the old SET_MODE message
    assert c.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == px4.LAND).custom_mode == 100925440
    c.link.mav.timesync_send(0, 123456789)
    ts = c.recv("TIMESYNC", 2.0, lambda m: m.ts1 == 123456789)
    assert ts.tc1 > 0


def _send_setpoint(c: Client, ned) -> None:
    c.link.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, *ned,
                                                  0, 0, 0, 0, 0, 0, 0, 0)


def _stream(c: Client, ned, seconds: float, hz: float = 50.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        _send_setpoint(c, ned)
        time.sleep(1 / hz)


def offboard_with_stream(c: Client, ned, attempts: int = 5) -> int:
    """Stream setpoints, then ask for OFFBOARD while streaming; asked again after a refusal, as a ground
    station does: at speed=4 the vehicle's 0.5 s stream gap is 0.125 s of wall time, which one
    scheduling stall of a loaded machine can open."""
    for _ in range(attempts):
        _stream(c, ned, 0.3)
        result = c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_OFFBOARD, stream_ned=ned)
        if result != mavlink.MAV_RESULT_DENIED:
            return result
    return result


def test_offboard_needs_a_stream_flies_it_and_falls_back_to_hold_when_it_stops(vehicle):
    fleet, c = vehicle
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_OFFBOARD) == mavlink.MAV_RESULT_DENIED   # no stream
    assert offboard_with_stream(c, (0.4, 0.2, -0.5)) == mavlink.MAV_RESULT_ACCEPTED
    _stream(c, (0.4, 0.2, -0.5), 1.5)
    assert fleet.truth_positions_enu()[0] == pytest.approx([0.2, 0.4, 0.5], abs=0.03)
    assert c.mode() == px4.OFFBOARD == 393216
    # the client goes silent: after COM_OF_LOSS_T (1 s) on the slower clock, here the wall's (4 x real time),
    # the vehicle holds
    v = fleet.vehicles[0]
    wait_for(lambda: fleet.status()[0]["mode"] == "HOLD", 10.0, "the offboard-loss failsafe")
    assert time.monotonic() - v.setpoint_wall_times[-1] > 1.0
    t_failsafe = next(t for t, text in v.events if "failsafe" in text)
    assert t_failsafe - v.setpoint_times[-1] > 1.0
    assert fleet.truth_positions_enu()[0] == pytest.approx([0.2, 0.4, 0.5], abs=0.03)   # holding, not falling
    # back to offboard; a setpoint outside the fence is refused: the vehicle keeps the last good one
    assert offboard_with_stream(c, (0.4, 0.2, -0.5)) == mavlink.MAV_RESULT_ACCEPTED
    c.link.mav.param_set_send(1, 1, b"GF_ALT_MAX", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    c.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "GF_ALT_MAX")
    _stream(c, (0.4, 0.2, -3.0), 0.3)
    assert fleet.truth_positions_enu()[0, 2] == pytest.approx(0.5, abs=0.03)
    assert any("geofence: altitude 3.00 m" in text for text in v.statustexts)


def test_signing_refuses_unsigned_and_wrongly_signed_commands_accepts_signed():
    base = free_udp_ports(1)
    with start_fleet(1, port_base=base, speed=2.0, signing_key=KEY) as fleet:
        signed = Client(base, signing_key=KEY)
        assert signed.heartbeat.get_signed()
        # an unsigned ground station on its own socket, and one with the wrong key
        for key in (None, bytes(32)):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            mav = mavutil.mavlink.MAVLink(None, srcSystem=201, srcComponent=190)
            if key is not None:
                mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.link_id = key, True, 3
                mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            arm = mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            vehicle_addr = next(iter(signed.link.clients))
            for _ in range(5):
                sock.sendto(arm.pack(mav), vehicle_addr)
            sock.close()
        time.sleep(0.3)
        assert not fleet.status()[0]["armed"] and fleet.vehicles[0].refused_packets >= 10
        assert signed.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert fleet.status()[0]["armed"]
        signed.close()


def test_garbage_and_malformed_packets_never_stop_the_vehicle():
    base = free_udp_ports(1)
    with start_fleet(1, port_base=base, speed=4.0) as fleet:
        c = Client(base)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        vehicle_addr = next(iter(c.link.clients))
        for pkt in fuzz_packets(random.Random(7), 1500):
            sock.sendto(pkt, vehicle_addr)
        time.sleep(0.3)
        # the kernel drops much of such a burst, so which datagram the vehicle read last is luck: end, once it
        # has drained, on a header promising 255 bytes that never come (the command next must not complete it)
        sock.sendto(b"\xfd\xff\x00\x00\x00", vehicle_addr)
        sock.close()
        assert fleet.running and fleet.error is None
        v = fleet.vehicles[0]
        assert v.refused_packets > 100
        # still answering and flying
        # one attempt: a resend must not be what gets the command through a stuck parser
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=3.0, attempts=1) == 0
        assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.4) == 0
        wait_for(lambda: fleet.truth_positions_enu()[0, 2] > 0.35, 10, "take-off after the fuzzing")
        c.close()


def test_tlog_of_each_vehicle_link_reads_back_with_mavlogdump(tmp_path):
    base = free_udp_ports(1)
    with start_fleet(1, port_base=base, speed=4.0, tlog_dir=tmp_path) as fleet:
        c = Client(base)
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        c.recv("LOCAL_POSITION_NED")
        c.close()
    assert not fleet.running
    path = tmp_path / "vehicle1_client.tlog"
    log = mavutil.mavlink_connection(str(path))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "LOCAL_POSITION_NED", "SYS_STATUS"} <= kinds
    dump = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "COMMAND_ACK", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0 and "COMMAND_ACK" in dump.stdout and "command : 400" in dump.stdout


def test_bad_fleet_arguments_are_one_sentence_config_errors():
    with pytest.raises(ConfigError, match="vehicle model must be one of"):
        start_fleet(1, model="gazebo")
    with pytest.raises(ConfigError, match="speed must be"):
        start_fleet(1, speed="fast")
    with pytest.raises(ConfigError, match=r"starts_enu must be a finite \(2, 3\)"):
        start_fleet(2, starts_enu=[[0, 0, 0]])
    with pytest.raises(ConfigError, match="vehicle parameter 'NOPE' is unknown"):
        start_fleet(1, port_base=free_udp_ports(1), params={"NOPE": 1})


def test_vehicle_command_prints_a_line_per_vehicle_and_refuses_bad_options(capsys):
    from viper_sim.cli import main

    base = free_udp_ports(2)
    assert main(["vehicle", "--count", "2", "--port-base", str(base), "--speed", "4", "--duration", "0.5",
                 "--every", "0.2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"2 x crazyflie2 (kinematic, speed 4.0) on udp 127.0.0.1:{base}..{base + 1}")
    lines = [line for line in out[1:] if "sysid" in line]
    assert len(lines) >= 4 and f"sysid   2  port {base + 1}" in lines[1] and "ENU (   1.00,    0.00" in lines[1]
    assert main(["vehicle", "--signing-key", "xyz", "--duration", "0.1"]) == 2
    assert "--signing-key must be 32 bytes or 64 hexadecimal digits" in capsys.readouterr().err
    assert main(["vehicle", "--speed", "fast"]) == 2
    assert "--speed must be realtime, max or a factor" in capsys.readouterr().err


def test_ground_station_port_hears_every_vehicle_by_system_id():
    base, gcs = free_udp_ports(2), free_udp_ports(1)
    with start_fleet(2, port_base=base, gcs_port=gcs, speed=4.0) as fleet:
        station = open_link(f"udpin:{HOST}:{gcs}", source_system=255, source_component=190)
        seen = set()
        deadline = time.monotonic() + 5
        while seen != {1, 2} and time.monotonic() < deadline:
            m = station.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            if m is not None:
                seen.add(m.get_srcSystem())
        assert seen == {1, 2}
        ack = None
        for _ in range(10):      # vehicle 2's answer comes back on the ground-station link
            station.mav.command_long_send(2, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = station.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.3)
            if ack is not None:
                break
        assert ack is not None and ack.get_srcSystem() == 2 and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert [s["armed"] for s in fleet.status()] == [False, True]
        station.close()
