"""The mission report by hand: every figure of summary.json and steps.csv from a flight whose arrivals are
scripted (a mover that says exactly where each agent truly is and where it believes it is), so each expected
value is worked out here from the script: position errors, the k-sigma bound failures (strict: an error equal
to the bound is inside it), lengths (the longest move per step, believed and true), flight time, drift in arena
metres, trajectories in map metres, false clearance recounted from the two worlds, ends and exit statuses; the
two plots' data (cleared against length from the start, believed and true; the map's false-clearance legend in
cells and map square metres).
The reading side (read_report, its range checks, format_summary) from hand-written folders and summaries."""

from __future__ import annotations

import csv
import json
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest

from viper_sim.episode.runner import Arrival
from viper_sim.errors import ConfigError
from viper_sim.missions import mission as mission_module
from viper_sim.missions import report as rep
from viper_sim.missions.mission import Mission

SCALE = 0.1  # flight.arena_scale: arena metres per map metre


def _mission_dict(**over) -> dict:
    d = {"name": "byhand", "seed": 0, "map": {"seed": 0, "tiles": 8, "sensor_range_m": 8.0},
         "team": {"size": 2}, "planner": "greedy",
         "flight": {"fidelity": "mujoco", "arena_scale": SCALE},   # a flying fidelity: a truth world is built
         "limits": {"max_steps": 6},
         "outputs": {"plots": False, "gif_2d": False, "video_3d": False}}
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return d


class ScriptedMover:
    """Believed = the targets; true = targets + offsets[k] at move k (1-based); sigma[k] the believed sigma."""

    teleports = False
    name = "scripted"

    def __init__(self, offsets=None, sigma=None, flight_s=2.0, start_s=1.5, end_at=None, traj=None,
                 landing=None, measures_truth=True, extras=None):
        self.offsets, self.sigma = offsets or {}, sigma or {}
        self.flight_s, self.start_s, self.end_at = flight_s, start_s, end_at
        self.timings = {"physics": 0.25}
        self.targets, self.trues, self.holds = [], [], []
        self.k = 0
        self.closed = 0
        if traj is not None:
            self.traj_t, self.traj_true, self.traj_believed = traj
        if landing is not None:
            self.landing = landing
        self.measures_truth = measures_truth
        self.drift_why = "telemetry only"
        self.crash_events = []
        self._extras = extras

    def report_extras(self):
        return dict(self._extras or {})

    def start(self, start_xy):
        xy = np.asarray(start_xy, float)
        self.targets.append(xy.copy())
        self.trues.append(xy.copy())
        return Arrival(xy.copy(), xy.copy(), self.start_s)

    def move(self, targets_xy, hold):
        self.k += 1
        t = np.asarray(targets_xy, float).copy()
        true = t + np.asarray(self.offsets.get(self.k, np.zeros_like(t)), float)
        self.targets.append(t)
        self.trues.append(true)
        self.holds.append(np.asarray(hold, bool).copy())
        sigma = self.sigma.get(self.k)
        end = ("crash", "drone 1 hit wall at t = 3.00 s") if self.end_at == self.k else (None, "")
        return Arrival(true, t.copy(), self.flight_s, end[0], end[1],
                       believed_sigma=None if sigma is None else np.asarray(sigma, float))

    def close(self):
        self.closed += 1


def _run(monkeypatch, tmp_path, mover, callback=None, **over):
    monkeypatch.setattr(mission_module, "make_mover", lambda checked, seed, **kw: mover)
    m = Mission.from_dict(_mission_dict(**over))
    if callback is not None:
        m.add_callback(callback)
    out = tmp_path / "out"
    res = m.run(out=out, progress=False)
    return m, res.summary, out


def _steps_csv(out):
    with open(out / rep.STEPS, newline="") as f:
        return list(csv.DictReader(f))


def _length(points):
    """The paper's trajectory length: per step the longest straight move of any agent, summed."""
    return sum(float(np.max(np.linalg.norm(b - a, axis=1))) for a, b in zip(points[:-1], points[1:]))


# --------------------------------------------------------------------------- a scripted flight

# step 1 exact and sigma 0 (an error of 0 is not outside a bound of 0); step 2 agent 0 off by 0.4 m against a
# bound of 3 x 0.1 m; step 3 agent 1 off by 1.2 m, inside 3 x 0.5; step 4 both outside; steps 5, 6 no sigma
OFFSETS = {2: [[0.4, 0.0], [0.0, 0.0]], 3: [[0.0, 0.0], [0.0, 1.2]], 4: [[0.31, 0.0], [0.0, -1.6]]}
SIGMA = {1: [0.0, 0.0], 2: [0.1, 0.5], 3: [0.1, 0.5], 4: [0.1, 0.5]}


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    """One scripted flight shared by the tests that read it (nothing here changes it)."""
    with pytest.MonkeyPatch.context() as mp:   # make_mover patched for this run only
        result = _scripted(mp, tmp_path_factory.mktemp("scripted"))
    return result


def _scripted(monkeypatch, tmp_path):
    mover = ScriptedMover(OFFSETS, SIGMA)
    seen = {"steps": [], "false": [], "union": None, "infos": [], "status": [], "explored": [], "recont": [],
            "truth_xy": []}

    def cb(m, info):
        seen["status"].append(json.loads((m.out / rep.STATUS).read_text()))
        seen["explored"].append(float(m.world.metrics["explored_rate"]))
        seen["recont"].append(int(m.world.metrics["recontaminated"]))
        seen["truth_xy"].append(np.asarray(m.truth_world.agent_xy, float).copy())
        # recount false clearance from the two worlds themselves: believed cleared AND NOT truly cleared
        mask = m.world.cleared & ~m.truth_world.cleared
        seen["infos"].append(info)
        seen["false"].append(int(mask.sum()))
        seen["union"] = mask.copy() if seen["union"] is None else seen["union"] | mask
        seen["steps"].append(info.step)

    m, s, out = _run(monkeypatch, tmp_path, mover, cb)
    return m, s, out, mover, seen


def test_k_sigma_bound_failures_count_each_agent_step_outside_k_times_its_sigma(scripted):
    m, s, out, mover, seen = scripted
    assert s["steps"] == 6 and s["end"] == "steps"
    assert s["k_sigma"] == 3.0 and s["clearing"] == "nominal"
    # (2, agent 0): 0.4 > 0.3; (4, agent 0): 0.31 > 0.3; (4, agent 1): 1.6 > 1.5; (3, agent 1): 1.2 < 1.5
    assert s["k_sigma_bound_failures"] == {"agent_steps": 3, "of_agent_steps": 6 * 2, "steps": [2, 4]}


