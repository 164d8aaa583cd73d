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


# --------------------------------------------------------------------------- the sixth session (issue 27: the
# survivors of mission.py's mutation run): every column of steps.csv and trajectories.csv, the summary's keys,
# the flight bookkeeping on a stand-in mover (no MuJoCo: it says where each agent truly is and believes it is),
# the timing layers on a clock that ticks one second per reading, the fit check, refusals and the progress line

import csv  # noqa: E402
import math  # noqa: E402

import numpy as np  # noqa: E402

from viper_sim.episode.runner import Arrival, StepOutcome  # noqa: E402
from viper_sim.errors import ConfigError, OutputError  # noqa: E402
from viper_sim.missions import mission as mission_module  # noqa: E402

STEP_COLUMNS = ["step", "trajectory_length_m", "true_trajectory_length_m", "believed_cleared_rate",
                "true_cleared_rate", "false_clear_cells", "explored_rate", "recontaminated_cells", "flight_s",
                "max_position_error_m", "max_position_sigma_m", "failed_agents", "detections", "end"]
TRAJ_COLUMNS = ["t_s", "agent", "true_x", "true_y", "true_z", "believed_x", "believed_y", "believed_z"]
SCALE = 0.1


def _csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _header(path):
    with open(path, newline="") as f:
        return next(csv.reader(f))


@pytest.fixture
def ideal_success(tmp_path):
    """The tiny map cleared by 3 agents (greedy) with two worst-case evaders, every step's world figures kept
    (built for each test: mutmut runs a mutant only against the tests that reached its code, and a module-scoped
    fixture reaches it in its first test only)."""
    m = _m(team={"size": 3}, seed=0, limits={"max_steps": 20},
           evader={"simulated": [{"kind": "worst_case", "count": 2}]})
    seen = {"infos": [], "explored": [], "xy": [], "true_rate": []}

    def cb(mission, info):
        seen["infos"].append(info)
        seen["explored"].append(float(mission.world.metrics["explored_rate"]))
        seen["true_rate"].append(float(mission.truth_world.metrics["cleared_rate"]))
        seen["xy"].append(np.asarray(mission.world.agent_xy, float).copy())

    m.add_callback(cb)
    out = tmp_path / "r"
    info0 = m.reset(out=out)
    seen["xy"].insert(0, np.asarray(m.world.agent_xy, float).copy())
    while not m.done:
        m.step()
    return m, m.finish().summary, out, seen, info0


def test_an_ideal_steps_csv_has_every_column_and_no_flight_figures(ideal_success):
    m, s, out, seen, _ = ideal_success
    assert s["true_success"] and s["end"] == "success"
    assert _header(out / rep.STEPS) == STEP_COLUMNS
    rows = _csv(out / rep.STEPS)
    assert len(rows) == s["steps"] == len(seen["infos"])
    # teleporting: nothing flew, no estimate to be wrong, no sigma
    assert {(r["flight_s"], r["max_position_error_m"], r["max_position_sigma_m"]) for r in rows} == {("0.0", "0.0", "")}
    # the explored share as the world said it after each step, to 6 decimals (strictly between 0 and 1 early on)
    assert [float(r["explored_rate"]) for r in rows] == [round(x, 6) for x in seen["explored"]]
    assert 0.0 < float(rows[0]["explored_rate"]) < 1.0
    assert all(r["recontaminated_cells"].isdigit() for r in rows)
    # both worst-case evaders are seen at the step nothing is left contaminated: one cell, "0 1"
    assert [r["detections"] for r in rows] == [""] * (len(rows) - 1) + ["0 1"]
    assert [r["end"] for r in rows] == [""] * (len(rows) - 1) + ["success"]


