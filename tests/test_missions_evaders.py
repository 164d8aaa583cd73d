"""Simulated evaders: only in contaminated space; a worst-case one is seen only when nothing is contaminated."""

from __future__ import annotations

import json

import numpy as np

from viper_sim.missions.mission import Mission

BASE = {"map": {"seed": 0, "tiles": 8, "sensor_range_m": 8.0}, "team": {"size": 3}, "planner": "greedy",
        "limits": {"max_steps": 20}, "outputs": {"plots": False, "gif_2d": False},
        "evader": {"simulated": [{"kind": "worst_case", "count": 2}, {"kind": "random_walk", "count": 4,
                                                                       "speed_m_per_step": 6.0}]}}


def play(tmp_path, data, check):
    m = Mission.from_dict(json.loads(json.dumps(data)))
    m.reset(out=tmp_path)
    check(m, 0, [])
    while not m.done:
        info = m.step()
        check(m, info.step, info.detections)
    return m.finish().summary


def test_evaders_stay_in_contaminated_space_and_worst_case_is_seen_only_at_true_success(tmp_path):
    log = []

    def check(m, step, new):
        truth = m.truth_world
        contaminated = truth.free & ~truth.cleared
        for e in m.evaders.evaders:
            if e.detected_step is None and e.cell is not None:
                assert contaminated[e.cell], (step, e)  # never where the true world says cleared
        for d in new:
            r, c = d["cell"]
            assert truth.cleared[r, c]  # seen: its cell is cleared in the true world at that step
            if d["kind"] == "worst_case":
                assert not contaminated.any()  # nowhere left to hide: the team truly succeeded
        log.append((step, bool(contaminated.any()), len(new)))

    s = play(tmp_path, BASE, check)
    assert s["success"] and s["true_success"]
    worst = [d for d in s["detections"] if d["kind"] == "worst_case"]
    assert len(worst) == 2 and all(d["step"] == s["steps"] for d in worst)  # always detected by the end
    assert s["undetected_evaders"] == []
    walkers = [d for d in s["detections"] if d["kind"] == "random_walk"]
    assert len(walkers) == 4 and min(d["step"] for d in walkers) <= s["steps"]
    assert (tmp_path / "detections.csv").read_text().count("\n") == 1 + 6


def test_worst_case_escapes_a_failed_mission(tmp_path):
    data = dict(BASE, limits={"max_steps": 3})
    s = play(tmp_path, data, lambda m, step, new: None)
    assert not s["true_success"] and s["true_cleared_rate"] < 1.0
    assert not [d for d in s["detections"] if d["kind"] == "worst_case"]
    assert set(s["undetected_evaders"]) >= {0, 1}


def test_steering_an_evader_only_into_contaminated_space(tmp_path):
    import pytest

    from viper_sim.errors import ConfigError

    m = Mission.from_dict(json.loads(json.dumps(BASE)))
    m.reset(out=tmp_path)
    truth = m.truth_world
    cleared_rc = np.argwhere(truth.cleared)[0]
    with pytest.raises(ConfigError, match="contaminated"):
        m.steer_evader(0, truth.map.cell_to_world(cleared_rc))
    cont_rc = np.argwhere(truth.free & ~truth.cleared)[-1]
    m.steer_evader(0, truth.map.cell_to_world(cont_rc))
    assert m.evaders.evaders[0].cell == tuple(int(v) for v in cont_rc)
    m.finish()
