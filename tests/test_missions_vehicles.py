"""Missions with vehicles the toolkit did not start (``vehicles.kind: real``, here simulated vehicles started
by the test): the frame measured at connection, and every way a flight can end said in the report and the
exit status."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mavlink_peers import free_udp_ports

from viper_sim.cli import main
from viper_sim.mavlink.vehicle import start_fleet
from viper_sim.missions.mission import Mission
from viper_sim.missions.report import EXIT_STATUS, format_summary

ROOT = Path(__file__).resolve().parents[1]
SCALE = 0.25


def mission_dict(base: int, n: int = 2, **vehicles) -> dict:
    return {
        "name": "vehicles", "seed": 0, "map": {"seed": 2, "tiles": 8, "sensor_range_m": 8.0},
        "team": {"size": n, "airframe": "crazyflie2"}, "planner": "greedy",
        "flight": {"fidelity": "mavlink", "arena_scale": SCALE, "altitude_m": 0.5, "acceptance_radius_m": 0.05,
                   "step_timeout_s": 30},
        "vehicles": {"kind": "real", "endpoints": [f"udpin:127.0.0.1:{base + i}" for i in range(n)],
                     "port_base": base, "mode": "offboard", "safety_margin_m": 0.0, "alt_min_m": 0.2,
                     "alt_max_m": 1.5, **vehicles},
        "limits": {"max_steps": 3},
        "outputs": {"plots": False, "gif_2d": False, "video_3d": False},
    }


def write(tmp_path: Path, name: str, data: dict) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def run_cli(path: Path, out: Path, capsys) -> tuple[int, dict, str]:
    code = main(["run", str(path), "--out", str(out), "--quiet"])
    text = capsys.readouterr()
    return code, json.loads((out / "summary.json").read_text()), text.out + text.err


def off_the_starts(occ, starts_map: np.ndarray, arena_m: float) -> np.ndarray:
    """Each start moved arena_m (arena metres) in the first direction that stays well inside free space."""
    out = []
    for xy in starts_map:
        for angle in np.linspace(0, 2 * np.pi, 16, endpoint=False):
            p = xy + arena_m / SCALE * np.array([np.cos(angle), np.sin(angle)])
            ring = p + 0.5 * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
            if occ.is_free_world(p) and all(occ.is_free_world(q) for q in ring):
                out.append(p)
                break
    return np.array(out)


def test_vehicles_standing_off_the_starts_refused_by_starts_flown_by_vehicles_and_rehearsed_aligned(tmp_path, capsys):
    base = free_udp_ports(2)
    data = mission_dict(base, align="starts", align_tolerance_m=0.3)
    path = write(tmp_path, "off", data)
    mission = Mission.from_file(path)
    occ, starts = mission.validate().occ, mission.start_xy()
    standing = off_the_starts(occ, starts, 0.4)          # 0.4 m (arena) from each start
    with start_fleet(2, occupancy_map=occ, arena_scale=SCALE, starts_enu=np.c_[standing * SCALE, np.zeros(2)],
                     port_base=base, speed="max"):
        # align: starts refuses, in one sentence naming the vehicle and the distance; the report is written
        code, s, text = run_cli(path, tmp_path / "starts", capsys)
        assert code == EXIT_STATUS["refused"] == 3 and s["end"] == "refused" and s["steps"] == 0
        detail = s["end_detail"]
        assert detail.startswith("at connection: align starts: vehicle ") and "stands 0.40 m from its start" in detail
        assert "\n" not in detail and "FAILURE (refused)" in text
        # align: vehicles: the team starts where the vehicles stand (snapped to viewpoints) and flies
        path_v = write(tmp_path, "vehicles", dict(data, vehicles=dict(data["vehicles"], align="vehicles")))
        code, s, _ = run_cli(path_v, tmp_path / "vehicles", capsys)
        assert code == 0 and s["end"] == "steps" and s["steps"] == 3, s["end_detail"]
        frame = s["vehicles_frame"]
        assert frame["method"] == "vehicles" and frame["autopilots"] == ["PX4", "PX4"]
        assert np.array(frame["measured_map_xy"]) == pytest.approx(standing, abs=0.05)   # measured, map metres
        # the recorded transform puts every flown position in free space
        with open(tmp_path / "vehicles" / "trajectories.csv") as f:
            rows = list(csv.DictReader(f))
        flown = np.array([[float(r["believed_x"]), float(r["believed_y"])] for r in rows])
        assert len(flown) == 2 * (s["steps"] + 1) and occ.is_free_world(flown).all()
        assert s["drift"]["measured"] is False and "not measured" in format_summary(s)
    # `viper-sim vehicle --mission` stands its drones on the mission's starts: align starts then flies
    rehearsal = mission_dict(free_udp_ports(2), align="starts", align_tolerance_m=0.05, alt_max_m=1.0)
    rehearsal["flight"]["wall_height_m"] = 0.1   # floor markers: the vehicles' geofence is the mission's 1 m, not 0.3
    path_s = write(tmp_path, "rehearsal", rehearsal)
    proc = subprocess.Popen([sys.executable, "-m", "viper_sim.cli", "vehicle", "--mission", str(path_s),
                             "--speed", "4", "--duration", "300", "--every", "60"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        said = []   # its drones are up once it has said where each stands (a loaded computer starts it slowly)
        while sum("stands at arena" in line for line in said) < 2 and (line := proc.stdout.readline()):
            said.append(line)
        code, s, _ = run_cli(path_s, tmp_path / "rehearsal", capsys)
    finally:
        proc.kill()
        first = "".join(said) + proc.communicate(timeout=10)[0]
    assert "standing on rehearsal.yaml's starts" in first
    assert code == 0 and s["end"] == "steps" and s["steps"] == 3, s["end_detail"]
    assert s["vehicles_frame"]["method"] == "starts" and s["vehicles_frame"]["max_offset_m"] < 0.05


def test_validate_refuses_drones_that_do_not_fit_at_their_starts_naming_the_drone_and_the_wall(tmp_path, capsys):
    small = {"name": "tight", "map": {"seed": 2, "tiles": 8}, "team": {"size": 3, "airframe": "x500"},
             "planner": "greedy",
             "flight": {"fidelity": "mujoco", "arena_scale": 0.02, "altitude_m": 0.5, "wall_height_m": 1.0}}
    path = write(tmp_path, "tight", small)    # a 40 m map in a 0.8 m arena, solid walls: x500s cannot stand in it
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("viper-sim: error: tight.yaml: agent 0's start at map (") and err.count("\n") == 1
    assert "from the wall at cell row " in err and "a x500 needs 0.373 m (its rotor tips) at arena scale 0.02" in err
    small["flight"]["arena_scale"] = 5.0   # its first leg grazes a corner 0.09 m (map) away: 0.45 m here
    path = write(tmp_path, "roomy", small)
    assert main(["validate", str(path)]) == 0
    assert "each x500 fits at its start and along its first leg (0.373 m from every wall)" in capsys.readouterr().out
    small["flight"]["wall_height_m"] = 0.1    # floor markers the drones fly over: nothing to touch
    small["flight"]["arena_scale"] = 0.02
    assert main(["validate", str(write(tmp_path, "markers", small))]) == 0


def test_vehicle_starts_option_stands_the_drones_there_and_a_wrong_shape_is_one_sentence(capsys):
    from viper_sim.maps import generate_dungeon

    base = free_udp_ports(2)
    free = generate_dungeon(2).cell_to_world(np.argwhere(generate_dungeon(2).free)[[0, -1]])   # two free cells
    text = ";".join(f"{x:g},{y:g}" for x, y in free)
    assert main(["vehicle", "--seed", "2", "--starts", text, "--arena-scale", "0.5",
                 "--port-base", str(base), "--speed", "4", "--duration", "0.3", "--every", "1"]) == 0
    out = capsys.readouterr().out
    assert "2 x crazyflie2 (kinematic, speed 4.0)" in out
    x, y = free[1]
    assert (f"vehicle 1 (port {base + 1}) stands at arena ({x * 0.5:.3f}, {y * 0.5:.3f}) m = map ({x:.3f}, "
            f"{y:.3f}) m") in out
    for bad in ("1,2;3", "a,b", "1,2,3"):
        assert main(["vehicle", "--starts", bad, "--count", "2", "--duration", "0.1"]) == 2
        err = capsys.readouterr().err
        assert "--starts must be 2 'x,y' pairs (map metres) separated by ';'" in err and err.count("\n") == 1


def test_a_motion_capture_frame_aligns_by_its_origin_and_the_team_flies_from_where_it_stands(tmp_path, capsys):
    base = free_udp_ports(2)
    data = mission_dict(base, align="origin", origin_xy=[0.0, 0.0], origin_heading_deg=0.0)
    path = write(tmp_path, "mocap", data)
    mission = Mission.from_file(path)
    occ, starts = mission.validate().occ, mission.start_xy()
    standing = off_the_starts(occ, starts, 0.2)
    # every vehicle reports positions in one arena frame from the arena's origin, as a motion-capture system does
    with start_fleet(2, occupancy_map=occ, arena_scale=SCALE, starts_enu=np.c_[standing * SCALE, np.zeros(2)],
                     port_base=base, speed="max", local_frame="arena") as fleet:
        assert (fleet.origins_enu == 0).all()
        code, s, _ = run_cli(path, tmp_path / "out", capsys)
    assert code == 0 and s["end"] == "steps" and s["steps"] == 3, s["end_detail"]
    frame = s["vehicles_frame"]
    assert frame["method"] == "origin" and frame["origins_arena_enu_m"] == [[0.0, 0.0, 0.0]] * 2
    assert np.array(frame["measured_map_xy"]) == pytest.approx(standing, abs=1e-3)   # no geodetic rounding here
    assert frame["offsets_to_starts_m"] == pytest.approx([0.2, 0.2], abs=1e-3)


def test_a_mission_flown_by_vehicles_presenting_as_ardupilot_flies_its_three_steps_in_guided(tmp_path):
    base = free_udp_ports(2)
    path = write(tmp_path, "ardupilot", mission_dict(base))
    mission = Mission.from_file(path)
    occ, starts = mission.validate().occ, mission.start_xy()
    modes = []
    with start_fleet(2, occupancy_map=occ, arena_scale=SCALE, starts_enu=np.c_[starts * SCALE, np.zeros(2)],
                     port_base=base, speed="max", autopilot="ardupilot") as fleet:
        mission.add_callback(lambda m, info: modes.append({s["mode"] for s in fleet.status()}))
        s = mission.run(out=tmp_path / "out", progress=False).summary
        assert all(not v["armed"] for v in fleet.status())   # landed (LAND mode) and disarmed
    assert s["end"] == "steps" and s["steps"] == 3 and modes == [{"GUIDED"}] * 3
    assert s["vehicles_frame"]["autopilots"] == ["ArduPilot", "ArduPilot"] and s["landing"] == {"ok": True}