def test_each_steps_row_says_the_worst_error_and_sigma_and_the_flight_time(scripted):
    m, s, out, mover, seen = scripted
    rows = _steps_csv(out)
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [float(r["max_position_error_m"]) for r in rows] == pytest.approx([0.0, 0.4, 1.2, 1.6, 0.0, 0.0],
                                                                             abs=1e-4)
    assert [r["max_position_sigma_m"] for r in rows[4:]] == ["", ""]   # no estimator at steps 5, 6
    assert [float(r["max_position_sigma_m"]) for r in rows[:4]] == [0.0, 0.5, 0.5, 0.5]
    assert [float(r["flight_s"]) for r in rows] == [2.0] * 6
    assert s["flight_time_s"] == pytest.approx(1.5 + 6 * 2.0)   # the start hover counts too
    assert [r["end"] for r in rows] == [""] * 5 + ["steps"]
    assert [r["failed_agents"] for r in rows] == [""] * 6


def test_rows_and_status_follow_the_planner_s_world_step_by_step(scripted):
    m, s, out, mover, seen = scripted
    rows = _steps_csv(out)
    assert [float(r["explored_rate"]) for r in rows] == pytest.approx(seen["explored"], abs=1e-6)
    assert [int(r["recontaminated_cells"]) for r in rows] == seen["recont"]
    assert s["explored_rate"] == pytest.approx(seen["explored"][-1])
    for k, (st, info) in enumerate(zip(seen["status"], seen["infos"]), start=1):
        assert st == {"state": "running", "steps": k, "end": None if k < 6 else "steps",
                      "believed_cleared_rate": pytest.approx(info.believed_cleared_rate),
                      "true_cleared_rate": pytest.approx(info.true_cleared_rate)}
    # the flight time a callback sees adds up, the start hover first
    assert [i.flight_time_s for i in seen["infos"]] == pytest.approx([1.5 + 2.0 * k for k in range(1, 7)])
    assert [i.trajectory_length_m for i in seen["infos"]] == pytest.approx(
        [_length(mover.targets[:k + 1]) for k in range(1, 7)])
    # the truth world stands where the agents truly are
    assert all(np.allclose(xy, t) for xy, t in zip(seen["truth_xy"], mover.trues[1:]))


