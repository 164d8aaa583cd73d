"""viper-sim tune step|track|sweep: figures, files, ranking, errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from viper_sim.cli import main
from viper_sim.control.tuning import parse_grid, step_metrics


def test_step_metrics_on_a_known_response():
    t = np.linspace(0, 4, 4001)
    wn, z = 4.0, 0.5                          # second-order: overshoot exp(-pi z / sqrt(1 - z^2)) = 16.3 %
    wd = wn * np.sqrt(1 - z * z)
    y = 1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / np.sqrt(1 - z * z) * np.sin(wd * t))
    m = step_metrics(t, 0.5 * y, 0.5)
    assert m["overshoot_pct"] == pytest.approx(16.3, abs=0.1)
    assert m["settling_time_s"] == pytest.approx(1.5, abs=0.2)   # ~3 / (z wn) for a 5 % band
    assert m["steady_state_error_m"] == pytest.approx(0.0, abs=1e-3)


def test_tune_step_writes_metrics_and_plot(tmp_path, capsys):
    rc = main(["tune", "step", "--airframe", "crazyflie2", "--controller", "pid", "--axis", "x", "--size", "0.5",
               "--duration", "3", "--out", str(tmp_path)])
    assert rc == 0
    m = json.loads((tmp_path / "step_crazyflie2_pid_x.json").read_text())
    assert m["overshoot_pct"] < 10 and m["settling_time_s"] < 2
    assert (tmp_path / "step_crazyflie2_pid_x.png").read_bytes()[:4] == b"\x89PNG"
    assert "overshoot" in capsys.readouterr().out


def test_tune_track_figure8(tmp_path):
    assert main(["tune", "track", "--path", "figure8", "--speed", "0.5", "--controller", "lee",
                 "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "track_crazyflie2_lee_figure8.json").read_text())
    assert 0 < m["rmse_m"] < 0.05 and m["rmse_x_m"] > 0 and m["rmse_y_m"] > 0
    assert (tmp_path / "track_crazyflie2_lee_figure8.png").exists()


def test_tune_sweep_ranks_firmware_attitude_gain_last(tmp_path, capsys):
    rc = main(["tune", "sweep", "--grid", "attitude.kp.xy=6,10", "--test", "step", "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "sweep_crazyflie2_pid_step.csv").open()))
    assert [float(r["attitude.kp.xy"]) for r in rows] == [10.0, 6.0]
    assert float(rows[1]["overshoot_pct"]) > 10 > float(rows[0]["overshoot_pct"])
    out = capsys.readouterr().out
    assert "[2/2]" in out and "rank" in out


def test_grid_from_yaml_file_and_errors(tmp_path, capsys):
    f = tmp_path / "grid.yaml"
    f.write_text("rate.kp.xy: [200, 250]\nposition.kp: 2\n")
    assert parse_grid(str(f)) == {"rate.kp.xy": [200.0, 250.0], "position.kp": [2.0]}
    assert main(["tune", "sweep", "--grid", "rate.kq=1,2", "--out", str(tmp_path)]) == 2
    assert "rate.kq" in capsys.readouterr().err
    assert main(["tune", "sweep", "--grid", "rate.kp=a,b", "--out", str(tmp_path)]) == 2
    assert main(["tune", "step", "--dt", "0.003", "--out", str(tmp_path)]) == 2
    assert "divide" in capsys.readouterr().err


def test_unsettled_step_is_reported_not_faked(tmp_path):
    # 0.8 s is too short for a 0.5 m step to settle within 1 %: the settling time is unknown
    assert main(["tune", "step", "--duration", "0.8", "--band", "1", "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "step_crazyflie2_pid_x.json").read_text())
    assert m["settling_time_s"] is None