def test_an_ideal_trajectory_is_each_agent_s_node_after_each_step_at_height_0(ideal_success):
    m, s, out, seen, _ = ideal_success
    assert _header(out / rep.TRAJECTORIES) == TRAJ_COLUMNS
    rows = _csv(out / rep.TRAJECTORIES)
    assert len(rows) == 3 * (s["steps"] + 1)
    want = [{"t_s": str(k), "agent": str(i), "true_x": str(round(xy[i, 0], 4)), "true_y": str(round(xy[i, 1], 4)),
             "true_z": "0.0", "believed_x": str(round(xy[i, 0], 4)), "believed_y": str(round(xy[i, 1], 4)),
             "believed_z": "0.0"} for k, xy in enumerate(seen["xy"]) for i in range(3)]
    assert rows == want
    assert any(float(r["true_x"]) != int(float(r["true_x"])) for r in rows)   # not all whole metres


def test_step_infos_carry_the_true_rate_and_the_runner_s_outcome(ideal_success):
    m, s, out, seen, info0 = ideal_success
    assert info0.done is False and info0.step == 0
    for k, info in enumerate(seen["infos"], start=1):
        assert info.step == k and isinstance(info.outcome, StepOutcome) and info.outcome.step == k
        assert info.true_cleared_rate == seen["true_rate"][k - 1]
    assert seen["infos"][-1].done is True and seen["infos"][-1].true_cleared_rate == 1.0


def test_the_summary_names_the_seed_the_generated_map_and_every_file_it_wrote(ideal_success):
    m, s, out, seen, _ = ideal_success
    assert s["seed"] == 0 and s["map"] == "generated seed 0 (8 x 8 tiles)"
    assert s["files"] == {"steps": "steps.csv", "trajectories": "trajectories.csv", "detections": "detections.csv",
                          "mission": "mission.yaml", "plan": "plan.csv", "status": "status.json",
                          "summary": "summary.json"}
    assert all((out / name).is_file() for name in s["files"].values())
    t = s["timing_s"]
    assert t["mavlink"] == 0.0 and t["world_2d"] > 0 and t["planning"] > 0


def test_a_map_file_s_summary_names_the_file_and_is_found_beside_the_mission(tmp_path, monkeypatch):
    from viper_sim.maps.io import save_map
    from viper_sim.maps.occupancy import OccupancyMap

    free = np.zeros((30, 30), bool)
    free[1:-1, 1:-1] = True
    (tmp_path / "mission").mkdir()
    save_map(OccupancyMap.from_free(free, cell_size=0.4), tmp_path / "mission" / "room.npy")
    p = tmp_path / "mission" / "m.yaml"
    p.write_text("name: room\nmap: {file: room.npy, sensor_range_m: 8.0}\nteam: {size: 1}\nplanner: greedy\n"
                 "limits: {max_steps: 2}\noutputs: {plots: false, gif_2d: false}\n")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")   # the map is looked up beside the mission file, not here
    m = Mission.from_file(p)
    assert m.validate().occ.shape == (30, 30)
    s = m.run(out=tmp_path / "out", progress=False).summary
    assert s["map"] == "room.npy"
    # the file's name says where an error came from, in a refusal and in an override's
    with pytest.raises(ConfigError, match=r"^m\.yaml: --set team\.size=0: "):
        m.override("team.size", 0)
    bad = tmp_path / "mission" / "bad.yaml"
    bad.write_text("map: {file: room.npy}\nteam: {size: 1, starts: [[0.1, 0.1]]}\nplanner: greedy\n")
    with pytest.raises(ConfigError, match=r"^bad\.yaml: team\.starts\[0\] = \[0\.1, 0\.1\] lies in a wall"):
        Mission.from_file(bad).validate()


def test_a_mission_needs_a_spec_and_a_folder_to_write_into(tmp_path):
    with pytest.raises(ConfigError, match=r"^Mission\(spec\): expected a MissionSpec, got dict\.$"):
        Mission(dict(TINY))
    f = tmp_path / "a_file"
    f.write_text("not a folder")
    with pytest.raises(OutputError, match="is a file; expected a folder to write into"):
        _m().reset(out=f)
    assert f.read_text() == "not a folder"


