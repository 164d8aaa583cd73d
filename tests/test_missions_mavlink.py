"""The ``mavlink`` fidelity: the hand-off to simulated vehicles (positions from telemetry, .tlogs), and a
real-vehicle template whose dry run checks every plan without flying."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from viper_sim.missions.mission import Mission

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
pytest.importorskip("viper_sim.mavlink.handoff")
# the real-vehicle template on a small generated map with a quick planner (the dry run is what is tested)
SMALL = {"map.tiles": 8, "map.sensor_range_m": 8.0, "planner": "greedy", "outputs.plots": False,
         "outputs.gif_2d": False}


def free_port_base(n: int) -> int:
    from tests.mavlink_peers import free_udp_ports

    return free_udp_ports(n)


def test_hil_mission_flies_simulated_vehicles_over_mavlink(tmp_path):
    m = Mission.from_file(MISSIONS / "hil_sim_vehicles.yaml",
                          {"limits.max_steps": 2, "vehicles.port_base": free_port_base(3), "outputs.gif_2d": False})
    s = m.run(out=tmp_path, progress=False).summary
    assert s["fidelity"] == "mavlink" and s["steps"] == 2 and s["end"] == "steps"
    assert s["timing_s"]["mavlink"] > 0 and s["trajectory_length_m"] > 0
    # telemetry against the simulator's truth: within the acceptance radius (arena metres)
    assert s["drift"]["final_error_m_max"] < 0.05
    tlogs = s["files"]["tlogs"]
    assert len(tlogs) == 3 and all((tmp_path / t).stat().st_size > 0 for t in tlogs)


def test_real_vehicle_template_dry_run_checks_plans_and_flies_nothing(tmp_path):
    m = Mission.from_file(MISSIONS / "real_vehicles_template.yaml", dict(SMALL, **{"limits.max_steps": 2}))
    assert m.spec.vehicles.kind == "real" and m.spec.vehicles.dry_run
    s = m.run(out=tmp_path, progress=False).summary
    assert s["steps"] == 2 and s["end"] == "steps" and s["timing_s"]["mavlink"] >= 0
    assert json.loads((tmp_path / "summary.json").read_text())["files"].get("tlogs") is None


def test_a_plan_breaking_the_safety_limits_is_refused_before_anything_flies(tmp_path):
    m = Mission.from_file(MISSIONS / "real_vehicles_template.yaml",
                          dict(SMALL, **{"limits.max_steps": 3, "vehicles.safety_margin_m": 0.3}))
    # 0.3 m of clearance in a 1.6 m arena (0.04 x 40 m): no segment of the plan keeps it
    s = m.run(out=tmp_path, progress=False).summary
    assert s["end"] == "refused" and s["steps"] == 1
    assert "refused" in s["end_detail"] and "agent" in s["end_detail"]
