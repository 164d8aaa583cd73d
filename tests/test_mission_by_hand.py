"""The mission runner by hand: the world it builds from the spec (limits, sensing range, evader speed, the
documented 1000 m default budget), the first StepInfo, the wall-time limit, ends from a context manager,
evaders in the summary, the progress line on a terminal and in a log, overrides."""

from __future__ import annotations

import io
import json
from types import SimpleNamespace

import pytest

from viper_sim.missions import report as rep
from viper_sim.missions.mission import Mission, ProgressPrinter, StepInfo

TINY = {"name": "tiny", "seed": 1, "map": {"seed": 0, "tiles": 8, "sensor_range_m": 8.0}, "team": {"size": 2},
        "planner": "greedy", "limits": {"max_steps": 4}, "outputs": {"plots": False, "gif_2d": False}}


def _m(**over):
    d = json.loads(json.dumps(TINY))
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return Mission.from_dict(d)


def test_the_world_is_built_from_the_spec():
    m = _m(limits={"max_steps": 7, "max_length_m": 250.0}, evader={"speed_m_per_step": 3.0},
           map={"known": True}, failures=[{"agent": 1, "at_step": 2}])
    cfg = m._world_config(m.validate().occ)
    assert (cfg.n_agents, cfg.max_steps, cfg.max_length, cfg.sensor_range) == (2, 7, 250.0, 8.0)
    assert cfg.evader_speed == 3.0 and cfg.known_map is True and len(cfg.failures) == 1
    assert cfg.failures[0].agent == 1 and cfg.failures[0].at_step == 2
    # no budget given: 1000 m on a map up to 100 m (this one is 40 m); no range: the world's 20 m
    d = _m(map={"sensor_range_m": None}, limits={"max_length_m": None})
    cfg = d._world_config(d.validate().occ)
    assert cfg.max_length == 1000.0 and cfg.sensor_range == 20.0 and cfg.evader_speed is None


def test_a_map_over_100_m_gets_the_documented_3000_m_budget(tmp_path):
    import numpy as np

    from viper_sim.maps.io import save_map
    from viper_sim.maps.occupancy import OccupancyMap

    free = np.zeros((20, 260), bool)
    free[1:-1, 1:-1] = True
    save_map(OccupancyMap.from_free(free, cell_size=0.4), tmp_path / "long.npy")   # 104 m x 8 m
    m = Mission.from_dict({"map": {"file": str(tmp_path / "long.npy")}, "team": {"size": 1}, "planner": "greedy"})
    assert m._world_config(m.validate().occ).max_length == 3000.0


def test_reset_gives_step_0_at_the_start_rates(tmp_path):
    m = _m()
    info = m.reset(out=tmp_path / "r")
    assert isinstance(info, StepInfo) and info.step == 0 and info.false_clear_cells == 0
    assert info.trajectory_length_m == 0.0 and info.flight_time_s == 0.0 and info.done is False
    assert info.believed_cleared_rate == pytest.approx(float(m.world.metrics["cleared_rate"]))
    assert info.believed_cleared_rate > 0
    assert info.true_cleared_rate == info.believed_cleared_rate
    assert m.truth_world is m.world   # teleporting: the believed world is the truth
    status = json.loads((tmp_path / "r" / rep.STATUS).read_text())
    assert status["state"] == "running" and status["steps"] == 0 and status["end"] is None
    infos = [m.step() for _ in range(4)]
    assert [i.step for i in infos] == [1, 2, 3, 4] and [i.done for i in infos] == [False] * 3 + [True]
    assert infos[-1].trajectory_length_m == pytest.approx(float(m.world.metrics["trajectory_length"]))
    assert m.done and m.finish().summary["end"] == "steps"


def test_the_wall_time_limit_ends_after_the_step_it_passes_in(tmp_path):
    m = _m(limits={"wall_time_s": 1e-6, "max_steps": 50})
    s = m.run(out=tmp_path / "r", progress=False).summary
    assert s["end"] == "wall_time" and s["end_detail"] == "limits.wall_time_s = 1e-06 s passed"
    assert s["steps"] == 1 and rep.exit_status(s) == 0 and s["complete"] is True


def test_a_context_manager_finishes_the_report_and_ctrl_c_is_interrupted(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with _m() as m:
            m.reset(out=tmp_path / "i")
            m.step()
            raise KeyboardInterrupt
    s = json.loads((tmp_path / "i" / rep.SUMMARY).read_text())
    assert s["end"] == "interrupted" and s["complete"] is False and s["steps"] == 1
    assert rep.exit_status(s) == 130
    with _m() as m:
        m.reset(out=tmp_path / "s")
        m.step()
    s = json.loads((tmp_path / "s" / rep.SUMMARY).read_text())
    assert (s["end"], s["end_detail"], s["complete"]) == ("stopped", "finished before the world's end", True)
    assert m.finish() is m.finish()   # finished once


def test_evaders_in_the_summary(tmp_path):
    m = _m(evader={"simulated": [{"kind": "worst_case"}, {"kind": "random_walk", "count": 2}]})
    s = m.run(out=tmp_path / "r", progress=False).summary
    assert s["evaders"] == 3 and len(s["detections"]) + len(s["undetected_evaders"]) == 3
    # a worst-case evader is seen only when nothing is left contaminated: not in a 4-step run
    assert 0 in s["undetected_evaders"] and not s["true_success"]
    assert {d["evader"] for d in s["detections"]}.isdisjoint(s["undetected_evaders"])


def test_override_makes_a_new_mission_with_the_callbacks():
    m = _m()
    m.add_callback(print)
    o = m.override("team.size", 3)
    assert o.spec.team.size == 3 and m.spec.team.size == 2 and o.callbacks == [print]
    o.callbacks.append(len)
    assert m.callbacks == [print]


def test_no_fit_check_when_teleporting_or_flying_over_the_walls():
    assert _m().check_fit() is None
    assert _m(flight={"fidelity": "mujoco", "altitude_m": 0.3, "wall_height_m": 0.1}).check_fit() is None


def _info(step, done=False):
    return StepInfo(step, 0.125, 0.1, 0, 12.34, 1.0, done=done)


def test_the_progress_line_in_a_log_every_10_steps_and_at_the_end():
    out = io.StringIO()
    p = ProgressPrinter(out, max_steps=40)
    mission = SimpleNamespace(spec=SimpleNamespace(flight=SimpleNamespace(fidelity="ideal"),
                                                   vehicles=SimpleNamespace(dry_run=True)))
    for k in range(0, 24):
        p(mission, _info(k))
    p(mission, _info(24, done=True))
    lines = out.getvalue().splitlines()
    assert [line.split("|")[0] for line in lines] == ["step   0/40 ", "step  10/40 ", "step  20/40 ",
                                                      "step  24/40 "]
    assert lines[1].startswith("step  10/40 | cleared  12.5 % believed,  10.0 % true | length   12.3 m | flight "
                               "   1.0 s | ")
    assert lines[1].endswith(" s wall")


def test_the_progress_line_on_a_terminal_is_rewritten_and_a_dry_run_says_so():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    p = ProgressPrinter(out, max_steps=5)
    mission = SimpleNamespace(spec=SimpleNamespace(flight=SimpleNamespace(fidelity="mavlink"),
                                                   vehicles=SimpleNamespace(dry_run=True)))
    p(mission, _info(1))
    p(mission, _info(2, done=True))
    text = out.getvalue()
    assert text.startswith("\rDRY RUN (nothing flies) | step   1/5 | ") and text.count("\r") == 2
    assert text.endswith("\n") and text.count("\n") == 1