def test_fail_agent_and_steer_evader_refuse_every_index_outside_the_team(tmp_path):
    m = _m(evader={"simulated": [{"kind": "random_walk", "count": 2}]})
    m.reset(out=tmp_path / "r")
    with pytest.raises(ConfigError, match=r"^Mission\.fail_agent\(2\): expected an agent index in 0\.\.1\.$"):
        m.fail_agent(2)   # exactly the team size
    assert not m.world.failed_agents.any()
    for bad in (True, 1.5, 2, -1):
        with pytest.raises(ConfigError, match="expected an evader index in 0..1"):
            m.steer_evader(bad, (1.0, 1.0))
    m.finish()


def test_progress_off_prints_nothing_on_prints_the_line_and_a_function_gets_the_mission(tmp_path, capsys):
    m = _m(limits={"max_steps": 2})
    m.run(out=tmp_path / "a", progress=False)
    assert capsys.readouterr().err == ""
    m.run(out=tmp_path / "b", progress=True)
    err = capsys.readouterr().err
    assert err.startswith("step   0/2 | ") is False and "step   2/2 | cleared" in err   # the end line only
    got = []
    m.run(out=tmp_path / "c", progress=lambda mission, info: got.append((mission, info.step)))
    assert got == [(m, 1), (m, 2)]


def test_ctrl_c_on_a_terminal_ends_the_progress_line_and_says_why_it_stopped(tmp_path):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    def interrupt(mission, info):
        if info.step == 2:
            raise KeyboardInterrupt

    stream = Tty()
    m = _m(limits={"max_steps": 6})
    m.add_callback(interrupt)
    s = m.run(out=tmp_path / "r", progress=ProgressPrinter(stream, max_steps=6)).summary
    assert s["end"] == "interrupted" and s["steps"] == 2 and s["complete"] is False
    assert s["end_detail"] == "stopped by Ctrl-C (SIGINT); the report holds the steps finished before it"
    text = stream.getvalue()
    assert text.endswith("\n") and text.count("\r") == 1   # step 1's line, then the line ended


def test_a_stream_without_isatty_is_not_a_terminal():
    class Plain:
        def write(self, s):
            pass

    assert ProgressPrinter(Plain()).tty is False
    assert ProgressPrinter(io.StringIO()).tty is False


# --------------------------------------------------------------------------- a stand-in flight

class StandInMover:
    """A mover that flies nowhere: true = the targets + offsets[k] at move k, believed = the targets, sigma[k] the
    estimator's sigma; optional flight log, crash, landing, video, tlogs, and a ``locate`` of its own."""

    teleports = False
    name = "stand-in"

    def __init__(self, offsets=None, sigma=None, start_s=1.5, flight_s=2.25, end_at=None, end=("crash", ""),
                 start_end=None, timings=True):
        self.offsets, self.sigma = offsets or {}, sigma or {}
        self.start_s, self.flight_s, self.end_at, self.end, self.start_end = start_s, flight_s, end_at, end, start_end
        if timings:
            self.timings = {"physics": 0.25, "rendering": 0.5}
        self.k, self.closed = 0, 0

    def start(self, start_xy):
        xy = np.asarray(start_xy, float)
        e = self.start_end or (None, "")
        return Arrival(xy.copy(), xy.copy(), self.start_s, e[0], e[1])

    def move(self, targets_xy, hold):
        self.k += 1
        t = np.asarray(targets_xy, float).copy()
        true = t + np.asarray(self.offsets.get(self.k, np.zeros_like(t)), float)
        sigma = self.sigma.get(self.k)
        e = self.end if self.end_at == self.k else (None, "")
        return Arrival(true, t, self.flight_s, e[0], e[1], None if sigma is None else np.asarray(sigma, float))

    def close(self):
        self.closed += 1