def test_without_a_flight_log_trajectories_are_the_true_positions_after_each_step(scripted):
    m, s, out, mover, seen = scripted
    with open(out / rep.TRAJECTORIES, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 7 * 2
    for r in rows:
        k, i = int(float(r["t_s"])), int(r["agent"])
        assert (float(r["true_x"]), float(r["true_y"])) == pytest.approx(tuple(mover.trues[k][i]), abs=1e-4)


def test_lengths_are_the_longest_move_per_step_on_believed_and_on_true_positions(scripted):
    m, s, out, mover, seen = scripted
    believed, true = _length(mover.targets), _length(mover.trues)
    assert believed != pytest.approx(true)   # the offsets make the two differ
    assert s["trajectory_length_m"] == pytest.approx(believed, abs=1e-9)
    assert s["true_trajectory_length_m"] == pytest.approx(true, abs=1e-9)
    rows = _steps_csv(out)
    assert float(rows[-1]["trajectory_length_m"]) == pytest.approx(believed, abs=1e-4)
    assert float(rows[-1]["true_trajectory_length_m"]) == pytest.approx(true, abs=1e-4)
    assert [float(r["trajectory_length_m"]) for r in rows] == pytest.approx(
        [_length(mover.targets[:k + 1]) for k in range(1, 7)], abs=1e-4)
    assert [float(r["true_trajectory_length_m"]) for r in rows] == pytest.approx(
        [_length(mover.trues[:k + 1]) for k in range(1, 7)], abs=1e-4)


def test_false_clearance_in_the_summary_is_what_the_two_worlds_say(scripted):
    m, s, out, mover, seen = scripted
    assert any(seen["false"]), "the offsets should give some false clearance"
    assert [i.false_clear_cells for i in seen["infos"]] == seen["false"]
    assert s["false_clearance_steps"] == [k for k, f in zip(seen["steps"], seen["false"]) if f > 0]
    assert s["max_false_clear_cells"] == max(seen["false"])
    assert s["false_clear_cells_ever"] == int(seen["union"].sum())
    assert [int(r["false_clear_cells"]) for r in _steps_csv(out)] == seen["false"]
    # believed from the planner's world, true from the truth world
    assert s["believed_cleared_rate"] == pytest.approx(float(m.world.metrics["cleared_rate"]))
    assert s["true_cleared_rate"] == pytest.approx(float(m.truth_world.metrics["cleared_rate"]))
    assert any(i.believed_cleared_rate != i.true_cleared_rate for i in seen["infos"])
    assert [float(r["believed_cleared_rate"]) for r in _steps_csv(out)] == pytest.approx(
        [i.believed_cleared_rate for i in seen["infos"]], abs=1e-6)
    assert [float(r["true_cleared_rate"]) for r in _steps_csv(out)] == pytest.approx(
        [i.true_cleared_rate for i in seen["infos"]], abs=1e-6)
    assert s["success"] is False and s["true_success"] is False and s["complete"] is True
    # the finished folder reads back as this summary; the mover was closed once
    assert rep.read_report(out) == json.loads((out / rep.SUMMARY).read_text())
    assert mover.closed == 1
    assert json.loads((out / rep.STATUS).read_text()) == {"state": "finished", "steps": 6}


def test_the_summary_names_the_mission_and_its_timing_layers(scripted):
    m, s, out, mover, seen = scripted
    assert (s["mission"], s["team_size"], s["airframe"], s["planner"], s["fidelity"], s["seed"]) == (
        "byhand", 2, "crazyflie2", "greedy", "mujoco", 0)
    assert s["map"] == "generated seed 0 (8 x 8 tiles)"
    assert s["timing_s"]["physics"] == 0.25 and s["timing_s"]["mavlink"] == 0.0
    assert s["timing_s"]["total"] >= s["timing_s"]["planning"] >= 0
    assert s["evaders"] == 0 and s["detections"] == [] and s["undetected_evaders"] == []
    assert s["failed_agents"] == [] and s["crashes"] == [] and s["drift"] is None
    assert s["files"]["summary"] == rep.SUMMARY and s["files"]["steps"] == rep.STEPS
    assert (out / rep.PLAN).is_file() and (out / rep.MISSION).is_file()


def test_plan_csv_holds_the_starts_then_each_steps_viewpoints(scripted):
    m, s, out, mover, seen = scripted
    with open(out / rep.PLAN, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 7 * 2
    for r in rows:
        xy = mover.targets[int(r["step"])][int(r["agent"])]
        assert (float(r["x"]), float(r["y"])) == pytest.approx(tuple(xy), abs=1e-4)


def test_a_bound_of_zero_sigma_with_exact_positions_never_fails(monkeypatch, tmp_path):
    mover = ScriptedMover({}, {k: [0.0, 0.0] for k in range(1, 7)})
    m, s, out = _run(monkeypatch, tmp_path, mover)
    assert s["k_sigma_bound_failures"] == {"agent_steps": 0, "of_agent_steps": 12, "steps": []}
    assert s["false_clearance_steps"] == [] and s["max_false_clear_cells"] == 0 and s["false_clear_cells_ever"] == 0
    assert s["believed_cleared_rate"] == s["true_cleared_rate"]
    assert s["trajectory_length_m"] == pytest.approx(s["true_trajectory_length_m"])


def test_conservative_clearing_shrinks_by_k_sigma_and_nominal_does_not(monkeypatch, tmp_path):
    margins = {}
    for clearing in ("nominal", "conservative"):
        got = []
        _run(monkeypatch, tmp_path, ScriptedMover(OFFSETS, SIGMA),
             callback=lambda m, info: got.append(None if info.outcome.margins is None
                                                 else info.outcome.margins.tolist()),
             sensing={"clearing": clearing, "k_sigma": 2.0})
        margins[clearing] = got
    assert margins["nominal"] == [None] * 6
    assert margins["conservative"][:4] == [pytest.approx([0.0, 0.0])] + [pytest.approx([0.2, 1.0])] * 3
    assert margins["conservative"][4:] == [None, None]   # no sigma at steps 5 and 6: nominal there


def test_no_estimator_no_bound_counted(monkeypatch, tmp_path):
    m, s, out = _run(monkeypatch, tmp_path, ScriptedMover({2: [[0.4, 0.0], [0.0, 0.0]]}))
    assert s["k_sigma_bound_failures"] is None


def test_k_sigma_scales_the_bound(monkeypatch, tmp_path):
    # k = 5: 0.4 < 0.5 and 1.6 < 2.5 pass; only 0.31 ... also < 0.5: no failure at all
    m, s, out = _run(monkeypatch, tmp_path, ScriptedMover(OFFSETS, SIGMA), sensing={"k_sigma": 5.0})
    assert s["k_sigma_bound_failures"]["agent_steps"] == 0 and s["k_sigma"] == 5.0
    # k = 1: 0.4 > 0.1, 0.31 > 0.1, 1.2 > 0.5, 1.6 > 0.5: four
    m, s, out = _run(monkeypatch, tmp_path, ScriptedMover(OFFSETS, SIGMA), sensing={"k_sigma": 1.0})
    assert s["k_sigma_bound_failures"] == {"agent_steps": 4, "of_agent_steps": 12, "steps": [2, 3, 4]}


# --------------------------------------------------------------------------- drift and trajectories

# arena metres: agent 0 flies 0.3 m east then 0.4 m north; agent 1 hovers; the estimates part at the end by
# 0.03 m (agent 0, north, with 0.2 m of height error that drift must ignore) and 0.04 m (agent 1, east)
TRAJ_T = [0.0, 1.0, 2.0]
TRAJ_TRUE = [np.array([[0.0, 0.0, 0.3], [1.0, 1.0, 0.45]]), np.array([[0.3, 0.0, 0.3], [1.0, 1.0, 0.45]]),
             np.array([[0.3, 0.4, 0.3], [1.0, 1.0, 0.45]])]
TRAJ_BEL = [np.array([[0.0, 0.0, 0.3], [1.0, 1.0, 0.45]]), np.array([[0.3, 0.0, 0.3], [1.0, 1.0, 0.45]]),
            np.array([[0.3, 0.43, 0.5], [1.04, 1.0, 0.45]])]


def test_drift_figures_are_horizontal_arena_metres_of_the_final_and_every_sample(monkeypatch, tmp_path):
    mover = ScriptedMover(traj=(TRAJ_T, TRAJ_TRUE, TRAJ_BEL))
    m, s, out = _run(monkeypatch, tmp_path, mover)
    d = s["drift"]
    assert d["measured"] is True
    assert d["final_error_m"] == pytest.approx([0.03, 0.04])
    assert d["final_error_m_mean"] == pytest.approx(0.035) and d["final_error_m_max"] == pytest.approx(0.04)
    assert d["rms_error_m"] == pytest.approx(math.sqrt((0.03 ** 2 + 0.04 ** 2) / 6))
    assert d["distance_flown_m"] == pytest.approx(0.7)
    assert d["distance_flown_m_per_agent"] == pytest.approx([0.7, 0.0])
    assert d["error_pct_of_distance"] == pytest.approx(100 * 0.07 / 0.7)
    assert d["error_pct_of_own_distance"][0] == pytest.approx(100 * 0.03 / 0.7)
    assert d["error_pct_of_own_distance"][1] is None   # it did not move
    text = rep.format_summary(s)
    assert "drift (arena metres): final 0.035 m mean / 0.040 m max, RMS 0.020 m, 10.00 % of 0.7 m flown" in text
    assert "drift per agent, final error as a share of its own distance flown: 0: 4.29 %, 1: no distance" in text


def test_trajectories_csv_is_map_metres_in_x_y_and_arena_metres_in_z(monkeypatch, tmp_path):
    mover = ScriptedMover(traj=(TRAJ_T, TRAJ_TRUE, TRAJ_BEL))
    m, s, out = _run(monkeypatch, tmp_path, mover)
    with open(out / rep.TRAJECTORIES, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 2
    last0 = next(r for r in rows if float(r["t_s"]) == 2.0 and r["agent"] == "0")
    got = [float(last0[k]) for k in ("true_x", "true_y", "true_z", "believed_x", "believed_y", "believed_z")]
    assert got == pytest.approx([0.3 / SCALE, 0.4 / SCALE, 0.3, 0.3 / SCALE, 0.43 / SCALE, 0.5], abs=1e-4)
    last1 = next(r for r in rows if float(r["t_s"]) == 2.0 and r["agent"] == "1")
    assert float(last1["believed_x"]) == pytest.approx(1.04 / SCALE, abs=1e-4)
    assert float(last1["true_z"]) == pytest.approx(0.45)


def test_telemetry_only_drift_is_not_measured_and_says_why(monkeypatch, tmp_path):
    mover = ScriptedMover(traj=(TRAJ_T, TRAJ_TRUE, TRAJ_BEL), measures_truth=False)
    m, s, out = _run(monkeypatch, tmp_path, mover)
    assert s["drift"] == {"measured": False, "why": "telemetry only", "distance_flown_m": pytest.approx(0.7)}
    assert "drift: not measured (telemetry only)" in rep.format_summary(s)


# --------------------------------------------------------------------------- ends

def test_a_crash_ends_the_mission_at_its_step_with_its_sentence_and_exit_status_5(monkeypatch, tmp_path):
    mover = ScriptedMover(end_at=2)
    m, s, out = _run(monkeypatch, tmp_path, mover)
    assert s["end"] == "crash" and s["end_detail"] == "drone 1 hit wall at t = 3.00 s" and s["steps"] == 2
    assert rep.exit_status(s) == 5 and s["success"] is False
    assert [r["end"] for r in _steps_csv(out)] == ["", "crash"]
    assert "outcome: FAILURE (crash): drone 1 hit wall at t = 3.00 s" in rep.format_summary(s)


def test_crashes_are_listed_with_drone_time_and_what_it_hit(monkeypatch, tmp_path):
    mover = ScriptedMover(end_at=1)
    mover.crash_events = [SimpleNamespace(drone=1, time=3.0, other="wall")]
    m, s, out = _run(monkeypatch, tmp_path, mover)
    assert s["crashes"] == [{"drone": 1, "time_s": 3.0, "other": "wall"}]
    assert "crashes: 1" in rep.format_summary(s)


class StayingMover(ScriptedMover):
    """Believes it flies to every target; truly never leaves its start."""

    def move(self, targets_xy, hold):
        a = super().move(targets_xy, hold)
        a.true_xy = self.trues[0].copy()
        self.trues[-1] = a.true_xy
        return a


def test_a_believed_success_that_is_not_true_says_so(monkeypatch, tmp_path):
    m, s, out = _run(monkeypatch, tmp_path, StayingMover(), map={"sensor_range_m": 20.0}, limits={"max_steps": 10})
    assert s["end"] == "success" and s["success"] is True and s["true_success"] is False
    assert s["believed_cleared_rate"] == 1.0 and s["true_cleared_rate"] < 1.0
    assert s["true_trajectory_length_m"] == 0.0 and s["trajectory_length_m"] > 0
    assert s["false_clearance_steps"] == list(range(1, s["steps"] + 1)) and rep.exit_status(s) == 0
    # the believed world ends all cleared while the truth cleared no more than at the start: the last step holds
    # the most false clearance, and the summary's maximum is it
    counts = [int(r["false_clear_cells"]) for r in _steps_csv(out)]
    assert counts[-1] == max(counts) and s["max_false_clear_cells"] == counts[-1] > 0
    text = rep.format_summary(s)
    assert "outcome: SUCCESS" in text and "truly successful: no" in text


def test_a_failed_landing_after_a_normal_end_is_land_failed(monkeypatch, tmp_path):
    mover = ScriptedMover(landing={"ok": False, "detail": "vehicle 1 still armed"})
    m, s, out = _run(monkeypatch, tmp_path, mover)
    assert s["end"] == "land_failed" and s["end_detail"] == "vehicle 1 still armed" and rep.exit_status(s) == 7


def test_a_failed_landing_after_a_crash_keeps_the_crash_and_says_both(monkeypatch, tmp_path):
    mover = ScriptedMover(end_at=1, landing={"ok": False, "detail": "vehicle 1 still armed"})
    m, s, out = _run(monkeypatch, tmp_path, mover)
    assert s["end"] == "crash" and rep.exit_status(s) == 5
    assert s["end_detail"] == "drone 1 hit wall at t = 3.00 s; then the landing failed: vehicle 1 still armed"


def test_a_mover_s_extras_go_into_the_summary(monkeypatch, tmp_path):
    mover = ScriptedMover(extras={"vehicles_frame": {"method": "starts", "offsets_to_starts_m": [0.01, 0.02]}})
    m, s, out = _run(monkeypatch, tmp_path, mover)
    assert s["vehicles_frame"]["method"] == "starts"
    assert "vehicles' frame: starts; measured offsets from the starts 0.010, 0.020 m (arena)" in \
        rep.format_summary(s)


def test_a_lost_agent_is_held_and_listed_from_the_next_step(monkeypatch, tmp_path):
    mover = ScriptedMover()
    now = []

    def lose(mission, info):
        if info.step == 3:
            mission.fail_agent(1)
            now.append((mission.world.failed_agents.tolist(), mission.truth_world.failed_agents.tolist()))

    m, s, out = _run(monkeypatch, tmp_path, mover, callback=lose)
    assert now == [([False, True], [False, True])]   # both worlds at once, not only from the next step
    rows = _steps_csv(out)
    assert [r["failed_agents"] for r in rows] == ["", "", "", "1", "1", "1"]
    assert [h.tolist() for h in mover.holds] == [[False, False]] * 3 + [[False, True]] * 3
    assert s["failed_agents"] == [1]
    assert m.truth_world.failed_agents.tolist() == [False, True]   # lost in the truth world too
    # a lost agent moves no more: its node stays from step 3 on
    assert np.allclose(m.world.agent_xy[1], mover.targets[3][1])


def test_ideal_missions_have_the_believed_world_only_and_the_step_index_as_time(tmp_path):
    m = Mission.from_dict(_mission_dict(flight={"fidelity": "ideal"}, limits={"max_steps": 3}))
    s = m.run(out=tmp_path / "o", progress=False).summary
    assert s["true_success"] == s["success"] and s["true_cleared_rate"] == s["believed_cleared_rate"]
    assert s["trajectory_length_m"] == s["true_trajectory_length_m"]
    assert s["k_sigma_bound_failures"] is None and s["drift"] is None and s["false_clearance_steps"] == []
    assert s["flight_time_s"] == 0.0 and s["steps"] == 3 and s["end"] == "steps"
    with open(tmp_path / "o" / rep.TRAJECTORIES, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["t_s"])) for r in rows] == [0, 0, 1, 1, 2, 2, 3, 3]
    assert all(r["true_x"] == r["believed_x"] and r["true_y"] == r["believed_y"] for r in rows)
    assert all(float(r["true_z"]) == 0.0 for r in rows)
    # the world's length: per step the longest move between consecutive nodes
    pts = [np.array([[float(r["true_x"]), float(r["true_y"])] for r in rows if int(float(r["t_s"])) == k])
           for k in range(4)]
    assert s["trajectory_length_m"] == pytest.approx(_length(pts), abs=1e-3)
    steps = _steps_csv(tmp_path / "o")
    assert all(float(r["flight_s"]) == 0.0 and float(r["max_position_error_m"]) == 0.0 for r in steps)
    assert all(r["max_position_sigma_m"] == "" for r in steps)


# --------------------------------------------------------------------------- reading a report


def _write_steps(folder, rows):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / rep.STEPS).write_text(rep.rows_to_csv(rep.STEP_FIELDS, rows))


