"""Real third-party ground software against the simulated vehicle: MAVSDK-Python flies it, MAVProxy routes it.

Skipped when mavsdk (the dev extra) or mavproxy.py (``pip install --no-deps MAVProxy pyserial``) is absent.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import time

import pytest
from mavlink_peers import HOST, free_udp_ports, wait_for

from viper_sim.mavlink.link import mavutil, open_link
from viper_sim.mavlink.vehicle import start_fleet

mavlink = mavutil.mavlink
EARTH_M_PER_DEG = 6378137.0 * math.pi / 180


def test_mavsdk_connects_arms_takes_off_flies_mission_and_offboard_lands():
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.mission.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.offboard.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    base = free_udp_ports(1)
    with start_fleet(1, port_base=base, speed=4.0) as fleet:
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            assert sdk.add_any_connection(f"udpin://{HOST}:{base}") == mavsdk.ConnectionResult.SUCCESS
            system = sdk.first_autopilot(5.0)
            assert system is not None and system.get_system_id() == 1
            telemetry, action = Telemetry(system), Action(system)
            wait_for(telemetry.health_all_ok, 10, "MAVSDK to call the vehicle healthy")
            home = telemetry.home()
            assert (home.latitude_deg, home.longitude_deg) == pytest.approx((47.397742, 8.545594), abs=1e-7)
            action.arm()
            wait_for(telemetry.armed, 3, "armed")
            action.takeoff()
            wait_for(lambda: telemetry.position().relative_altitude_m > 0.25, 10, "take-off")

            def item(north_m, east_m):
                lat = home.latitude_deg + north_m / EARTH_M_PER_DEG
                lon = home.longitude_deg + east_m / (EARTH_M_PER_DEG * math.cos(math.radians(home.latitude_deg)))
                return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=0.5, speed_m_s=1.0,
                                   is_fly_through=False, acceptance_radius_m=0.1,
                                   vehicle_action=MissionItem.VehicleAction.NONE,
                                   camera_action=MissionItem.CameraAction.NONE)

            mission = Mission(system)
            mission.upload_mission(MissionPlan([item(1.0, 0.0), item(1.0, 1.0), item(0.0, 1.0)]))
            mission.start_mission()
            wait_for(mission.is_mission_finished, 30, "every mission item reached")
            assert fleet.vehicles[0].mission_done
            assert fleet.truth_positions_enu()[0] == pytest.approx([1.0, 0.0, 0.5], abs=0.11)   # last item: 1 m east

            offboard = Offboard(system)
            offboard.set_position_ned(PositionNedYaw(0.5, 0.5, -0.6, 0.0))
            time.sleep(0.5)   # PX4 switches to offboard only once setpoints stream
            offboard.start()
            wait_for(lambda: abs(telemetry.position_velocity_ned().position.north_m - 0.5) < 0.03, 10,
                     "offboard setpoint reached")
            assert fleet.truth_positions_enu()[0] == pytest.approx([0.5, 0.5, 0.6], abs=0.05)
            offboard.stop()
            action.land()
            wait_for(lambda: not telemetry.armed(), 15, "landed and disarmed")
            assert fleet.truth_positions_enu()[0, 2] < 0.05
        finally:
            sdk.destroy()


def test_mavproxy_routes_between_vehicle_and_client(tmp_path):
    if shutil.which("mavproxy.py") is None:
        pytest.skip("mavproxy.py not installed (pip install --no-deps MAVProxy pyserial)")
    master = free_udp_ports(1)
    out = free_udp_ports(1)
    with start_fleet(1, port_base=master, speed=4.0) as fleet:
        proxy = subprocess.Popen(["mavproxy.py", f"--master=udpin:{HOST}:{master}", f"--out=udpout:{HOST}:{out}",
                                  "--daemon", "--non-interactive", "--default-modules=",
                                  f"--state-basedir={tmp_path}"], cwd=tmp_path,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        client = open_link(f"udpin:{HOST}:{out}", source_system=250, source_component=190)
        try:
            hb = client.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
            assert hb is not None and hb.get_srcSystem() == 1 and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
            ack = None
            for _ in range(20):   # the proxy learns our address from our first packet
                client.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                ack = client.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                if ack is not None:
                    break
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.target_system == 250
            assert fleet.status()[0]["armed"]
        finally:
            client.close()
            proxy.terminate()
            try:
                proxy.wait(10)
            except subprocess.TimeoutExpired:
                proxy.kill()
                proxy.wait(5)