def _fly(monkeypatch, tmp_path, mover, callback=None, progress=False, **over):
    monkeypatch.setattr(mission_module, "make_mover", lambda checked, seed, **kw: mover)
    over.setdefault("flight", {})
    over["flight"] = {"fidelity": "mujoco", "arena_scale": SCALE, **over["flight"]}
    m = _m(**over)
    if callback is not None:
        m.add_callback(callback)
    out = tmp_path / "out"
    s = m.run(out=out, progress=progress).summary
    return m, s, out


class Clock:
    """time for mission.py alone: perf_counter ticks one second per reading."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        self.now += 1.0
        return self.now


def test_flight_rows_say_the_worst_error_the_largest_sigma_and_the_flight_time(monkeypatch, tmp_path):
    # step 1: agent 0 off by 0.3, agent 1 by 0.4 (the worst 0.4, not their norm together 0.5), sigma 0.5 and 0.25;
    # step 2: exact, no estimator
    mover = StandInMover(offsets={1: [[0.3, 0.0], [0.0, 0.4]]}, sigma={1: [0.5, 0.25]})
    m, s, out = _fly(monkeypatch, tmp_path, mover, limits={"max_steps": 2})
    rows = _csv(out / rep.STEPS)
    assert [r["max_position_error_m"] for r in rows] == ["0.4", "0.0"]
    assert [r["max_position_sigma_m"] for r in rows] == ["0.5", ""]
    assert [r["flight_s"] for r in rows] == ["2.25", "2.25"]
    assert s["flight_time_s"] == 1.5 + 2 * 2.25   # the take-off, then each move
    # the bound 3 x sigma: 0.3 < 1.5 and 0.4 < 0.75: inside; counted over every row's agent-steps
    assert s["k_sigma_bound_failures"] == {"agent_steps": 0, "of_agent_steps": 4, "steps": []}


def test_an_error_over_k_sigma_is_counted_at_its_step(monkeypatch, tmp_path):
    mover = StandInMover(offsets={2: [[0.0, 0.0], [0.0, 0.7]]}, sigma={1: [0.1, 0.1], 2: [0.1, 0.2]})
    m, s, out = _fly(monkeypatch, tmp_path, mover, limits={"max_steps": 3}, sensing={"k_sigma": 2.0})
    # step 2, agent 1: 0.7 > 2 x 0.2
    assert s["k_sigma_bound_failures"] == {"agent_steps": 1, "of_agent_steps": 6, "steps": [2]}


class BoundMover(StandInMover):
    """Agent 0 off by exactly its sigma, agent 1 by twice its sigma, at every move."""

    def move(self, targets_xy, hold):
        a = super().move(targets_xy, hold)
        a.true_xy = a.believed_xy + [[0.3, 0.1], [0.0, 0.2]]
        d = np.linalg.norm(a.believed_xy - a.true_xy, axis=1)   # the error as the mission measures it
        a.believed_sigma = np.array([d[0], d[1] / 2])
        return a


def test_an_error_equal_to_the_bound_is_inside_it(monkeypatch, tmp_path):
    # k_sigma 1: the bound is the sigma itself, so agent 0's error equals its bound exactly: not a failure
    m, s, out = _fly(monkeypatch, tmp_path, BoundMover(), limits={"max_steps": 2}, sensing={"k_sigma": 1.0})
    assert s["k_sigma_bound_failures"] == {"agent_steps": 2, "of_agent_steps": 4, "steps": [1, 2]}


def test_conservative_clearing_hands_k_sigma_to_the_runner_nominal_does_not(monkeypatch, tmp_path):
    m, s, out = _fly(monkeypatch, tmp_path, StandInMover(), limits={"max_steps": 1},
                     sensing={"clearing": "conservative", "k_sigma": 2.5})
    assert m._runner.clearing_k == 2.5 and s["clearing"] == "conservative"
    m, s, out = _fly(monkeypatch, tmp_path, StandInMover(), limits={"max_steps": 1}, sensing={"k_sigma": 2.5})
    assert m._runner.clearing_k is None


def test_a_lost_agent_is_lost_in_the_true_world_at_once(monkeypatch, tmp_path):
    now = []

    def lose(mission, info):
        if info.step == 1:
            mission.fail_agent(1)
            now.append(mission.truth_world.failed_agents.tolist())

    _fly(monkeypatch, tmp_path, StandInMover(), callback=lose, limits={"max_steps": 2})
    assert now == [[False, True]]


def test_a_crash_at_take_off_ends_the_mission_at_step_0(monkeypatch, tmp_path):
    mover = StandInMover(start_end=("crash", "drone 0 hit the floor"))
    monkeypatch.setattr(mission_module, "make_mover", lambda checked, seed, **kw: mover)
    m = _m(flight={"fidelity": "mujoco", "arena_scale": SCALE})
    info = m.reset(out=tmp_path / "r")
    assert info.done is True and info.step == 0 and info.flight_time_s == 1.5
    s = m.finish().summary
    assert (s["end"], s["end_detail"], s["steps"]) == ("crash", "drone 0 hit the floor", 0)


def test_a_mover_that_locates_the_team_starts_it_where_it_says(monkeypatch, tmp_path):
    mover = StandInMover()

    def locate(layout, start_nodes):
        # the two valid nodes nearest the map's far corner, wherever the mission would have started
        valid = np.flatnonzero(layout.valid)
        far = valid[np.argsort(-layout.xy[valid].sum(axis=1))[:2]]
        mover.located = layout.xy[far].copy()
        return far

    mover.locate = locate
    monkeypatch.setattr(mission_module, "make_mover", lambda checked, seed, **kw: mover)
    m = _m(flight={"fidelity": "mujoco", "arena_scale": SCALE})
    m.reset(out=tmp_path / "r")
    assert np.array_equal(m.world.agent_xy, mover.located) and np.array_equal(m.truth_world.agent_xy, mover.located)
    m.finish()


def test_a_mover_without_timings_gets_the_mission_s_layers_only(monkeypatch, tmp_path):
    m, s, out = _fly(monkeypatch, tmp_path, StandInMover(timings=False), limits={"max_steps": 1})
    assert set(s["timing_s"]) == {"planning", "world_2d", "rendering", "mavlink", "total"}
    assert s["timing_s"]["mavlink"] == 0.0 and s["timing_s"]["world_2d"] > 0


def test_crashes_are_listed_and_a_failed_landing_is_said_after_each_mover_end(monkeypatch, tmp_path):
    from types import SimpleNamespace as NS

    for end in ("crash", "timeout", "link_lost", "refused"):
        mover = StandInMover(end_at=1, end=(end, f"{end} of drone 1"))
        mover.crash_events = [NS(drone=np.int64(1), time=np.float64(3.5), other="wall")]
        mover.landing = {"ok": False, "detail": "vehicle 1 still armed"}
        m, s, out = _fly(monkeypatch, tmp_path / end, mover)
        assert s["end"] == end
        assert s["end_detail"] == f"{end} of drone 1; then the landing failed: vehicle 1 still armed"
        assert s["crashes"] == [{"drone": 1, "time_s": 3.5, "other": "wall"}]
        assert type(s["crashes"][0]["drone"]) is int and mover.closed == 1
    mover = StandInMover()
    mover.landing = {"ok": False, "detail": "vehicle 0 still armed"}
    m, s, out = _fly(monkeypatch, tmp_path / "normal", mover, limits={"max_steps": 1})
    assert (s["end"], s["end_detail"]) == ("land_failed", "vehicle 0 still armed")
    mover = StandInMover()
    mover.landing = {"ok": True, "detail": "landed"}
    m, s, out = _fly(monkeypatch, tmp_path / "landed", mover, limits={"max_steps": 1})
    assert s["end"] == "steps"


def test_the_video_the_tlogs_and_the_rendering_time_on_a_ticking_clock(monkeypatch, tmp_path):
    clock = Clock()
    monkeypatch.setattr(mission_module, "time", clock)
    mover = StandInMover()
    asked = []

    def render_video(frames, size):
        asked.append((frames, tuple(size)))
        return [np.full((size[1], size[0], 3), 40 * k, np.uint8) for k in range(frames)]

    mover.render_video = render_video
    mover.tlog_files = lambda: ["tlogs/vehicle-0.tlog", "tlogs/vehicle-1.tlog"]
    m, s, out = _fly(monkeypatch, tmp_path, mover, limits={"max_steps": 2},
                     outputs={"gif_2d": True, "video_3d": True, "video_frames": 3, "video_size": [48, 32]})
    assert asked == [(3, (48, 32))]
    assert s["files"]["video_3d"] == "flight.gif" and (out / "flight.gif").is_file()
    assert s["files"]["gif_2d"] == "decisions.gif" and s["files"]["tlogs"] == ["tlogs/vehicle-0.tlog",
                                                                                "tlogs/vehicle-1.tlog"]
    # one second per 2D frame (one per decision and the last), one for the end's pictures, the mover's 0.5 s and
    # one for writing its video
    assert s["timing_s"]["rendering"] == 2 + 1 + 1 + 0.5 + 1
    assert s["timing_s"]["physics"] == 0.25


def test_the_plots_get_the_title_the_paths_and_the_false_clearance_of_flights_only(monkeypatch, tmp_path):
    calls = {}
    monkeypatch.setattr(rep, "plot_cleared", lambda *a, **k: calls.setdefault("cleared", (a, k)))
    monkeypatch.setattr(rep, "plot_map", lambda *a, **k: calls.setdefault("map", (a, k)))
    m = _m(limits={"max_steps": 2}, outputs={"plots": True})
    s = m.run(out=tmp_path / "ideal", progress=False).summary
    a, k = calls.pop("cleared")
    assert a[3] == "tiny: greedy, ideal, seed 1" and a[2] == tmp_path / "ideal" / rep.PLOT_CLEARED
    a, k = calls.pop("map")
    assert a[3] is None and a[5] == "tiny: greedy, ideal, seed 1" and k["false_last"] is None
    assert k["arena_scale"] is None and a[6] == s["detections"]
    assert s["files"]["plot_cleared"] == rep.PLOT_CLEARED and s["files"]["plot_map"] == rep.PLOT_MAP
    # a flight: the false clearance at any step and at the last, the arena scale; no step flown: nothing false
    mover = StandInMover(start_end=("crash", "at take-off"))
    m, s, out = _fly(monkeypatch, tmp_path, mover, outputs={"plots": True})
    a, k = calls.pop("map")
    assert a[5] == "tiny: greedy, mujoco, seed 1" and k["arena_scale"] == SCALE
    shape = m.checked.occ.shape
    for mask in (a[3], k["false_last"]):
        assert mask.shape == shape and mask.dtype == bool and not mask.any()


SCRIPT_T = [0.0, 0.12345, 0.2469]
SCRIPT_TRUE = [[[0.1, 0.2, 0.3], [1.000123, 1.0, 0.45]], [[0.13, 0.24, 0.30004], [1.000123, 1.0, 0.45]],
               [[0.16, 0.28, 0.300049], [1.000123, 1.0, 0.45]]]
SCRIPT_BEL = [[[0.1, 0.2, 0.3], [1.000123, 1.0, 0.45]], [[0.131234, 0.2403, 0.30004], [1.000123, 1.0, 0.45]],
              [[0.16, 0.31, 0.300049], [1.02, 1.0, 0.45]]]


def _logged(measures_truth=True):
    mover = StandInMover()
    mover.traj_t, mover.traj_true, mover.traj_believed = SCRIPT_T, SCRIPT_TRUE, SCRIPT_BEL
    mover.measures_truth, mover.drift_why = measures_truth, "telemetry only"
    return mover


def test_a_flight_log_becomes_trajectories_in_map_metres_rounded_as_documented(monkeypatch, tmp_path):
    calls = {}
    monkeypatch.setattr(rep, "plot_cleared", lambda *a, **k: None)
    monkeypatch.setattr(rep, "plot_map", lambda *a, **k: calls.setdefault("map", (a, k)))
    m, s, out = _fly(monkeypatch, tmp_path, _logged(), limits={"max_steps": 1}, outputs={"plots": True})
    assert _header(out / rep.TRAJECTORIES) == TRAJ_COLUMNS
    rows = _csv(out / rep.TRAJECTORIES)
    want = []
    for k, t in enumerate(SCRIPT_T):
        for i in range(2):
            tr, be = SCRIPT_TRUE[k][i], SCRIPT_BEL[k][i]
            want.append({"t_s": str(round(t, 3)), "agent": str(i),
                         "true_x": str(round(tr[0] / SCALE, 4)), "true_y": str(round(tr[1] / SCALE, 4)),
                         "true_z": str(round(tr[2], 4)), "believed_x": str(round(be[0] / SCALE, 4)),
                         "believed_y": str(round(be[1] / SCALE, 4)), "believed_z": str(round(be[2], 4))})
    assert [{k: float(v) for k, v in r.items()} for r in rows] == [{k: float(v) for k, v in r.items()} for r in want]
    assert rows[2]["t_s"] == "0.123" and rows[2]["believed_x"] == "1.3123" and rows[4]["believed_z"] == "0.3"
    assert rows[1]["true_x"] == "10.0012" and rows[1]["believed_x"] == "10.0012"
    a, k = calls["map"]
    paths_true, paths_believed = a[1], a[2]
    assert [p.shape for p in paths_true] == [(3, 2), (3, 2)] and [p.shape for p in paths_believed] == [(3, 2), (3, 2)]
    assert np.allclose(paths_believed[0][2], [1.6, 3.1])


def test_drift_is_the_final_and_every_sample_s_horizontal_error_in_arena_metres(monkeypatch, tmp_path):
    m, s, out = _fly(monkeypatch, tmp_path, _logged(), limits={"max_steps": 1})
    d = s["drift"]
    # agent 0 flies (0.1, 0.2) -> (0.13, 0.24) -> (0.16, 0.28): 0.05 + 0.05 m; agent 1 stays
    e1 = math.hypot(0.131234 - 0.13, 0.2403 - 0.24)
    final = [0.03, 1.02 - 1.000123]
    assert d["measured"] is True and d["final_error_m"] == pytest.approx(final)
    assert d["rms_error_m"] == pytest.approx(math.sqrt((e1 ** 2 + final[0] ** 2 + final[1] ** 2) / 6))
    assert d["distance_flown_m"] == pytest.approx(0.1) and d["distance_flown_m_per_agent"] == pytest.approx([0.1, 0])
    assert d["error_pct_of_distance"] == pytest.approx(100 * sum(final) / 0.1)
    assert d["error_pct_of_own_distance"][0] == pytest.approx(100 * 0.03 / 0.1)
    assert d["error_pct_of_own_distance"][1] is None
    assert d["units"] == "arena metres (map metres x flight.arena_scale)"


def test_telemetry_only_drift_is_not_measured(monkeypatch, tmp_path):
    m, s, out = _fly(monkeypatch, tmp_path, _logged(measures_truth=False), limits={"max_steps": 1})
    assert s["drift"] == {"measured": False, "why": "telemetry only", "distance_flown_m": pytest.approx(0.1)}


# --------------------------------------------------------------------------- the fit check


def _fit(**flight):
    d = dict(TINY, flight={"fidelity": "mujoco", "arena_scale": 1.0, **flight})
    starts = Mission.from_dict(d).start_xy()   # the world's draw: two viewpoints of the map
    d["team"] = {"size": 2, "starts": [[float(x), float(y)] for x, y in starts]}
    d["limits"] = {"max_steps": 4}
    return d


def test_the_fit_check_at_a_roomy_scale_names_the_clearance_it_checked():
    # crazyflie2: rotor axis at (32.5, 32.5) mm from the centre, 22.5 mm propellers
    radius = math.hypot(0.0325, 0.0325) + 0.0225
    assert Mission.from_dict(_fit()).check_fit() == (
        f"each crazyflie2 fits at its start and along its first leg ({radius:.3f} m from every wall)")
    # MAVLink vehicles keep their safety margin too
    d = _fit(fidelity="mavlink")
    d["vehicles"] = {"safety_margin_m": 0.2}
    assert Mission.from_dict(d).check_fit() == (
        f"each crazyflie2 fits at its start and along its first leg ({radius + 0.2:.3f} m from every wall)")


def test_the_fit_check_at_a_tiny_scale_refuses_the_start_naming_the_mission():
    with pytest.raises(ConfigError, match=r"^mission: agent 0's start at map \(") as err:
        Mission.from_dict(_fit(arena_scale=0.01)).check_fit()
    assert "a crazyflie2 needs 0.068 m (its rotor tips) at arena scale 0.01." in str(err.value)


def test_start_xy_is_team_starts_snapped_or_the_seed_s_draw():
    drawn = {seed: Mission.from_dict(dict(TINY, seed=seed)).start_xy() for seed in (1, 5)}
    assert drawn[1].shape == (2, 2) and drawn[1].dtype == float and not np.allclose(drawn[1], drawn[5])
    # seed 1's mission told to start on seed 5's draw (viewpoints already, so snapping keeps them)
    told = Mission.from_dict(dict(TINY, seed=1, team={"size": 2, "starts": drawn[5].tolist()}))
    assert np.array_equal(told.start_xy(), drawn[5])


def _wall_distance(occ, points):
    """Brute force: the distance (map metres) from each point to the nearest occupied cell, cells as squares."""
    h = occ.cell_size / 2
    walls = occ.cell_to_world(np.argwhere(~occ.free))
    d = np.abs(np.asarray(points, float)[:, None, :] - walls[None, :, :]) - h
    return np.hypot(*np.clip(d, 0.0, None).transpose(2, 0, 1)).min(axis=1)


def test_the_fit_check_refuses_a_first_leg_that_grazes_a_wall_from_a_start_that_fits(monkeypatch):
    # where the team is sent first: asked of the check itself (the planner's decision is not this test's business)
    sent = {}

    def record(occ, starts, scale, airframe, margin, what="start", ends_map_xy=None, **kw):
        sent.setdefault(what, (occ, np.asarray(starts, float), ends_map_xy))

    with monkeypatch.context() as mp:
        mp.setattr(mission_module, "check_fits", record)
        Mission.from_dict(_fit()).check_fit()
    occ, starts, ends = sent["first leg"]
    t = np.linspace(0.0, 1.0, 801)[:, None]
    at_start = _wall_distance(occ, starts).min()
    on_leg = min(_wall_distance(occ, p + t * (q - p)).min() for p, q in zip(starts, ends))
    assert on_leg < 0.9 * at_start   # the first leg passes nearer a wall than any start stands
    # a scale at which the drone's reach lies between the two: the start fits, the leg does not
    radius = math.hypot(0.0325, 0.0325) + 0.0225
    scale = radius / (0.5 * (on_leg + at_start))
    with pytest.raises(ConfigError, match=r"^mission: agent \d's first leg from map \(") as err:
        Mission.from_dict(_fit(arena_scale=scale)).check_fit()
    assert "'s start" not in str(err.value)