def test_a_run_cut_off_before_its_summary_reads_from_its_steps(tmp_path):
    rows = [{"step": 1, "trajectory_length_m": 4.0, "true_trajectory_length_m": 4.1, "believed_cleared_rate": 0.1,
             "true_cleared_rate": 0.1, "false_clear_cells": 0},
            {"step": 2, "trajectory_length_m": 9.5, "true_trajectory_length_m": 9.0, "believed_cleared_rate": 0.3,
             "true_cleared_rate": 0.25, "false_clear_cells": 7},
            {"step": 3, "trajectory_length_m": 12.25, "true_trajectory_length_m": 12.0,
             "believed_cleared_rate": 0.5, "true_cleared_rate": 0.375, "false_clear_cells": 0}]
    _write_steps(tmp_path / "r", rows)
    s = rep.read_report(tmp_path / "r")
    assert s == {"complete": False, "steps": 3, "end": "incomplete (the run stopped before writing summary.json)",
                 "believed_cleared_rate": 0.5, "true_cleared_rate": 0.375, "trajectory_length_m": 12.25,
                 "false_clearance_steps": [2]}
    assert rep.format_summary(s) == ("INCOMPLETE report: 3 decision steps recorded (incomplete (the run stopped "
                                     "before writing summary.json))\nlast step: cleared 50.0 % believed, 37.5 % "
                                     "true; trajectory length 12.2 m")


