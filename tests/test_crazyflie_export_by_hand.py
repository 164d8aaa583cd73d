"""The Crazyflie export (mavlink/crazyflie_export.py) by hand: the rest-to-rest profile's peaks and the piece
durations they give (speed-limited, acceleration-limited, the floor), one piece's coefficients for a hand-made
segment, the pieces a plan becomes (take-off, steps, landing; with and without them), shared step durations, the
crazyflies.yaml fragment (radio URIs, arena-scaled initial positions), and every refusal's sentence.

Reference values: s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 has s'(1/2) = 35/16 (its peak speed) and
|s''| peaking at 84 sqrt(5) / 25 = 7.5132 where tau = 1/2 -+ sqrt(5)/10 (solving s''' = 0 by hand:
s''' = 840 tau (1 - tau)(1 - 5 tau + 5 tau^2) ... roots 1/2 +- sqrt(5)/10).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from viper_sim.errors import ConfigError
from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.crazyflie_export import (
    HEADER,
    evaluate,
    export_plan,
    piece_coefficients,
    piece_duration,
    read_trajectory,
)

PEAK_SPEED = 35 / 16
PEAK_ACCEL = 84 * math.sqrt(5) / 25


def s_of(tau):
    return 35 * tau ** 4 - 84 * tau ** 5 + 70 * tau ** 6 - 20 * tau ** 7


def test_profile_peaks_by_hand():
    tau = 0.5 - math.sqrt(5) / 10
    s2 = 420 * tau ** 2 - 1680 * tau ** 3 + 2100 * tau ** 4 - 840 * tau ** 5
    assert s2 == pytest.approx(PEAK_ACCEL)
    assert 140 * 0.5 ** 3 - 420 * 0.5 ** 4 + 420 * 0.5 ** 5 - 140 * 0.5 ** 6 == pytest.approx(PEAK_SPEED)


def test_piece_durations_speed_accel_and_floor():
    # long piece, slow top speed: speed-limited, T = 35/16 L / v
    assert piece_duration(4.0, 0.5, 10.0, 0.1) == pytest.approx(PEAK_SPEED * 4.0 / 0.5)
    # short piece, gentle acceleration: T = sqrt(7.5132 L / a)
    assert piece_duration(0.5, 10.0, 0.2, 0.1) == pytest.approx(math.sqrt(PEAK_ACCEL * 0.5 / 0.2))
    # a tiny piece: the floor
    assert piece_duration(1e-4, 1.0, 1.0, 0.5) == 0.5
    assert piece_duration(0.0, 1.0, 1.0, 0.75) == 0.75
    # where speed and acceleration limits meet: L = (v^2 / a) * PEAK_ACCEL / PEAK_SPEED^2
    L = (0.5 ** 2 / 1.0) * PEAK_ACCEL / PEAK_SPEED ** 2
    assert piece_duration(L, 0.5, 1.0, 0.1) == pytest.approx(PEAK_SPEED * L / 0.5)
    assert piece_duration(L, 0.5, 1.0, 0.1) == pytest.approx(math.sqrt(PEAK_ACCEL * L / 1.0))


def test_one_piece_coefficients_for_a_hand_made_segment():
    a, b, T = np.array([1.0, 2.0, 0.5]), np.array([3.0, 2.0, 1.5]), 2.0
    c = piece_coefficients(a, b, T)
    assert c.shape == (3, 8)
    assert c[:, 0].tolist() == [1.0, 2.0, 0.5]                      # the start
    assert c[:, 1:4].tolist() == [[0.0] * 3] * 3                    # at rest: no t, t^2, t^3 terms
    # x(t) = 1 + 2 s(t / 2): t^4 coefficient 2 * 35 / 2^4, t^7: 2 * -20 / 2^7
    assert c[0, 4] == pytest.approx(2 * 35 / 16) and c[0, 7] == pytest.approx(2 * -20 / 128)
    assert c[1, 4:].tolist() == [0.0] * 4                           # y does not move
    for t in (0.0, 0.3, 1.0, 1.7, 2.0):
        want = a + (b - a) * s_of(t / T)
        assert evaluate(c, [t])[0] == pytest.approx(want)
    assert evaluate(c, 1.0).shape == (1, 3)


def test_a_plan_becomes_takeoff_steps_landing(tmp_path):
    frame = ArenaFrame(0.5, np.zeros((1, 3)))
    plan = [np.array([[2.0, 2.0, 0.8], [4.0, 2.0, 0.8]])]
    paths = export_plan(plan, frame, tmp_path, max_speed_m_s=0.5, max_accel_m_s2=1.0, min_piece_s=0.5)
    assert [p.name for p in paths] == ["cf1.csv", "crazyflies.yaml"]
    pieces = read_trajectory(tmp_path / "cf1.csv")
    # start below the first waypoint on the ground (arena (1, 1, 0)), up to 0.8, across 1 arena m, down
    want = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.8], [1.0, 1.0, 0.8], [2.0, 1.0, 0.8], [2.0, 1.0, 0.0]])
    assert len(pieces) == 4
    for k, (T, c) in enumerate(pieces):
        assert evaluate(c, [0.0])[0, :3] == pytest.approx(want[k], abs=1e-7)
        assert evaluate(c, [T])[0, :3] == pytest.approx(want[k + 1], abs=1e-7)
        assert c[3].tolist() == [0.0] * 8                            # yaw stays 0
    durations = [T for T, _ in pieces]
    assert durations[0] == pytest.approx(max(PEAK_SPEED * 0.8 / 0.5, math.sqrt(PEAK_ACCEL * 0.8)), rel=1e-8)
    assert durations[1] == 0.5                                       # the first waypoint twice: a hold
    assert durations[2] == pytest.approx(PEAK_SPEED * 1.0 / 0.5, rel=1e-8)
    doc = yaml.safe_load((tmp_path / "crazyflies.yaml").read_text())
    assert doc["robots"]["cf1"] == {"enabled": True, "uri": "radio://0/80/2M/E7E7E7E701",
                                    "initial_position": [1.0, 1.0, 0.0], "type": "cf21"}
    text = (tmp_path / "crazyflies.yaml").read_text()
    assert f"# trajectory: cf1.csv (4 pieces, {sum(durations):.2f} s)" in text


def test_without_takeoff_and_landing_and_with_given_starts(tmp_path):
    frame = ArenaFrame(1.0, np.zeros((2, 3)))
    plan = [np.array([[1.0, 1.0, 1.0], [1.0, 2.0, 1.0]]), np.array([[3.0, 1.0, 1.0], [3.0, 1.5, 1.0]])]
    export_plan(plan, frame, tmp_path, vertical_takeoff_landing=False, radio_uri="radio://0/{:d}", robot_type="cf2x")
    a, b = read_trajectory(tmp_path / "cf1.csv"), read_trajectory(tmp_path / "cf2.csv")
    assert len(a) == len(b) == 2                                         # a hold at waypoint 0, then the step
    assert a[0][0] == b[0][0] == 0.5
    assert a[1][0] == b[1][0] == pytest.approx(PEAK_SPEED * 1.0 / 0.5)   # the slower (longer) one's duration
    assert evaluate(b[1][1], [a[1][0]])[0, :3] == pytest.approx([3.0, 1.5, 1.0])   # the shorter ends there too
    doc = yaml.safe_load((tmp_path / "crazyflies.yaml").read_text())
    assert doc["robots"]["cf2"]["uri"] == "radio://0/2" and doc["robots"]["cf2"]["type"] == "cf2x"
    assert doc["robots"]["cf2"]["initial_position"] == [3.0, 1.0, 1.0]    # no take-off: starts at waypoint 0
    # given (x, y) starts stand on the ground; unequal plans keep their own durations
    plan = [np.array([[1.0, 1.0, 1.0]]), np.array([[3.0, 1.0, 1.0], [3.0, 2.0, 1.0]])]
    export_plan(plan, frame, tmp_path, starts_map_enu=[[1.0, 0.5], [3.0, 0.5]])
    a, b = read_trajectory(tmp_path / "cf1.csv"), read_trajectory(tmp_path / "cf2.csv")
    assert len(a) == 3 and len(b) == 4
    assert evaluate(a[0][1], [0.0])[0, :3] == pytest.approx([1.0, 0.5, 0.0])
    assert b[2][0] == pytest.approx(PEAK_SPEED * 1.0 / 0.5)


def test_refusals(tmp_path):
    frame = ArenaFrame(1.0, np.zeros((1, 3)))
    plan = [np.array([[1.0, 1.0, 1.0]])]
    for name in ("max_speed_m_s", "max_accel_m_s2", "min_piece_s"):
        for bad in (0, -1.0, math.inf, True):
            with pytest.raises(ConfigError) as err:
                export_plan(plan, frame, tmp_path, **{name: bad})
            assert str(err.value) == f"crazyflie export {name} must be a positive number, got {bad!r}."
    for bad, shape in (([[1.0]], "(1, 1)"), ([[1.0, 1.0], [2.0, 2.0]], "(2, 2)"), ([[np.nan, 1.0]], "(1, 2)"),
                       ("here", "(0,)")):
        with pytest.raises(ConfigError) as err:
            export_plan(plan, frame, tmp_path, starts_map_enu=bad)
        assert str(err.value) == (f"crazyflie export starts must be 1 finite (x, y) or (x, y, z) map-ENU points, one "
                                  f"per drone, got shape {shape}.")
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("Time,x\n1,2\n")
    with pytest.raises(ConfigError, match=r"bad.csv: not a uav_trajectories CSV \(expected the header Duration,x"):
        read_trajectory(bad_csv)
    bad_csv.write_text(HEADER + "\n" + ",".join(["1"] * 32) + "\n")
    with pytest.raises(ConfigError, match="bad.csv: line 2 has 32 values, expected 33."):
        read_trajectory(bad_csv)
    bad_csv.write_text("")
    with pytest.raises(ConfigError, match="not a uav_trajectories CSV"):
        read_trajectory(bad_csv)
    assert HEADER.split(",")[:3] == ["Duration", "x^0", "x^1"] and HEADER.split(",")[-1] == "yaw^7"
    assert len(HEADER.split(",")) == 33


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def test_defaults_start_below_the_first_waypoint_and_limit_acceleration_to_one(tmp_path):
    """No starts and no limits given: the drone starts on the ground below its first waypoint (x 3, y 1 map,
    so arena (1.5, 0.5, 0)) and a 0.1 m lift is acceleration-limited at 1 m/s^2 (the default)."""
    frame = ArenaFrame(0.5, np.zeros((1, 3)))
    plan = [np.array([[3.0, 1.0, 0.1], [3.0, 2.0, 0.1]])]
    export_plan(plan, frame, tmp_path)
    (T0, c0), *_ = read_trajectory(tmp_path / "cf1.csv")
    assert evaluate(c0, [0.0])[0, :3] == pytest.approx([1.5, 0.5, 0.0], abs=1e-7)
    assert evaluate(c0, [T0])[0, :3] == pytest.approx([1.5, 0.5, 0.1], abs=1e-7)
    # (the module finds its peak acceleration on a sampled grid: 1e-7 below 84 sqrt(5) / 25)
    assert T0 == pytest.approx(max(PEAK_SPEED * 0.1 / 0.5, math.sqrt(PEAK_ACCEL * 0.1 / 1.0), 0.5), rel=1e-6)
    first_line = (tmp_path / "crazyflies.yaml").read_text().splitlines()[0]
    assert first_line == "# Crazyswarm2 crazyflies.yaml fragment written by viper-sim: one robot per agent of the plan"


def test_a_header_with_spaces_is_read_and_a_wrong_one_named(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text(HEADER.replace(",", ", ") + "\n" + ",".join(["1.0"] + ["0"] * 32) + "\n")
    ((T, c),) = read_trajectory(p)
    assert T == 1.0 and c.shape == (4, 8)
    p.write_text("Duration,x^0\n1,0\n")
    with pytest.raises(ConfigError) as e:
        read_trajectory(p)
    assert str(e.value) == f"{p}: not a uav_trajectories CSV (expected the header {HEADER[:40]}...)."
