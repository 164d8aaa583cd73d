"""An interrupted mission leaves a readable report: Ctrl-C (SIGINT) a partial one, SIGKILL what is on disk."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from viper_sim.cli import main

MISSION = {"name": "long", "map": {"seed": 0, "tiles": 8, "sensor_range_m": 8.0}, "team": {"size": 3},
           "planner": "greedy", "limits": {"max_steps": 40},
           "flight": {"fidelity": "mujoco", "arena_scale": 0.1, "altitude_step_m": 0.15, "wall_height_m": 0.1,
                      "speed_mps": 0.3},
           "outputs": {"video_3d": False, "gif_2d": False, "plots": False}}


def start(tmp_path):
    path = tmp_path / "long.yaml"
    path.write_text(yaml.safe_dump(MISSION))
    out = tmp_path / "out"
    # SIGINT's default action in the child: a shell starts a background job with SIGINT ignored, and a child
    # inherits that (pytest run with `&` then saw the mission ignore Ctrl-C and exit 0)
    proc = subprocess.Popen([sys.executable, "-m", "viper_sim.cli", "run", str(path), "--out", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, out


def wait_for_steps(proc, out, k: int, timeout: float = 90.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            if json.loads((out / "status.json").read_text())["steps"] >= k:
                return
        except (OSError, ValueError, KeyError):
            pass
        if proc.poll() is not None:
            pytest.fail(f"the mission ended before step {k}: {proc.stderr.read()}")
        time.sleep(0.1)
    proc.kill()
    pytest.fail(f"no step {k} within {timeout} s")


def rows(out):
    with open(out / "steps.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_sigint_stops_cleanly_with_a_partial_report(tmp_path, capsys):
    proc, out = start(tmp_path)
    wait_for_steps(proc, out, 1)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=90)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "INTERRUPTED" in stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["end"] == "interrupted" and not s["complete"] and s["steps"] >= 1
    assert len(rows(out)) == s["steps"]
    assert (out / "trajectories.csv").is_file() and (out / "detections.csv").is_file()
    assert main(["report", str(out)]) == 0
    assert "INTERRUPTED" in capsys.readouterr().out


def test_after_sigkill_what_is_on_disk_is_readable(tmp_path, capsys):
    proc, out = start(tmp_path)
    wait_for_steps(proc, out, 1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert not (out / "summary.json").exists()
    got = rows(out)
    assert len(got) >= 1 and [int(r["step"]) for r in got] == list(range(1, len(got) + 1))
    assert yaml.safe_load((out / "mission.yaml").read_text())["name"] == "long"
    assert main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "INCOMPLETE" in text and f"{len(got)} decision steps" in text