def test_a_run_cut_off_before_its_first_step_reads_as_no_steps(tmp_path):
    _write_steps(tmp_path / "r", [])
    s = rep.read_report(tmp_path / "r")
    assert s["steps"] == 0 and s["believed_cleared_rate"] is None and s["false_clearance_steps"] == []
    assert rep.format_summary(s).splitlines() == [
        "INCOMPLETE report: 0 decision steps recorded (incomplete (the run stopped before writing summary.json))"]


def test_read_report_refuses_what_is_not_a_report_in_one_sentence(tmp_path):
    with pytest.raises(ConfigError, match="no such report folder"):
        rep.read_report(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="neither summary.json nor steps.csv; not a mission report folder"):
        rep.read_report(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / rep.SUMMARY).write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        rep.read_report(bad)
    (bad / rep.SUMMARY).write_text("[1, 2]")
    with pytest.raises(ConfigError, match="expected a JSON object .a mission summary., got list"):
        rep.read_report(bad)
    (bad / rep.SUMMARY).unlink()
    (bad / rep.STEPS).write_text("step,false_clear_cells\nx,0\n")
    with pytest.raises(ConfigError, match=r"steps\.csv: not a steps table written by viper-sim \(KeyError: "
                                          r"'believed_cleared_rate'\)\.$"):
        rep.read_report(bad)   # the missing column and the error's kind, named
    (bad / rep.STEPS).write_text(rep.rows_to_csv(rep.STEP_FIELDS, [{"step": "x", "believed_cleared_rate": 0.5,
                                                                    "true_cleared_rate": 0.5,
                                                                    "trajectory_length_m": 1.0,
                                                                    "false_clear_cells": 2}]))
    with pytest.raises(ConfigError, match=r"not a steps table written by viper-sim \(ValueError: "):
        rep.read_report(bad)   # int("x")


def _full(**over) -> dict:
    s = {"mission": "m", "map": "generated", "team_size": 2, "airframe": "crazyflie2", "planner": "greedy",
         "fidelity": "ideal", "success": False, "end": "steps", "true_success": False, "steps": 10,
         "trajectory_length_m": 50.0, "true_trajectory_length_m": 50.0, "believed_cleared_rate": 0.5,
         "true_cleared_rate": 0.5, "false_clearance_steps": [], "max_false_clear_cells": 0}
    s.update(over)
    return s


def _read(tmp_path, s):
    folder = tmp_path / "s"
    folder.mkdir(exist_ok=True)
    (folder / rep.SUMMARY).write_text(json.dumps(s))
    return rep.read_report(folder)


@pytest.mark.parametrize("key, value", [
    ("believed_cleared_rate", 0.0), ("believed_cleared_rate", 1.0), ("true_cleared_rate", 1.0),
    ("steps", 0), ("team_size", 1), ("max_false_clear_cells", 0), ("trajectory_length_m", 0.0),
    ("true_trajectory_length_m", 1e9), ("steps", 4.0)])
def test_summary_numbers_on_the_ends_of_their_ranges_are_accepted(tmp_path, key, value):
    assert _read(tmp_path, _full(**{key: value}))[key] == value


@pytest.mark.parametrize("key, value, what", [
    ("believed_cleared_rate", 1.0000001, "a number in [0, 1]"), ("true_cleared_rate", -1e-9, "a number in [0, 1]"),
    ("believed_cleared_rate", "0.5", "a number in [0, 1]"), ("true_cleared_rate", True, "a number in [0, 1]"),
    ("steps", -1, "an integer in [0, inf]"), ("steps", 2.5, "an integer in [0, inf]"),
    ("team_size", 0, "an integer in [1, inf]"), ("max_false_clear_cells", -1, "an integer in [0, inf]"),
    ("trajectory_length_m", -0.5, "a number in [0, inf]"), ("true_trajectory_length_m", None, "a number in"),
    ("steps", None, "an integer in [0, inf]")])
def test_summary_numbers_out_of_range_are_refused_naming_the_key(tmp_path, key, value, what):
    pattern = rf"summary.json: {key} must be {re.escape(what)}.*got {re.escape(repr(value))}"
    with pytest.raises(ConfigError, match=pattern):
        _read(tmp_path, _full(**{key: value}))


def test_summary_nan_is_refused(tmp_path):
    folder = tmp_path / "n"
    folder.mkdir()
    (folder / rep.SUMMARY).write_text(json.dumps(_full()).replace('"true_cleared_rate": 0.5',
                                                                  '"true_cleared_rate": NaN'))
    with pytest.raises(ConfigError, match="true_cleared_rate must be a number in .0, 1., got nan"):
        rep.read_report(folder)


