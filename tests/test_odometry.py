"""Closed-loop odometry flights in MuJoCo: flying on the estimate, per-drone sources, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import viper_sim  # noqa: F401  (headless GL before mujoco)
from viper_sim.cli import main
from viper_sim.control.config import make_controller
from viper_sim.control.flight import Flight
from viper_sim.control.types import Setpoint
from viper_sim.errors import ConfigError
from viper_sim.estimation.estimator_source import EstimatorSource
from viper_sim.estimation.odometry import SensorSuite
from viper_sim.estimation.odometry_flight import fly_odometry, path_waypoints
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene


def test_noise_off_flight_on_the_estimate_matches_the_truth():
    r = fly_odometry(path_waypoints("line", 1.0), noise="off", seed=0)
    s = r.summary
    assert not s["crashed"] and s["flew_on"] == "estimate" and s["reached_last_waypoint"]
    assert s["max_horizontal_error_m"] < 0.005 and s["rms_height_error_m"] < 0.005
    a = r.log.arrays()
    assert a["true_position"][-1, 0] == pytest.approx(1.0, abs=0.05)  # it flew the line
    assert a["true_position"][-1, 2] == pytest.approx(1.0, abs=0.05)


def test_full_noise_flight_drifts_but_holds_height():
    r = fly_odometry(path_waypoints("square", 2.0), noise="full", seed=3)
    s = r.summary
    assert not s["crashed"]
    assert abs(s["final_height_error_m"]) < 0.03 and s["rms_height_error_m"] < 0.03  # height at 1 m
    assert 0.0 < s["final_horizontal_error_m"] < 0.5  # it drifts, within reason
    assert s["flow_samples"] > 1000 and s["range_accepted"] > 300
    assert abs(s["flow_gate_rejected"] - s["flow_outliers_injected"]) <= 0.1 * s["flow_outliers_injected"] + 5
    for key in ("final_error_m", "rms_horizontal_error_m", "error_pct_of_distance", "distance_flown_m"):
        assert np.isfinite(s[key])


def test_rendered_flow_flight_closes_the_loop():
    r = fly_odometry(path_waypoints("line", 1.0), flow_mode="rendered", noise="white", seed=1)
    s = r.summary
    assert not s["crashed"]
    assert s["flow_invalid"] < 0.25 * s["flow_samples"]  # only take-off, below 8 cm, is invalid
    assert s["final_horizontal_error_m"] < 0.25 and abs(s["final_height_error_m"]) < 0.03


def test_low_texture_floor_makes_rendered_flow_drop_out():
    r = fly_odometry(path_waypoints("line", 0.3), flow_mode="rendered", noise="off", seed=0,
                     floor_texture="low", on_estimate=False)
    s = r.summary
    assert s["flew_on"] == "truth"
    assert s["flow_invalid"] > 0.9 * s["flow_samples"]


def test_per_drone_state_source_estimate_or_truth():
    scene = build_scene(None, 2, starts=np.array([[0.0, 0.0], [0.6, 0.0]]))
    sim = MultiDroneSim(scene)
    # both drones estimated, only drone 0 flies on its estimate; one source object for both
    est = EstimatorSource(sim, [0, 1], SensorSuite.preset("full"), seed=5, fly_on_estimate=[0])
    flight = Flight(sim, make_controller("crazyflie2", "pid", 2, dt=sim.dt), sources={0: est, 1: est})
    target = Setpoint.hold(sim.truth().position + [0.0, 0.0, 0.8])
    log = flight.run(4.0, target)
    assert not log.crashed.any()
    # drone 1 flew on the truth; drone 0 on its estimate, which differs from the truth
    np.testing.assert_allclose(log.flown_position[:, 1], log.position[:, 1])
    assert np.abs(log.flown_position[-50:, 0] - log.position[-50:, 0]).max() > 1e-4
    # stepped once per physics step although registered twice; drone 1's estimator ran too
    assert est.odometry(0).t == pytest.approx(sim.time, abs=1e-9)
    assert est.odometry(1).t == pytest.approx(sim.time, abs=1e-9)
    assert np.linalg.norm(est.odometry(1).ekf.position - sim.truth().position[1]) < 0.3
    # climbing on the estimate looks like climbing on the truth (the range sensor pins height)
    assert log.position[-1, 0, 2] > 0.6
    np.testing.assert_allclose(log.position[:, 0, 2], log.position[:, 1, 2], atol=0.02)
    # a second run continues the same odometry instead of restarting at the origin
    before = est.odometry(0).ekf.position
    flight.run(0.1, target)
    assert np.linalg.norm(est.odometry(0).ekf.position - before) < 0.05
    assert est.odometry(0).ekf.takeoff[2] == pytest.approx(scene.starts[0, 2])


def test_path_files_and_bad_paths(tmp_path):
    csv = tmp_path / "wp.csv"
    csv.write_text("# x,y\n1,0\n1,1\n")
    np.testing.assert_allclose(path_waypoints(str(csv), 0), [[0, 0], [1, 0], [1, 1]])
    js = tmp_path / "wp.json"
    js.write_text("[[0, 0], [0.5, 0.5]]")
    np.testing.assert_allclose(path_waypoints(str(js), 0), [[0, 0], [0.5, 0.5]])
    np.testing.assert_allclose(path_waypoints("square", 4.0)[2], [1.0, 1.0])
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n")
    with pytest.raises(ConfigError):
        path_waypoints(str(bad), 0)
    with pytest.raises(ConfigError):
        path_waypoints("circle", 1.0)
    with pytest.raises(ConfigError):
        path_waypoints("line", -1.0)


def test_cli_odometry_writes_summary_track_and_plot(tmp_path, capsys):
    out = tmp_path / "odo"
    rc = main(["odometry", "--path", "line", "--length", "0.5", "--seed", "2", "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "odometry_summary.json").read_text())
    assert summary["seed"] == 2 and summary["flow_mode"] == "analytic"
    assert (out / "odometry_paths.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    track = np.loadtxt(out / "odometry_track.csv", delimiter=",", skiprows=1)
    assert track.shape[1] == 10 and len(track) > 500
    printed = capsys.readouterr().out
    assert "final horizontal error" in printed and "% of distance" in printed
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries
    assert main(["odometry", "--path", "nowhere.csv", "--out", str(out)]) == 2
    assert "neither" in capsys.readouterr().err


def test_same_seed_replays_exactly_and_seeds_differ():
    a = fly_odometry(path_waypoints("line", 0.4), seed=11).log.arrays()["est_position"]
    b = fly_odometry(path_waypoints("line", 0.4), seed=11).log.arrays()["est_position"]
    c = fly_odometry(path_waypoints("line", 0.4), seed=12).log.arrays()["est_position"]
    np.testing.assert_array_equal(a, b)
    assert len(a) != len(c) or np.abs(a - c).max() > 1e-3
