"""Every way a flight with MAVLink vehicles can end, each from a real run of simulated vehicles: the summary's
end, the exit status (report.EXIT_STATUS) and the report written (summary.json)."""

from __future__ import annotations

import json
import time

import numpy as np
from mavlink_peers import free_udp_ports
from test_missions_vehicles import SCALE, mission_dict, run_cli, write

from viper_sim.mavlink import px4
from viper_sim.mavlink.link import mavutil, open_link
from viper_sim.mavlink.vehicle import start_fleet
from viper_sim.missions.mission import Mission
from viper_sim.missions.report import EXIT_STATUS, exit_status, format_summary

mavlink = mavutil.mavlink


def fleet_on_the_starts(path, base, **kw):
    mission = Mission.from_file(path)
    occ, starts = mission.validate().occ, mission.start_xy()
    n = len(starts)
    return start_fleet(n, occupancy_map=occ, arena_scale=SCALE, starts_enu=np.c_[starts * SCALE, np.zeros(n)],
                       port_base=base, **kw)


def run_api(path, out, callback=None) -> dict:
    m = Mission.from_file(path)
    if callback is not None:
        m.add_callback(callback)
    s = m.run(out=out, progress=False).summary
    assert json.loads((out / "summary.json").read_text())["end"] == s["end"]   # the report is written
    return s


def test_timeout_names_the_step_the_vehicle_and_its_distance(tmp_path, capsys):
    base = free_udp_ports(2)
    data = mission_dict(base)
    data["flight"]["step_timeout_s"] = 3
    data["limits"]["max_steps"] = 1   # the last step: its timeout is not hidden behind the step limit ("steps")
    path = write(tmp_path, "timeout", data)
    # a 0.1 m/s vehicle (twice real time) needs about 5 s for the first 1 m step
    with fleet_on_the_starts(path, base, speed=2.0, params={"MPC_XY_CRUISE": 0.05, "MPC_Z_VEL_MAX_UP": 2.0}):
        code, s, text = run_cli(path, tmp_path / "out", capsys)
    assert s["end"] == "timeout" and code == EXIT_STATUS["timeout"] == 4 and s["steps"] == 1
    # 3 s of the vehicles' own clock (twice real time: about 1.5 s wall), not 3 s of the ground's
    assert s["end_detail"].startswith("step 1: hand-off: not arrived within step_timeout_s = 3 s (counted on the "
                                      "vehicle's own clock, time_boot_ms: ")
    assert " s wall): vehicle " in s["end_detail"]
    assert " m from its waypoint (map (" in s["end_detail"] and s["landing"] == {"ok": True}
    assert "FAILURE (timeout)" in text


def test_a_take_off_that_does_not_reach_the_altitude_in_time_is_a_timeout_with_each_height(tmp_path, capsys):
    base = free_udp_ports(2)
    data = mission_dict(base)
    data["flight"]["step_timeout_s"] = 3
    path = write(tmp_path, "slow_climb", data)
    with fleet_on_the_starts(path, base, speed="max", params={"MPC_Z_VEL_MAX_UP": 0.05}):   # 0.15 m in 3 s
        code, s, _ = run_cli(path, tmp_path / "out", capsys)
    assert s["end"] == "timeout" and code == EXIT_STATUS["timeout"] and s["steps"] == 0
    assert s["end_detail"].startswith("at take-off: hand-off: the take-off did not reach 0.5 m within "
                                      "step_timeout_s = 3 s (counted on the vehicle's own clock")
    assert s["end_detail"].count(" m up") == 2 and s["landing"] == {"ok": True}


def test_a_vehicle_reporting_a_crash_ends_the_mission_with_crash(tmp_path):
    base = free_udp_ports(2)
    path = write(tmp_path, "crash", mission_dict(base))
    with fleet_on_the_starts(path, base, speed="max") as fleet:
        def crash_after_step_1(mission, info):
            if info.step == 1:
                fleet.model.crashed[1] = True   # as the simulator marks a drone that touched a wall
        s = run_api(path, tmp_path / "out", crash_after_step_1)
    assert s["end"] == "crash" and exit_status(s) == EXIT_STATUS["crash"] == 5 and s["steps"] == 2
    assert s["end_detail"].startswith("step 2: hand-off: vehicle 1 (udpin:127.0.0.1:")
    assert "reports MAV_STATE_CRITICAL in flight" in s["end_detail"]


def test_a_silent_vehicle_is_link_lost_and_its_landing_said_to_have_failed(tmp_path):
    base = free_udp_ports(2)
    path = write(tmp_path, "lost", mission_dict(base))
    with fleet_on_the_starts(path, base, speed="max") as fleet:
        s = run_api(path, tmp_path / "out", lambda mission, info: fleet.stop() if info.step == 1 else None)
    assert s["end"] == "link_lost" and exit_status(s) == EXIT_STATUS["link_lost"] == 6 and s["steps"] == 2
    assert "has been silent for" in s["end_detail"] and "then the landing failed" in s["end_detail"]
    assert s["landing"]["ok"] is False and len(s["landing"]["disarm_commands"]) == 2
    assert "LANDING FAILED" in format_summary(s)