def test_a_summary_missing_keys_names_them_all(tmp_path):
    s = _full()
    del s["planner"], s["max_false_clear_cells"]
    with pytest.raises(ConfigError, match="not a mission summary, missing planner, max_false_clear_cells"):
        _read(tmp_path, s)
    # a partial summary (complete false, no mission) needs only its five keys, and may hold None
    part = {"complete": False, "steps": 0, "end": "incomplete", "believed_cleared_rate": None,
            "true_cleared_rate": None, "trajectory_length_m": None}
    assert _read(tmp_path, part) == part
    with pytest.raises(ConfigError, match="missing trajectory_length_m"):
        _read(tmp_path, {k: v for k, v in part.items() if k != "trajectory_length_m"})
    # an interrupted mission's summary (complete false, with mission) is checked as a full one
    with pytest.raises(ConfigError, match="steps must be an integer"):
        _read(tmp_path, _full(complete=False, steps=None))


# --------------------------------------------------------------------------- exit status and text


@pytest.mark.parametrize("end, code", [("success", 0), ("steps", 0), ("length", 0), ("wall_time", 0),
                                       ("stopped", 0), ("refused", 3), ("timeout", 4), ("crash", 5),
                                       ("link_lost", 6), ("land_failed", 7), ("interrupted", 130)])
def test_exit_status_of_each_end(end, code):
    assert rep.exit_status({"end": end}) == code
    assert rep.exit_status({"end": end, "landing": {"ok": True}}) == code


def test_a_failed_landing_is_7_unless_a_failure_already_has_its_code():
    assert rep.exit_status({"end": "success", "landing": {"ok": False}}) == 7
    assert rep.exit_status({"end": "steps", "landing": {"ok": False}}) == 7
    assert rep.exit_status({"end": "crash", "landing": {"ok": False}}) == 5
    assert rep.exit_status({"end": "interrupted", "landing": {"ok": False}}) == 130
    assert rep.exit_status({"end": "success", "landing": None}) == 0


def test_format_summary_lines():
    s = _full(success=True, true_success=False, end="success", steps=12, trajectory_length_m=81.25,
              true_trajectory_length_m=79.96, believed_cleared_rate=1.0, true_cleared_rate=0.9876,
              false_clearance_steps=[4, 5, 9], max_false_clear_cells=17)
    lines = rep.format_summary(s).splitlines()
    assert lines[0] == "mission m: generated, 2 x crazyflie2, planner greedy, fidelity ideal"
    assert lines[1] == "outcome: SUCCESS"
    assert lines[2] == "  truly successful: no; 12 decision steps; trajectory length 81.2 m believed, 80.0 m true"
    assert lines[3] == ("  cleared: 100.0 % believed, 98.8 % true; false clearance at 3 steps (first at step 4, "
                        "at most 17 cells)")
    assert len(lines) == 4
    fail = rep.format_summary(_full(end="length", end_detail="over the budget")).splitlines()
    assert fail[1] == "outcome: FAILURE (length): over the budget"
    assert fail[3] == "  cleared: 50.0 % believed, 50.0 % true; false clearance at 0 steps"
    assert rep.format_summary(_full(end="interrupted")).splitlines()[1] == "outcome: INTERRUPTED (partial report)"
    dry = rep.format_summary(_full(dry_run=True)).splitlines()
    assert dry[0].startswith("DRY RUN: nothing flew") and dry[1].startswith("mission m:")


def test_format_summary_flight_evaders_landing_and_timing():
    s = _full(fidelity="mavlink", flight_time_s=12.34, crashes=[{}], evaders=3,
              detections=[{"evader": 0, "kind": "random_walk", "step": 4, "nearest_agent": 1}],
              landing={"ok": False, "detail": "vehicle 0 still armed"},
              timing_s={"planning": 1.25, "world_2d": 0.004, "physics": 0.0, "total": 9.0})
    text = rep.format_summary(s)
    assert "  LANDING FAILED: vehicle 0 still armed" in text
    assert "  flight time 12.3 s, wall clock (MAVLink vehicles); crashes: 1" in text
    assert "  evaders: 1 of 3 detected; #0 (random_walk) at step 4 near agent 1" in text
    assert text.splitlines()[-1] == "  wall time 9.0 s: planning 1.2"   # 0.004 and 0 left out, total not repeated
    sim = rep.format_summary(_full(fidelity="mujoco", flight_time_s=3.0, crashes=[]))
    assert "  flight time 3.0 s, simulated; crashes: 0" in sim
    assert "flight time" not in rep.format_summary(_full(flight_time_s=0.0))
    assert "LANDING" not in rep.format_summary(_full(landing={"ok": True}))


# --------------------------------------------------------------------------- the writer


def test_the_writer_keeps_a_user_s_files_removes_the_old_report_summary_first(tmp_path):
    out = tmp_path / "r"
    (out / "tlogs").mkdir(parents=True)
    for name in (rep.STEPS, rep.SUMMARY, rep.GIF_3D, "notes.txt"):
        (out / name).write_text("old")
    (out / "tlogs" / "vehicle0.tlog").write_text("old")
    (out / "tlogs" / "keep.txt").write_text("mine")
    w = rep.ReportWriter(out, {"seed": 3, "name": "x"})
    assert w.removed == [rep.SUMMARY, rep.STEPS, rep.GIF_3D, "tlogs/vehicle0.tlog"]
    assert (out / "notes.txt").read_text() == "old" and (out / "tlogs" / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == sorted([rep.MISSION, "notes.txt", "tlogs"])
    assert (out / rep.MISSION).read_text() == "seed: 3\nname: x\n"   # the mission's own order, not sorted
    w.add_step({"step": 1, "end": ""}, {"state": "running"})
    w.add_step({"step": 2, "end": "steps", "bogus": 1}, {"state": "running", "steps": 2})
    lines = (out / rep.STEPS).read_text().splitlines()
    assert lines[0] == ",".join(rep.STEP_FIELDS) and len(lines) == 3
    assert lines[2].split(",")[0] == "2" and lines[2].split(",")[-1] == "steps"
    assert json.loads((out / rep.STATUS).read_text()) == {"state": "running", "steps": 2}
    w.write_summary({"steps": 2, "x": 1})
    assert json.loads((out / rep.STATUS).read_text()) == {"state": "finished", "steps": 2}
    assert json.loads((out / rep.SUMMARY).read_text()) == {"steps": 2, "x": 1}


def test_the_writer_refuses_a_file_where_the_folder_should_be(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ConfigError, match=r"outputs.dir '.*file' is a file; expected a folder for the report."):
        rep.ReportWriter(f, {})


def test_plan_and_rows_csv_by_hand(tmp_path):
    w = rep.ReportWriter(tmp_path / "p", {})
    w.write_plan([np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[1.123456, 2.5], [3.0, 4.98765]])])
    assert (tmp_path / "p" / rep.PLAN).read_text() == ("step,agent,x,y\n0,0,1.0,2.0\n0,1,3.0,4.0\n"
                                                        "1,0,1.1235,2.5\n1,1,3.0,4.9877\n")
    assert rep.rows_to_csv(["a", "b"], [{"b": 2}, {"a": 1, "c": 9}]) == "a,b\n,2\n1,\n"


