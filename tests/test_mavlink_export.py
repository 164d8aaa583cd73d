"""Crazyflie export: uav_trajectories CSV pieces through the viewpoints, inside the walls' margins."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from test_mavlink_safety import room

from viper_sim.errors import PlanRefused
from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.crazyflie_export import HEADER, evaluate, export_plan, read_trajectory
from viper_sim.mavlink.safety import SafetyLimits, _Walls


def test_pieces_pass_through_the_viewpoints_stay_in_margins_and_share_step_durations(tmp_path):
    m, scale = room(), 0.5
    frame = ArenaFrame(scale, np.zeros((2, 3)))
    limits = SafetyLimits(margin_m=0.05, alt_min_m=0.1, alt_max_m=1.0)
    plan = [np.array([[1.0, 1.0, 0.4], [1.0, 3.0, 0.4], [3.2, 3.2, 0.5]]),
            np.array([[3.0, 1.0, 0.4], [3.0, 1.0, 0.4], [3.0, 3.0, 0.4]])]   # agent 1 waits a step
    starts = np.array([[1.0, 0.7, 0.0], [3.0, 0.7, 0.0]])
    paths = export_plan(plan, frame, tmp_path, starts_map_enu=starts, occupancy_map=m, limits=limits,
                        max_speed_m_s=0.5, max_accel_m_s2=1.0)
    assert [p.name for p in paths] == ["cf1.csv", "cf2.csv", "crazyflies.yaml"]
    assert (tmp_path / "cf1.csv").read_text().splitlines()[0] == HEADER
    walls = _Walls(m, 1.0)
    trajectories = [read_trajectory(tmp_path / f"cf{i + 1}.csv") for i in range(2)]
    for i, pieces in enumerate(trajectories):
        points = frame.map_to_arena(np.vstack([starts[i], plan[i]]))
        assert len(pieces) == 3
        for k, (T, c) in enumerate(pieces):
            ends = evaluate(c, [0.0, T])
            assert ends[0, :3] == pytest.approx(points[k], abs=1e-6)            # starts at the viewpoint
            assert ends[1, :3] == pytest.approx(points[k + 1], abs=1e-6)        # and ends at the next
            t = np.linspace(0, T, 200)
            p = evaluate(c, t)
            v = np.gradient(p[:, :3], t, axis=0)
            assert np.abs(v[[0, -1]]).max() < 1e-2                                  # at rest at both ends
            assert np.linalg.norm(v, axis=1).max() <= 0.5 + 1e-3                      # the speed limit
            assert np.abs(p[:, 3]).max() == 0.0                                        # yaw held
            clearance = min(walls.clearance(frame.arena_to_map(q)) for q in p[::10, :3]) * scale
            assert clearance >= limits.margin_m - 1e-9 or k == 0    # the take-off leg starts on the floor
    # both drones fly each step in the same time (the slower one's)
    assert [T for T, _ in trajectories[0]] == [T for T, _ in trajectories[1]]
    robots = yaml.safe_load((tmp_path / "crazyflies.yaml").read_text())["robots"]
    assert robots["cf2"]["initial_position"] == pytest.approx([1.5, 0.35, 0.0])
    assert robots["cf1"]["uri"].endswith("E7E7E7E701") and robots["cf1"]["enabled"] is True


def test_an_unsafe_plan_writes_nothing(tmp_path):
    m = room()
    with pytest.raises(PlanRefused, match="passes through a wall"):
        export_plan([np.array([[1.0, 2.0, 0.4], [3.0, 2.0, 0.4]])], ArenaFrame(1.0, np.zeros((1, 3))), tmp_path,
                    occupancy_map=m, limits=SafetyLimits(0.05, 0.1, 1.0))
    assert list(tmp_path.iterdir()) == []