def pilot_takes_over(gcs_port: int, sysid: int) -> int:
    """A second ground station (a pilot's QGroundControl) switches one vehicle to position mode; the COMMAND_ACK."""
    link = open_link(f"udpin:127.0.0.1:{gcs_port}", source_system=250, source_component=190)
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:   # udpin answers whoever spoke last: hear this vehicle, then speak
            m = link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == sysid:
                break
        link.mav.command_long_send(sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_POSCTL, 0, 0, 0, 0, 0)
        while time.monotonic() < deadline:
            m = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == sysid and m.command == mavlink.MAV_CMD_DO_SET_MODE:
                return m.result
        raise AssertionError("no COMMAND_ACK for the pilot's mode switch")
    finally:
        link.close()


def test_a_vehicle_leaving_offboard_is_link_lost_at_once_with_its_new_mode_not_a_timeout(tmp_path):
    base = free_udp_ports(3)
    gcs = base + 2   # the pilot's ground station
    data = mission_dict(base)
    data["flight"]["step_timeout_s"] = 600   # a timeout would take ten minutes: the end comes from the mode
    path = write(tmp_path, "pilot", data)
    acks = []
    with fleet_on_the_starts(path, base, speed="max", gcs_port=gcs) as fleet:
        s = run_api(path, tmp_path / "out",
                    lambda mission, info: acks.append(pilot_takes_over(gcs, 2)) if info.step == 1 else None)
        assert fleet.status()[1]["mode"] != "OFFBOARD"   # the hand-off did not take it back
    assert acks == [mavlink.MAV_RESULT_ACCEPTED]
    assert s["end"] == "link_lost" and exit_status(s) == EXIT_STATUS["link_lost"] and s["steps"] == 2
    assert s["end_detail"].startswith(f"step 2: hand-off: vehicle 1 (udpin:127.0.0.1:{base + 1}) left OFFBOARD "
                                      f"for HOLD")
    assert "its failsafe or a pilot took over" in s["end_detail"] and s["landing"] == {"ok": True}


def test_a_take_off_refused_by_the_wall_margin_writes_the_report_with_the_reason(tmp_path, capsys):
    base = free_udp_ports(2)
    data = mission_dict(base, safety_margin_m=0.6)   # 0.6 m from every wall: no node of this 10 m arena has it
    path = write(tmp_path, "refused", data)
    with fleet_on_the_starts(path, base, speed="max") as fleet:
        code, s, text = run_cli(path, tmp_path / "out", capsys)
        assert not any(v["armed"] for v in fleet.status())
    assert s["end"] == "refused" and code == EXIT_STATUS["refused"] == 3 and s["steps"] == 0
    assert s["end_detail"].startswith("take-off refused: plan refused: agent 0, waypoint 0 at (")
    assert "closer than the margin 0.6 m" in s["end_detail"] and "Traceback" not in text


def test_a_vehicle_still_armed_after_the_landing_timeout_is_land_failed_with_the_disarm_command(tmp_path, capsys):
    base = free_udp_ports(2)
    data = mission_dict(base, land_timeout_s=6)   # of the vehicles' own clock: vehicle 1 lands in about 2 s
    data["limits"]["max_steps"] = 1
    path = write(tmp_path, "land", data)
    with fleet_on_the_starts(path, base, speed="max") as fleet:
        fleet.vehicles[0].start_landing = lambda: None    # its landing never starts (a stuck mode switch)
        code, s, text = run_cli(path, tmp_path / "out", capsys)
    assert s["end"] == "land_failed" and code == EXIT_STATUS["land_failed"] == 7 and s["steps"] == 1
    assert s["end_detail"].startswith(f"hand-off: vehicle 0 (udpin:127.0.0.1:{base}) still armed 6 s after")
    command = f'mavproxy.py --master udpin:127.0.0.1:{base} --target-system 1 --cmd "disarm force"'
    assert s["landing"]["disarm_commands"] == [command]
    assert f"disarm it with: {command}" in text


def test_a_dry_run_says_so_in_the_summary_the_progress_line_and_the_reports_first_line(tmp_path, capsys):
    from viper_sim.cli import main

    data = mission_dict(free_udp_ports(2), dry_run=True)
    path = write(tmp_path, "dry", data)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    text = capsys.readouterr()
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["dry_run"] is True and s["steps"] == 3 and s["vehicles_frame"]["method"].startswith("assumed")
    assert text.out.splitlines()[0].startswith("DRY RUN: nothing flew")
    assert "DRY RUN (nothing flies) | step   3/3" in text.err
    assert s["drift"]["measured"] is False


def test_mujoco_vehicles_refused_at_spawn_name_the_wall_and_their_drift_is_not_measured(tmp_path, capsys):
    base = free_udp_ports(2)
    data = mission_dict(base)
    data["vehicles"] = dict(data["vehicles"], kind="simulated", model="mujoco", endpoints=[])
    path = write(tmp_path, "spawn", data)   # arena scale 0.25: a start 0.05 m from a wall, inside a Crazyflie's reach
    code, s, text = run_cli(path, tmp_path / "out", capsys)
    assert s["end"] == "refused" and code == EXIT_STATUS["refused"] and s["steps"] == 0
    assert s["end_detail"].startswith("the vehicles were refused at start: vehicle 0's start at map (")
    assert "from the wall at cell row " in s["end_detail"] and "needs 0.068 m (its rotor tips)" in s["end_detail"]
    assert s["drift"] == {"measured": False, "why": "the simulated vehicles never flew", "distance_flown_m": 0.0}
    assert "drift: not measured (the simulated vehicles never flew)" in text and "0.000 m" not in text