# --------------------------------------------------------------------------- the plots' data


@pytest.fixture
def saved(monkeypatch):
    figs = []

    def keep(fig, path):
        figs.append(fig)
        return path

    monkeypatch.setattr(rep, "_save", keep)
    return figs


def test_cleared_against_length_starts_at_the_start_and_marks_false_clearance(saved, tmp_path):
    rows = [{"trajectory_length_m": 4.0, "true_trajectory_length_m": 4.5, "believed_cleared_rate": 0.2,
             "true_cleared_rate": 0.15, "false_clear_cells": 0},
            {"trajectory_length_m": 9.0, "true_trajectory_length_m": 8.0, "believed_cleared_rate": 0.5,
             "true_cleared_rate": 0.4, "false_clear_cells": 3}]
    rep.plot_cleared(rows, (0.05, 0.04), tmp_path / "p.png", "t")
    ax = saved[0].axes[0]
    believed, true, marks = ax.lines
    assert believed.get_xdata().tolist() == [0.0, 4.0, 9.0]
    assert believed.get_ydata() == pytest.approx([5.0, 20.0, 50.0])
    assert true.get_xdata().tolist() == [0.0, 4.5, 8.0]
    assert true.get_ydata() == pytest.approx([4.0, 15.0, 40.0])
    assert marks.get_xdata().tolist() == [9.0] and list(marks.get_ydata()) == pytest.approx([50.0])
    assert "believed" in believed.get_label() and "true" in true.get_label()
    rep.plot_cleared(rows[:1], (0.05, 0.04), tmp_path / "q.png", "t")
    assert len(saved[1].axes[0].lines) == 2   # no false clearance, no marks


def test_the_map_s_false_clearance_legend_counts_cells_and_map_square_metres(saved):
    from viper_sim.maps.occupancy import OccupancyMap

    free = np.ones((10, 20), bool)
    free[0, :] = False
    occ = OccupancyMap.from_free(free, cell_size=0.5)
    anyf = np.zeros((10, 20), bool)
    anyf[2:4, 3:8] = True   # 10 cells of 0.25 m²
    last = np.zeros((10, 20), bool)
    last[2, 3:5] = True
    path = np.array([[1.0, 1.0], [3.0, 2.0]])
    rep.plot_map(occ, [path], [path + 0.1], anyf, None, "t", false_last=last)
    labels = [t.get_text() for t in saved[0].axes[0].get_legend().get_texts()]
    assert "false clearance (believed cleared, truly not) at any step: 10 cells, 2 m\u00b2 (map)" in labels
    assert "false clearance at the last step: 2 cells, 0 m\u00b2 (map)" in labels   # 0.5 m², printed :.0f
    assert "agent 0" in labels and "wall" in labels
    ax = saved[0].axes[0]
    solid = [ln for ln in ax.lines if ln.get_linestyle() == "-" and len(ln.get_xdata()) == 2]
    assert solid and solid[0].get_xdata().tolist() == [1.0, 3.0] and solid[0].get_ydata().tolist() == [1.0, 2.0]
    dashed = [ln for ln in ax.lines if ln.get_linestyle() == "--"]
    assert dashed[0].get_xdata() == pytest.approx([1.1, 3.1])
    # the image covers the cells: centres at origin + index x cell, so edges half a cell out
    assert ax.images[0].get_extent() == pytest.approx([-0.25, 9.75, -0.25, 4.75])


# --------------------------------------------------------------------------- fifth session (issue 27's mutation run)
# Written for survivors of the run of 18 December 15:37 (d103116), each checked against its mutants in the kept copy:
# both plots' styles, labels and sizes, the real _save (its resolution, the legend kept, the figure closed), the
# detections table's header, the writer's and the clean-up's one-sentence errors, and format_summary's edges.

from viper_sim.errors import OutputError  # noqa: E402


def _rgba(c):
    from matplotlib.colors import to_rgba
    return to_rgba(c)


def _rows():
    return [{"trajectory_length_m": 4.0, "true_trajectory_length_m": 4.5, "believed_cleared_rate": 0.2,
             "true_cleared_rate": 0.15, "false_clear_cells": 0},
            {"trajectory_length_m": 9.0, "true_trajectory_length_m": 8.0, "believed_cleared_rate": 0.5,
             "true_cleared_rate": 0.4, "false_clear_cells": 3}]


def test_the_cleared_plot_s_style_and_labels(saved, tmp_path):
    rep.plot_cleared(_rows(), (0.05, 0.04), tmp_path / "p.png", "the title")
    fig = saved[0]
    assert tuple(fig.get_size_inches()) == (6.0, 4.0)
    ax = fig.axes[0]
    believed, true, marks = ax.lines
    assert (believed.get_linestyle(), believed.get_marker(), believed.get_markersize()) == ("-", "o", 2.5)
    assert _rgba(believed.get_color()) == _rgba("C0") and _rgba(true.get_color()) == _rgba("C3")
    assert true.get_linestyle() == "--"
    assert marks.get_marker() == "x" and _rgba(marks.get_color()) == _rgba("k")
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "believed (estimated positions)", "true (true positions)", "false clearance at this step"]
    assert ax.get_legend()._loc == 4 and ax.get_legend().get_texts()[0].get_fontsize() == 8
    assert ax.get_xlabel() == "trajectory length (m, sum of the longest move per step)"
    assert ax.get_ylabel() == "cleared (% of free space)"
    assert ax.get_ylim() == (0.0, 102.0)
    assert ax.get_title() == "the title" and ax.title.get_fontsize() == 10


def _map_case():
    from viper_sim.maps.occupancy import OccupancyMap
    free = np.ones((10, 20), bool)
    free[0, :] = False
    occ = OccupancyMap.from_free(free, cell_size=0.5)  # 10 x 5 m
    anyf = np.zeros((10, 20), bool)
    anyf[2:4, 3:8] = True
    last = np.zeros((10, 20), bool)
    last[2, 3:5] = True
    pt = np.array([[1.0, 1.0], [3.0, 2.0], [4.0, 3.5]])
    evaders = [{"x": 2.5, "y": 1.5}, {"x": 6.0, "y": 4.0}]
    return occ, pt, anyf, last, evaders


def test_the_map_plot_s_layers_paths_markers_and_keys(saved):
    import matplotlib as mpl
    from cycler import cycler

    from viper_sim.missions.report import agent_colour
    occ, pt, anyf, last, evaders = _map_case()
    # a style whose colour cycle is not the agents' (tab10) colours: every agent line must carry its own colour
    with mpl.rc_context({"axes.prop_cycle": cycler(color=["#123456"])}):
        rep.plot_map(occ, [pt], [pt + 0.1], anyf, None, "t", evaders=evaders, false_last=last, arena_scale=0.1)
    fig = saved[0]
    assert tuple(fig.get_size_inches()) == pytest.approx((6.2, 6.2 * 5.0 / 10.0 + 0.4))
    ax = fig.axes[0]
    walls, any_layer, last_layer = ax.images
    assert walls.origin == "lower" and any_layer.origin == "lower"
    assert any_layer.get_interpolation() == "nearest" and last_layer.get_interpolation() == "nearest"
    np.testing.assert_allclose(last_layer.get_array()[2, 3], (0.85, 0.0, 0.85, 0.9))
    np.testing.assert_allclose(any_layer.get_array()[3, 3], (1.0, 0.55, 1.0, 0.6))
    col = _rgba(tuple(np.asarray(agent_colour(0)) / 255.0))
    solid, dashed, start, end, *stars = ax.lines
    assert solid.get_linestyle() == "-" and _rgba(solid.get_color()) == col and solid.get_linewidth() == 1.5
    assert dashed.get_linestyle() == "--" and _rgba(dashed.get_color()) == col and dashed.get_linewidth() == 1.0
    assert (start.get_marker(), start.get_markersize(), _rgba(start.get_color())) == ("o", 6.0, col)
    assert _rgba(start.get_markeredgecolor()) == _rgba("k")
    assert (list(start.get_xdata()), list(start.get_ydata())) == ([1.0], [1.0])
    assert (end.get_marker(), end.get_markersize(), _rgba(end.get_color())) == ("s", 6.0, col)
    assert (list(end.get_xdata()), list(end.get_ydata())) == ([4.0], [3.5])
    assert len(stars) == 2
    for star, d in zip(stars, evaders):
        assert (list(star.get_xdata()), list(star.get_ydata())) == ([d["x"]], [d["y"]])
        assert star.get_marker() == "*" and star.get_markersize() == 13 and _rgba(star.get_color()) == _rgba("gold")
        assert _rgba(star.get_markeredgecolor()) == _rgba("k")
    leg = ax.get_legend()
    handles = {t.get_text(): h for t, h in zip(leg.get_texts(), leg.legend_handles)}
    assert list(handles)[:3] == ["wall", "false clearance (believed cleared, truly not) at any step: 10 cells, "
                                 "2 m\u00b2 (map)", "false clearance at the last step: 2 cells, 0 m\u00b2 (map)"]
    assert _rgba(handles["wall"].get_facecolor()) == _rgba("0.25")
    assert handles["false clearance at the last step: 2 cells, 0 m\u00b2 (map)"].get_facecolor() == \
        pytest.approx((0.85, 0.0, 0.85, 0.9))
    assert handles["estimated path"].get_linestyle() == "--"
    assert handles["start"].get_marker() == "o" and _rgba(handles["start"].get_markerfacecolor()) == _rgba("0.6")
    assert handles["end"].get_marker() == "s" and _rgba(handles["end"].get_markerfacecolor()) == _rgba("0.6")
    ev = handles["evader, where it was detected"]
    assert (ev.get_marker(), ev.get_markersize()) == ("*", 12) and _rgba(ev.get_markeredgecolor()) == _rgba("k")
    assert leg.get_texts()[0].get_fontsize() == 7 and leg._loc == 9  # upper center, below the axes
    anchor = leg.get_bbox_to_anchor().transformed(ax.transAxes.inverted())
    assert (anchor.x0, anchor.y0) == pytest.approx((0.5, -0.1))
    assert ax.get_xlabel() == "x (m, map); arena m = map m x 0.1" and ax.get_ylabel() == "y (m, map)"


def test_a_saved_plot_is_100_dpi_keeps_its_legend_and_is_closed(tmp_path):
    import matplotlib.pyplot as plt
    occ, pt, anyf, last, evaders = _map_case()
    before = plt.get_fignums()
    out = rep.plot_map(occ, [pt], [pt + 0.1], anyf, tmp_path / "map.png", "t", evaders=evaders, false_last=last)
    data = out.read_bytes()
    at = data.index(b"pHYs")
    assert int.from_bytes(data[at + 4:at + 8], "big") == round(100 / 0.0254)  # pixels per metre at 100 dpi
    height = int.from_bytes(data[20:24], "big")
    assert height > (6.2 * 5.0 / 10.0 + 0.4) * 100  # the legend below the axes is inside the picture: tight box
    assert plt.get_fignums() == before  # the plot's own figure closed


def test_the_detections_table_header(tmp_path):
    w = rep.ReportWriter(tmp_path / "out", {"name": "m"})
    p = w.write_detections([{"evader": 0, "kind": "random_walk", "step": 4, "x": 1.5, "y": 2.0, "nearest_agent": 1}])
    assert p.read_text().splitlines()[0] == "evader,kind,step,x,y,nearest_agent"


def test_a_report_folder_that_cannot_be_made_is_one_sentence(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError) as e:
        rep.ReportWriter(tmp_path / "file" / "out", {"name": "m"})
    assert str(e.value).startswith(f"{tmp_path / 'file' / 'out'}: cannot write there (")


def test_a_stale_report_file_that_cannot_be_removed_is_named(tmp_path, monkeypatch):
    (tmp_path / rep.SUMMARY).write_text("{}")
    real = type(tmp_path).unlink

    def refuse(self, *a, **k):
        if self.name == rep.SUMMARY:
            raise PermissionError(13, "Permission denied")
        return real(self, *a, **k)

    monkeypatch.setattr(type(tmp_path), "unlink", refuse)
    with pytest.raises(OutputError) as e:
        rep.remove_stale_report(tmp_path)
    assert str(e.value).startswith(f"{tmp_path / rep.SUMMARY}: cannot write there (")


def test_format_summary_of_a_complete_summary_and_its_lists():
    assert rep.format_summary(_full()).startswith("mission m:")  # no "complete" key: complete
    s = _full(evaders=3, detections=[{"evader": 0, "kind": "random_walk", "step": 4, "nearest_agent": 1},
                                     {"evader": 2, "kind": "static", "step": 7, "nearest_agent": 0}],
              timing_s={"planning": 1.25})
    text = rep.format_summary(s)
    assert ("  evaders: 2 of 3 detected; #0 (random_walk) at step 4 near agent 1; #2 (static) at step 7 near "
            "agent 0") in text
    assert text.splitlines()[-1] == "  wall time 0.0 s: planning 1.2"  # no total recorded: 0
