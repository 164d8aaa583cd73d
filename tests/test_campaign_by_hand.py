"""Campaign statistics by hand: the Wilson score interval against the published formula (written out here,
with z from the normal quantile) and textbook figures, one run's record from its summary (the paper's length:
a run that did not truly succeed counts as the budget, a believed-only success included), a combination's
counts from hand-made records, the paired comparison, the plan's combinations, overrides and refusals."""

from __future__ import annotations

import json
import math
import re
from statistics import NormalDist

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.missions.campaign import (
    RUN_DEFAULTS,
    Z95,
    CampaignPlan,
    _outcome,
    combination_stats,
    finished_summary,
    format_campaign,
    paired_comparison,
    parse_seeds,
    read_campaign_file,
    run_folder,
    run_record,
    wilson_interval,
)


def wilson(k, n, z):
    """Wilson (1927): (p + z^2/2n +- z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)."""
    p = k / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


def test_z_is_the_97_5_percent_normal_quantile():
    assert Z95 == pytest.approx(NormalDist().inv_cdf(0.975), abs=1e-12)


@pytest.mark.parametrize("k, n", [(1, 1), (0, 1), (1, 2), (2, 7), (3, 10), (7, 10), (13, 20), (49, 50), (1, 50),
                                  (25, 100), (99, 100)])
def test_wilson_interval_is_the_published_formula(k, n):
    lo, hi = wilson(k, n, NormalDist().inv_cdf(0.975))
    got = wilson_interval(k, n)
    assert got[0] == pytest.approx(0.0 if k == 0 else lo, abs=1e-12)
    assert got[1] == pytest.approx(1.0 if k == n else hi, abs=1e-12)
    assert 0.0 <= got[0] <= k / n <= got[1] <= 1.0


def test_wilson_textbook_figures_and_ends():
    # Newcombe (1998), Table I: 0/10 -> (0, 0.2775); 10/10 -> (0.7225, 1); 81/263 -> (0.2553, 0.3662)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi < 1.0
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo > 0.0
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    # a wider z gives a wider interval
    assert wilson_interval(3, 10, z=2.576)[0] < wilson_interval(3, 10)[0]
    assert wilson_interval(3, 10, z=2.576)[1] > wilson_interval(3, 10)[1]


def _summary(**over):
    s = {"success": False, "true_success": False, "end": "steps", "believed_cleared_rate": 0.75,
         "true_cleared_rate": 0.5, "false_clearance_steps": [3, 4, 8], "trajectory_length_m": 120.0, "steps": 16,
         "timing_s": {"planning": 4.0, "total": 30.0},
         "drift": {"final_error_m_mean": 0.04}, "k_sigma_bound_failures": {"agent_steps": 5, "of_agent_steps": 48}}
    s.update(over)
    return s


def test_a_run_that_did_not_truly_succeed_counts_as_the_length_budget():
    assert run_record(_summary(), 0, 0, "f", 900.0)["length_counted_m"] == 900.0
    # believed success only (the planner's world cleared, the truth not): still the budget
    assert run_record(_summary(success=True), 0, 0, "f", 900.0)["length_counted_m"] == 900.0
    r = run_record(_summary(success=True, true_success=True, end="success"), 2, 7, "runs/c02/seed-0007", 900.0)
    assert r["length_counted_m"] == 120.0 and r["trajectory_length_m"] == 120.0
    assert (r["combo"], r["seed"], r["folder"], r["success"], r["true_success"], r["end"]) == (
        2, 7, "runs/c02/seed-0007", True, True, "success")


def test_a_run_record_holds_its_summary_s_figures():
    r = run_record(_summary(), 1, 3, "f", 900.0)
    assert r["false_clearance_steps"] == 3   # steps with false clearance, counted
    assert r["believed_cleared_rate"] == 0.75 and r["true_cleared_rate"] == 0.5
    assert r["final_position_error_m"] == 0.04 and r["steps"] == 16
    assert r["decision_s"] == pytest.approx(4.0 / 16) and r["wall_s"] == 30.0
    assert r["bound_failure_agent_steps"] == 5 and r["agent_steps"] == 48
    none = run_record(_summary(drift=None, k_sigma_bound_failures=None, false_clearance_steps=[], steps=0,
                               timing_s={"planning": 2.0}), 0, 0, "f", 1.0)
    assert none["final_position_error_m"] is None and none["bound_failure_agent_steps"] is None
    assert none["agent_steps"] is None and none["false_clearance_steps"] == 0
    assert none["decision_s"] == 2.0 and none["wall_s"] == 0.0   # no steps: the planning time as it is


def _r(ok, bel=None, end="steps", fc=0, length=50.0, counted=None, steps=10, err=None, bound=None, of=None,
       tcr=0.5, bcr=0.6, wall=2.0, dec=0.1):
    return {"true_success": ok, "success": ok if bel is None else bel, "end": end, "false_clearance_steps": fc,
            "trajectory_length_m": length, "length_counted_m": length if counted is None else counted,
            "steps": steps, "final_position_error_m": err, "bound_failure_agent_steps": bound, "agent_steps": of,
            "true_cleared_rate": tcr, "believed_cleared_rate": bcr, "wall_s": wall, "decision_s": dec}


def test_a_combination_s_table_row_counts_its_records():
    info = {"index": 4, "label": "x=1", "values": {"x": 1}, "fidelity": "mujoco+flow", "length_budget_m": 500.0}
    records = [_r(True, end="success", length=80.0, steps=8, err=0.02, bound=1, of=24, tcr=1.0, bcr=1.0),
               _r(False, bel=True, end="success", fc=2, length=90.0, counted=500.0, err=0.06, bound=3, of=36,
                  tcr=0.9, bcr=1.0),
               _r(False, end="length", fc=1, length=510.0, counted=500.0, steps=30, tcr=0.4, bcr=0.5),
               _r(False, end="crash", length=20.0, counted=500.0, steps=2, err=None, tcr=0.1, bcr=0.1)]
    c = combination_stats(records, info, expected=5)
    assert (c["index"], c["label"], c["fidelity"], c["runs"], c["runs_expected"]) == (4, "x=1", "mujoco+flow", 4, 5)
    assert c["true_successes"] == 1 and c["true_success_rate"] == 0.25
    assert c["true_success_ci95"] == pytest.approx(list(wilson(1, 4, Z95)))
    assert c["believed_successes"] == 2 and c["believed_success_rate"] == 0.5 and c["believed_not_true"] == 1
    assert c["mean_true_cleared_rate"] == pytest.approx((1.0 + 0.9 + 0.4 + 0.1) / 4)
    assert c["mean_believed_cleared_rate"] == pytest.approx((1.0 + 1.0 + 0.5 + 0.1) / 4)
    assert c["runs_with_false_clearance"] == 2 and c["false_clearance_share"] == 0.5
    assert c["mean_false_clearance_steps"] == pytest.approx(3 / 4)
    assert c["mean_final_position_error_m"] == pytest.approx(0.04)   # the runs without an estimate left out
    assert c["mean_length_m"] == pytest.approx((80.0 + 3 * 500.0) / 4)   # the paper's way
    assert c["mean_length_reached_m"] == pytest.approx((80.0 + 90.0 + 510.0 + 20.0) / 4)
    assert c["length_budget_m"] == 500.0
    assert c["mean_steps"] == pytest.approx((8 + 10 + 30 + 2) / 4)
    # agent-steps over all runs that measured it: (1 + 3) / (24 + 36), not the mean of 1/24 and 3/36
    assert c["k_sigma_bound_failure_share"] == pytest.approx(4 / 60)
    assert c["ends"] == {"crash": 1, "length": 1, "success": 2}
    assert c["mean_wall_s"] == 2.0 and c["wall_s_total"] == 8.0 and c["mean_decision_s"] == pytest.approx(0.1)


def test_a_combination_with_no_finished_runs_has_no_rates():
    c = combination_stats([], {"index": 0, "label": "-", "values": {}, "fidelity": "ideal", "length_budget_m": 1.0},
                          expected=3)
    assert c["runs"] == 0 and c["true_success_rate"] is None and c["true_success_ci95"] is None
    assert c["believed_success_rate"] is None and c["false_clearance_share"] is None
    assert c["mean_length_m"] is None and c["k_sigma_bound_failure_share"] is None and c["ends"] == {}
    assert c["wall_s_total"] == 0.0


def test_the_paired_comparison_reports_changes_against_the_baseline_twin():
    combos = [{"index": 0, "label": "nominal", "values": {"sensing.clearing": "nominal"}},
              {"index": 1, "label": "conservative", "values": {"sensing.clearing": "conservative"}},
              {"index": 2, "label": "other", "values": {"team.size": 3}}]
    rec = [dict(_r(True, length=100.0, steps=10, fc=1), combo=0, seed=0),
           dict(_r(False, length=100.0, counted=400.0, steps=20, fc=1), combo=0, seed=1),
           dict(_r(True, length=150.0, steps=12, fc=0), combo=1, seed=0),
           dict(_r(True, length=250.0, steps=30, fc=0), combo=1, seed=1),
           dict(_r(True, length=1.0), combo=1, seed=9)]   # a seed the baseline did not run: left out
    (g,) = paired_comparison(combos, rec, "sensing.clearing", "nominal")
    assert (g["baseline"], g["combination"], g["seeds"]) == ("nominal", "conservative", 2)
    assert g["baseline_true_success_rate"] == 0.5 and g["true_success_rate"] == 1.0
    assert g["true_success_drop"] == -0.5 and g["seeds_lost"] == [] and g["seeds_gained"] == [1]
    # lengths the paper's way: baseline (100 + 400) / 2 = 250, this one (150 + 250) / 2 = 200
    assert g["mean_length_change_m"] == pytest.approx(-50.0)
    assert g["mean_length_change_pct"] == pytest.approx(-20.0)
    assert g["mean_steps_change"] == pytest.approx(((12 - 10) + (30 - 20)) / 2)
    assert g["false_clearance_share"] == 0.0 and g["baseline_false_clearance_share"] == 1.0
    assert paired_comparison(combos, rec, "flight.fidelity", "ideal") == []


def test_outcomes_of_runs():
    assert _outcome({"true_success": True, "success": True, "end": "success"}) == "true success"
    assert _outcome({"true_success": False, "success": True, "end": "success"}) == "believed only"
    for end in ("length", "steps", "crash"):
        assert _outcome({"true_success": False, "success": False, "end": end}) == end
    for end in ("timeout", "refused", "link_lost", "other"):
        assert _outcome({"true_success": False, "success": False, "end": end}) == "other"


# --------------------------------------------------------------------------- the plan


@pytest.fixture
def mission(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("name: m\n")
    return p


def test_combinations_cross_listed_with_vary_the_first_key_slowest(mission):
    plan = CampaignPlan.build(mission, [0, 1], [("a", [1, 2]), ("b", ["x", "y", "z"])])
    assert plan.combinations() == [{"a": 1, "b": "x"}, {"a": 1, "b": "y"}, {"a": 1, "b": "z"},
                                   {"a": 2, "b": "x"}, {"a": 2, "b": "y"}, {"a": 2, "b": "z"}]
    listed = CampaignPlan.build(mission, [0], [("b", [1, 2])], listed=[{"c": 0}, {"c": 5, "d": True}])
    assert listed.combinations() == [{"c": 0, "b": 1}, {"c": 0, "b": 2}, {"c": 5, "d": True, "b": 1},
                                     {"c": 5, "d": True, "b": 2}]
    assert CampaignPlan.build(mission, [3]).combinations() == [{}]


def test_a_run_s_overrides_defaults_then_sets_then_combination_then_its_seed(mission):
    plan = CampaignPlan.build(mission, [5], [("team.size", [2])], sets={"outputs.gif_2d": True, "team.size": 9},
                              seed_keys=("seed", "map.seed"))
    o = plan.overrides({"team.size": 2}, 5)
    assert o == {"outputs.gif_2d": True, "outputs.video_3d": False, "team.size": 2, "seed": 5, "map.seed": 5}
    assert RUN_DEFAULTS == {"outputs.gif_2d": False, "outputs.video_3d": False}
    back = CampaignPlan.from_dict(json.loads(json.dumps(plan.to_dict())))
    assert back == plan


def test_plans_that_cannot_be_run_are_refused(mission, tmp_path):
    with pytest.raises(ConfigError, match="mission file .* does not exist"):
        CampaignPlan.build(tmp_path / "none.yaml", [0])
    for seeds in ([], [-1], [1, 1]):
        with pytest.raises(ConfigError, match="expected at least one, none negative, none twice"):
            CampaignPlan.build(mission, seeds)
    with pytest.raises(ConfigError, match=r"the varied keys name one twice \(a, a\)"):
        CampaignPlan.build(mission, [0], [("a", [1]), ("a", [2])])
    with pytest.raises(ConfigError, match="a is both in the listed combinations and varied"):
        CampaignPlan.build(mission, [0], [("a", [1])], listed=[{"a": 2}])
    for kw in ({"vary": [("seed", [1])]}, {"sets": {"seed": 3}}, {"listed": [{"seed": 1}]}):
        with pytest.raises(ConfigError, match="seed takes the run's seed; it cannot be varied or set"):
            CampaignPlan.build(mission, [0], **kw)


@pytest.mark.parametrize("text, seeds", [("0:3", [0, 1, 2]), ("4:6", [4, 5]), ("7", [7]), (" 2, 4 ,9", [2, 4, 9]),
                                         ("0:1", [0])])
def test_seeds(text, seeds):
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("bad", ["3:3", "", "a:b", "1,-2", "2,2"])
def test_bad_seeds(bad):
    with pytest.raises(ConfigError, match="seeds '"):
        parse_seeds(bad)


def test_run_folders_and_finished_summaries(tmp_path):
    assert run_folder(tmp_path, 3, 7) == tmp_path / "runs" / "c03" / "seed-0007"
    assert run_folder(tmp_path, 12, 12345) == tmp_path / "runs" / "c12" / "seed-12345"
    f = tmp_path / "r"
    f.mkdir()
    assert finished_summary(f) is None
    for text in ("{bad", "[1]", json.dumps({"complete": False, "true_success": True}),
                 json.dumps({"complete": True})):
        (f / "summary.json").write_text(text)
        assert finished_summary(f) is None
    (f / "summary.json").write_text(json.dumps({"complete": True, "true_success": False}))
    assert finished_summary(f) == {"complete": True, "true_success": False}


def test_campaign_files(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("campaign:\n  mission: sub/m.yaml\n  seeds: [3, 5]\n  vary: {team.size: [2, 3]}\n"
                 "  set: {limits.max_steps: 5}\n  workers: 2\n")
    c = read_campaign_file(p)
    assert c["mission"] == tmp_path / "sub" / "m.yaml" and c["seeds"] == [3, 5]
    assert c["vary"] == [("team.size", [2, 3])] and c["sets"] == {"limits.max_steps": 5} and c["workers"] == 2
    assert c["listed"] == [] and c["seed_keys"] == ("seed",)
    p.write_text("campaign:\n  mission: m.yaml\n")
    assert read_campaign_file(p)["seeds"] == list(range(10)) and read_campaign_file(p)["workers"] == 1
    p.write_text("name: just a mission\n")
    assert read_campaign_file(p) is None
    for body, words in (("campaign:\n  mission: m.yaml\n  color: red\n", "unknown: color"),
                        ("campaign:\n  seeds: 0:3\n", "campaign must be a mapping with mission"),
                        ("campaign:\n  mission: m.yaml\n  workers: 0\n", "campaign.workers = 0; expected an integer"),
                        ("campaign:\n  mission: m.yaml\n  vary: {a: []}\n", "campaign.vary must map each key"),
                        ("campaign:\n  mission: m.yaml\n  combinations: [1]\n", "campaign.combinations must be")):
        p.write_text(body)
        with pytest.raises(ConfigError, match=words):
            read_campaign_file(p)


def test_the_table_line_of_a_combination():
    info = {"index": 0, "label": "flight.fidelity=ideal", "values": {"flight.fidelity": "ideal"},
            "fidelity": "ideal", "length_budget_m": 500.0}
    c = combination_stats([_r(True, end="success", length=80.0), _r(False, counted=500.0)], info, 2)
    result = {"plan": {"mission": "/x/m.yaml", "seeds": [0, 1]}, "combinations": [c], "runs_done": 2,
              "runs_total": 2, "complete": True, "sim_to_real_gap": [], "clearing_comparison": []}
    lines = format_campaign(result).splitlines()
    assert lines[0] == "campaign of m.yaml: 1 combination(s) x 2 seed(s) (2/2 runs done)"
    lo, hi = wilson(1, 2, Z95)
    row = next(line for line in lines if line.endswith("(2/2 runs)"))
    assert f"50.0 [{100 * lo:.1f}, {100 * hi:.1f}]" in row
    assert f"{(80.0 + 500.0) / 2:.1f}" in row


def test_check_plan_gives_each_combination_its_label_fidelity_and_length_budget(tmp_path):
    from viper_sim.missions.campaign import check_plan

    p = tmp_path / "tiny.yaml"
    p.write_text("name: tiny\nmap: {seed: 0, tiles: 8, sensor_range_m: 8.0}\nteam: {size: 2}\nplanner: greedy\n")
    plan = CampaignPlan.build(p, [0, 1], [("limits.max_length_m", [None, 250.0]), ("sensors.noise", [False])])
    infos = check_plan(plan)
    assert [i["index"] for i in infos] == [0, 1]
    # no budget: the documented 1000 m of a map up to 100 m; YAML's off (false) labelled as the choice it set
    assert [i["length_budget_m"] for i in infos] == [1000.0, 250.0]
    assert [i["label"] for i in infos] == ["limits.max_length_m=null sensors.noise=off",
                                           "limits.max_length_m=250.0 sensors.noise=off"]
    assert all(i["fidelity"] == "ideal" for i in infos)
    # a map over 100 m: the documented 3000 m budget
    from viper_sim.maps.io import save_map
    from viper_sim.maps.occupancy import OccupancyMap

    free = np.zeros((20, 260), bool)
    free[1:-1, 1:-1] = True
    save_map(OccupancyMap.from_free(free, cell_size=0.4), tmp_path / "long.npy")   # 104 m x 8 m
    long = tmp_path / "long.yaml"
    long.write_text("name: long\nmap: {file: long.npy, sensor_range_m: 8.0}\nteam: {size: 1}\nplanner: greedy\n")
    assert [i["length_budget_m"] for i in check_plan(CampaignPlan.build(long, [0]))] == [3000.0]
    bad = CampaignPlan.build(p, [0], [("team.size", [2, 0])])
    with pytest.raises(ConfigError, match=r"^campaign combination 1 \(team\.size=0\): tiny\.yaml: --set team\.size=0"):
        check_plan(bad)


# --------------------------------------------------------------------------- the sixth session (issue 27: the
# survivors of campaign.py's mutation run): the worker's own death signal, the lock, a run task in this process,
# the progress clock, the outcome plot's data and layout, refusals naming what they read


def test_parse_vary_names_the_key_of_a_value_that_is_not_yaml():
    from viper_sim.missions.campaign import parse_vary

    with pytest.raises(ConfigError, match=r"^vary team\.size '\[1': the value is not valid YAML\.$"):
        parse_vary("team.size=[1,2")


def test_a_missing_campaign_file_is_named_as_a_campaign_or_mission_file(tmp_path):
    with pytest.raises(ConfigError, match=r"none\.yaml: no such campaign or mission file\.$"):
        read_campaign_file(tmp_path / "none.yaml")


def test_the_progress_clock_minutes_below_an_hour_hours_from_it():
    from viper_sim.missions.campaign import _fmt_s

    assert [_fmt_s(x) for x in (0, 59.4, 59.6, 120, 3599.4)] == ["0m00s", "0m59s", "1m00s", "2m00s", "59m59s"]
    assert [_fmt_s(x) for x in (3600, 3659, 3660, 7199, 10800, 90061)] == ["1h00m", "1h00m", "1h01m", "1h59m",
                                                                          "3h00m", "25h01m"]


def test_a_local_worker_asks_linux_to_kill_it_with_its_campaign():
    import ctypes
    import signal
    import sys

    from viper_sim.missions.campaign import _die_with_parent

    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    got = ctypes.c_int(-1)
    try:
        _die_with_parent()
        assert libc.prctl(2, ctypes.byref(got)) == 0   # PR_GET_PDEATHSIG
    finally:
        libc.prctl(1, 0)   # this test process must not die with its parent
    assert got.value == int(signal.SIGKILL)


def test_pid_alive_for_this_process_and_not_for_a_finished_child():
    import os
    import subprocess
    import sys

    from viper_sim.missions.campaign import _pid_alive

    assert _pid_alive(os.getpid()) is True   # asked with signal 0: nothing is sent
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert _pid_alive(child.pid) is False


def test_the_lock_holds_this_pid_and_refuses_a_live_other_campaign(tmp_path):
    import os
    import subprocess
    import sys

    from viper_sim.missions.campaign import LOCK, _take_lock

    lock = _take_lock(tmp_path)
    assert lock == tmp_path / LOCK and json.loads(lock.read_text()) == {"pid": os.getpid()}
    assert _take_lock(tmp_path) == lock   # its own lock: taken again
    # alive and not this process: a child of this test's own, never the parent (a bug that signalled the pid
    # named in the lock would then hit pytest's parent: under mutation testing it killed the whole run)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        other = child.pid
        lock.write_text(json.dumps({"pid": other}))
        with pytest.raises(ConfigError, match=rf"another campaign \(pid {other}\) is running in this folder"):
            _take_lock(tmp_path)
    finally:
        child.kill()
        child.wait()
    for stale in ("{bad", json.dumps({"no": 1}), json.dumps({"pid": "x"})):   # unreadable: taken over
        lock.write_text(stale)
        assert json.loads(_take_lock(tmp_path).read_text()) == {"pid": os.getpid()}


def test_only_an_interrupted_mission_stops_the_campaign():
    from types import SimpleNamespace

    from viper_sim.missions.campaign import _stop_if_interrupted

    with pytest.raises(KeyboardInterrupt):
        _stop_if_interrupted(SimpleNamespace(summary={"end": "interrupted"}))
    for end in ("success", "steps", "crash", None):
        _stop_if_interrupted(SimpleNamespace(summary={"end": end}))


TINY_RUN = "name: tiny\nseed: 0\nmap: {seed: 0, tiles: 8, sensor_range_m: 8.0}\nteam: {size: 2}\nplanner: greedy\n" \
           "limits: {max_steps: 2}\noutputs: {plots: false, gif_2d: false}\n"


def test_a_run_task_in_the_campaign_s_own_process_keeps_its_death_signal_alone(tmp_path, monkeypatch):
    from viper_sim.missions import campaign as campaign_module

    called = []
    monkeypatch.setattr(campaign_module, "_die_with_parent", lambda: called.append(1))
    p = tmp_path / "tiny.yaml"
    p.write_text(TINY_RUN)
    task = {"mission": str(p), "overrides": {}, "folder": str(tmp_path / "local"), "combo": 3, "seed": 0,
            "ship": False, "local": True}
    res = campaign_module.run_campaign_task(task)
    assert called == []   # not a worker process: only a worker asks to die with its parent
    assert set(res) == {"combo", "seed", "wall_s"} and (res["combo"], res["seed"]) == (3, 0) and res["wall_s"] > 0
    assert finished_summary(tmp_path / "local")["steps"] == 2
    shipped = campaign_module.run_campaign_task(dict(task, ship=True, local=False, folder=str(tmp_path / "no")))
    assert set(shipped) == {"combo", "seed", "wall_s", "files"} and shipped["wall_s"] > 0
    assert json.loads(shipped["files"]["summary.json"])["steps"] == 2 and not (tmp_path / "no").exists()


def test_the_outcome_plot_stacks_each_combination_s_shares_and_scatters_its_cleared_rates(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from viper_sim.missions.campaign import plot_outcomes

    figs = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    runs = ([{"combo": 0, "true_success": True, "success": True, "end": "success", "true_cleared_rate": 1.0}] * 2
            + [{"combo": 0, "true_success": False, "success": True, "end": "success", "true_cleared_rate": 0.9},
               {"combo": 0, "true_success": False, "success": False, "end": "crash", "true_cleared_rate": 0.25}]
            + [{"combo": 1, "true_success": False, "success": False, "end": "steps", "true_cleared_rate": 0.5}])
    combos = [{"index": 0, "label": "a=1", "runs": 4}, {"index": 1, "label": "a=2", "runs": 1},
              {"index": 2, "label": "a=3", "runs": 0}]
    plot_outcomes({"combinations": combos, "runs": runs}, tmp_path / "o.png")
    assert (tmp_path / "o.png").stat().st_size > 0
    (fig,) = figs
    try:
        assert tuple(fig.get_size_inches()) == pytest.approx((11, 0.6 * 3 + 2.2))
        ax, bx = fig.axes
        # bars: per outcome (in OUTCOMES' order) one bar per combination, each starting where the last ended
        names = ["true success", "believed only", "length", "steps", "crash", "other"]
        want = {0: [0.5, 0.25, 0.0, 0.0, 0.25, 0.0], 1: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0], 2: [0.0] * 6}
        bars = ax.patches
        assert len(bars) == 6 * 3
        for k, name in enumerate(names):
            for c in range(3):
                bar = bars[3 * k + c]
                assert bar.get_width() == pytest.approx(want[c][k])
                assert bar.get_x() == pytest.approx(sum(want[c][:k]))
        assert ax.get_xlim() == (0.0, 1.0) and ax.get_xlabel() == "share of runs"
        assert [t.get_text() for t in ax.get_yticklabels()] == ["0: a=1", "1: a=2", "2: a=3"]
        leg = ax.get_legend()
        assert [t.get_text() for t in leg.get_texts()] == names and leg.get_texts()[0].get_fontsize() == 7
        anchor = leg.get_bbox_to_anchor().transformed(ax.transAxes.inverted())
        assert (anchor.x0, anchor.y0, anchor.width, anchor.height) == pytest.approx((0.5, 1.0, 0.0, 0.0))
        # the true cleared rate of every run, spread +-0.2 about its combination's row
        (pts0, pts1, pts2) = [c.get_offsets() for c in bx.collections]
        assert np.allclose(pts0, [[1.0, -0.2], [1.0, -0.2 + 0.4 / 3], [0.9, 0.2 - 0.4 / 3], [0.25, 0.2]])
        assert np.allclose(pts1, [[0.5, 0.8]]) and len(pts2) == 0
        assert bx.get_xlim() == (0.0, 1.02) and bx.get_xlabel() == "true cleared rate at the end"
        # the left panel three fifths of the width, the right two
        assert ax.get_position().width / bx.get_position().width == pytest.approx(1.5, rel=1e-6)
    finally:
        real_close(fig)


class TickingClock:
    """time for campaign.py alone: perf_counter ticks one second per reading, from a large start."""

    def __init__(self, start=1e6):
        self.now = start

    def perf_counter(self):
        self.now += 1.0
        return self.now


def test_the_progress_lines_count_the_runs_draw_the_bar_and_reach_an_eta_of_zero(tmp_path, monkeypatch):
    import re

    from viper_sim.missions import campaign as campaign_module

    monkeypatch.setattr(campaign_module, "time", TickingClock())
    p = tmp_path / "tiny.yaml"
    p.write_text(TINY_RUN)
    out = tmp_path / "c"
    lines = []
    plan = CampaignPlan.build(p, [0, 1], [("team.size", [1, 2])])
    result = campaign_module.Campaign(plan, out, workers=1, progress=True, log=lines.append).run()
    assert lines[0] == "[campaign] 2 combination(s) x 2 seed(s) = 4 runs; 0 already finished, 4 to run on 1 worker(s)"
    pattern = re.compile(r"^\[campaign\] \[(#*) *\] (\d)/(\d) runs \| (\d+) runs/h \| ETA (\d+m\d\ds) \| "
                         r"c(\d\d) seed (\d): (.*)$")
    got = [pattern.match(line).groups() for line in lines[1:]]
    # seed by seed, each combination of a seed before the next seed; the bar is 24 wide at the end
    assert [(len(g[0]), int(g[1]), int(g[2]), int(g[5]), int(g[6])) for g in got] == [
        (6, 1, 4, 0, 0), (12, 2, 4, 1, 0), (18, 3, 4, 0, 1), (24, 4, 4, 1, 1)]
    # two steps clear neither the 1- nor the 2-agent team's map: each run says how it ended
    assert [g[7] for g in got] == ["fail (steps)"] * 4
    # the clock ticks: the rate is runs done over the time so far, and the ETA the mean time of a run times the
    # runs left, 0 at the last
    for k, g in enumerate(got, start=1):
        el = 3600 * k / int(g[3])
        mins, secs = re.match(r"(\d+)m(\d\d)s", g[4]).groups()
        assert 60 * int(mins) + int(secs) == pytest.approx(el / k * (4 - k), abs=1)
    assert got[-1][4] == "0m00s"
    assert 0 < result["wall_s_this_session"] < 1000   # clock ticks, not the clock's reading
    # resumed with one more seed: the 4 finished runs are counted first
    lines.clear()
    plan = CampaignPlan.build(p, [0, 1, 2], [("team.size", [1, 2])])
    result = campaign_module.Campaign(plan, out, workers=1, progress=True, log=lines.append).run()
    assert lines[0] == "[campaign] 2 combination(s) x 3 seed(s) = 6 runs; 4 already finished, 2 to run on 1 worker(s)"
    got = [pattern.match(line).groups() for line in lines[1:]]
    assert [(len(g[0]), int(g[1]), int(g[2]), int(g[5]), int(g[6])) for g in got] == [(20, 5, 6, 0, 2),
                                                                                    (24, 6, 6, 1, 2)]
    assert result["complete"] and result["runs_done"] == 6


def test_the_tasks_handed_to_the_dispatcher_name_their_run_and_where_it_runs(tmp_path, monkeypatch):
    import viper_sim.evaluation.harness as harness
    from viper_sim.missions import campaign as campaign_module

    handed = []

    def local(tasks, workers, on_result, fn=None):
        handed.append(("local", workers, [dict(t) for t in tasks]))
        for t in tasks:
            on_result(fn(t))

    def ray(tasks, address, on_result, ray_module=None, fn=None):
        handed.append(("ray", address, [dict(t) for t in tasks]))
        for t in tasks:
            on_result(fn(t))

    monkeypatch.setattr(harness, "dispatch_local", local)
    monkeypatch.setattr(harness, "dispatch_ray", ray)
    p = tmp_path / "tiny.yaml"
    p.write_text(TINY_RUN)
    plan = CampaignPlan.build(p, [3, 5], [("team.size", [1, 2])], sets={"limits.max_steps": 1})
    out = tmp_path / "c"
    campaign_module.Campaign(plan, out, workers=3, progress=False).run()
    ((kind, workers, tasks),) = handed
    assert (kind, workers) == ("local", 3)
    want = [{"mission": str(p.resolve()), "overrides": plan.overrides({"team.size": size}, seed),
             "folder": str(run_folder(out, c, seed)), "combo": c, "seed": seed, "ship": False, "local": True}
            for seed in (3, 5) for c, size in enumerate((1, 2))]
    assert tasks == want
    assert tasks[0]["overrides"] == {"outputs.gif_2d": False, "outputs.video_3d": False, "limits.max_steps": 1,
                                     "team.size": 1, "seed": 3}
    handed.clear()
    one_seed = CampaignPlan.build(p, [5], [("team.size", [1, 2])], sets={"limits.max_steps": 1})
    campaign_module.Campaign(one_seed, tmp_path / "r", ray_address="ray://head:10001", progress=False).run()
    ((kind, address, tasks),) = handed
    assert (kind, address) == ("ray", "ray://head:10001")
    assert [(t["ship"], t["local"]) for t in tasks] == [(True, False)] * 2
    assert finished_summary(run_folder(tmp_path / "r", 1, 5))["steps"] == 1   # shipped back and written


def test_a_plan_read_back_without_its_newer_keys_gets_their_defaults(mission):
    plan = CampaignPlan.build(mission, [0, 2], [("team.size", [2, 3])])
    d = plan.to_dict()
    del d["mission_sha256"], d["listed"]   # a plan file written before these keys existed
    back = CampaignPlan.from_dict(d)
    assert back.mission_sha256 == "" and back.listed == []
    assert (back.mission, back.seeds, back.vary) == (plan.mission, [0, 2], [("team.size", [2, 3])])


def test_paired_comparison_skips_a_combination_without_runs_and_takes_a_percentage_of_any_positive_length():
    combos = [{"index": 0, "label": "ideal", "values": {"flight.fidelity": "ideal"}},
              {"index": 1, "label": "mujoco", "values": {"flight.fidelity": "mujoco"}},
              {"index": 2, "label": "flow", "values": {"flight.fidelity": "mujoco+flow"}}]
    rec = [dict(_r(True, length=0.5, steps=2), combo=0, seed=0), dict(_r(True, length=0.75, steps=3), combo=1, seed=0)]
    (g,) = paired_comparison(combos, rec, "flight.fidelity", "ideal")   # flow has no runs: no pair, no error
    assert g["combination"] == "mujoco" and g["mean_length_change_m"] == pytest.approx(0.25)
    assert g["mean_length_change_pct"] == pytest.approx(50.0)   # a baseline under 1 m still has a percentage


def test_the_campaign_table_text_gap_header_and_rows(tmp_path):
    import re

    def combo(index, label, values, runs):
        info = {"index": index, "label": label, "values": values, "fidelity": "ideal", "length_budget_m": 100.0}
        recs = [_r(True, end="success", length=12.345, steps=4, tcr=1.0, bcr=1.0)] * runs
        return combination_stats(recs, info, 1)

    gap = [{"combination": "flight.fidelity=mujoco", "true_success_rate": 0.5, "baseline_true_success_rate": 0.75,
            "true_success_drop": 0.25, "seeds_outcome_differs": 3, "seeds": 4, "seeds_lost": [1, 2],
            "seeds_gained": [3]}]
    c0 = combo(0, "flight.fidelity=ideal", {"flight.fidelity": "ideal"}, 1)
    c1 = combo(1, "flight.fidelity=mujoco", {"flight.fidelity": "mujoco"}, 0)
    result = {"plan": {"mission": "/x/m.yaml", "seeds": [0]}, "combinations": [c0, c1], "runs_done": 1,
              "runs_total": 2, "complete": False, "sim_to_real_gap": gap, "clearing_comparison": []}
    lines = format_campaign(result).splitlines()
    assert lines[1] == "sim-to-real gap (true success, paired by seed):"
    assert lines[2] == ("  flight.fidelity=mujoco: 50.0 % vs 75.0 % ideal = drop 25.0 points; outcome differs on "
                        "3/4 seeds (lost 2, gained 1)")
    head = lines[3]
    for column in ("#", "true success % [95% CI]", "believed %", "cleared % true/bel", "false-clear runs %",
                   "FC steps", "pos err m", "length m", "steps", "decide s", "wall s", "combination"):
        assert re.search(rf"(^| ){re.escape(column)}( |$)", head), column   # the name alone, right-aligned
    one, none = lines[4], lines[5]
    lo, hi = wilson(1, 1, Z95)
    assert f"100.0 [{100 * lo:.1f}, 100.0]" in one and "12.3 " in one and "12.345" not in one   # one decimal
    assert one.endswith("flight.fidelity=ideal (1/1 runs)")
    # a combination with no finished run: a dash in every figure
    cells = none.split()
    assert cells[0] == "1" and cells[1] == "-" and cells.count("-") >= 8 and none.endswith("(0/1 runs)")
    # a varied fidelity without a gap yet says so
    result["sim_to_real_gap"] = []
    assert format_campaign(result).splitlines()[1] == "sim-to-real gap: no ideal twin with finished runs yet"


def test_collect_pairs_the_finished_runs_for_the_gap_and_the_clearing_comparison(mission, tmp_path):
    from viper_sim.missions.campaign import PLAN, collect

    vary = [("flight.fidelity", ["ideal", "mujoco"]), ("sensing.clearing", ["nominal", "conservative"])]
    plan = CampaignPlan.build(mission, [0, 1], vary)
    out = tmp_path / "c"
    out.mkdir()
    (out / PLAN).write_text(json.dumps(plan.to_dict()))
    infos = [{"index": i, "values": v, "label": " ".join(f"{k}={x}" for k, x in v.items()), "fidelity": "ideal",
              "length_budget_m": 100.0} for i, v in enumerate(plan.combinations())]
    for i, v in enumerate(plan.combinations()):
        for seed in (0, 1):
            ok = v["flight.fidelity"] == "ideal" or seed == 0   # mujoco loses seed 1
            folder = run_folder(out, i, seed)
            folder.mkdir(parents=True)
            (folder / "summary.json").write_text(json.dumps(dict(
                _summary(success=ok, true_success=ok, end="success" if ok else "steps"), complete=True)))
    r = collect(out, infos)
    assert r["complete"] and r["runs_done"] == r["runs_total"] == 8
    assert [(g["baseline"], g["combination"], g["seeds_lost"]) for g in r["sim_to_real_gap"]] == [
        ("flight.fidelity=ideal sensing.clearing=nominal", "flight.fidelity=mujoco sensing.clearing=nominal", [1]),
        ("flight.fidelity=ideal sensing.clearing=conservative", "flight.fidelity=mujoco sensing.clearing=conservative",
         [1])]
    assert [(g["baseline"], g["combination"]) for g in r["clearing_comparison"]] == [
        ("flight.fidelity=ideal sensing.clearing=nominal", "flight.fidelity=ideal sensing.clearing=conservative"),
        ("flight.fidelity=mujoco sensing.clearing=nominal", "flight.fidelity=mujoco sensing.clearing=conservative")]


def test_the_table_s_clearing_lines_footnote_position_error_and_incomplete_note():
    info = {"index": 0, "label": "sensing.clearing=conservative", "values": {"sensing.clearing": "conservative"},
            "fidelity": "mujoco", "length_budget_m": 100.0}
    c = combination_stats([_r(True, end="success", err=0.04, bound=1, of=4)], info, 2)
    cmp_ = {"combination": "sensing.clearing=conservative", "seeds": 3, "false_clearance_share": 0.0,
            "baseline_false_clearance_share": 2 / 3, "true_success_rate": 1 / 3, "baseline_true_success_rate": 1.0,
            "mean_length_change_pct": 12.345, "mean_steps_change": 1.5}
    result = {"plan": {"mission": "/x/m.yaml", "seeds": [0, 1]}, "combinations": [c], "runs_done": 1,
              "runs_total": 2, "complete": False, "sim_to_real_gap": [], "clearing_comparison": [cmp_]}
    lines = format_campaign(result).splitlines()
    row = next(line for line in lines if line.endswith("(1/2 runs)"))
    assert " 0.040 " in row   # the final position error to the millimetre
    assert ("length: the paper's way (a run that did not truly succeed counts as the budget); pos err: final "
            "estimate error, arena metres, mean over agents; decide s: planning per step") in lines
    assert ("clearing: sensing.clearing=conservative vs nominal on 3 seeds: false-clearance runs 0.0 % vs 66.7 %, "
            "true success 33.3 % vs 100.0 %, length +12.3 %, steps +1.5") in lines   # signed
    assert "k-sigma bound failed at 25.0 % of agent-steps: sensing.clearing=conservative" in lines   # 1 of 4
    assert lines[-1] == "(incomplete: 1 of 2 runs; rerun the same command to resume)"
    result.update(complete=True, runs_done=2)
    assert not any(line.startswith("(incomplete") for line in format_campaign(result).splitlines())


def test_a_folder_without_a_plan_and_a_folder_with_another_plan_are_refused_in_full(mission, tmp_path):
    from viper_sim.missions import campaign as campaign_module
    from viper_sim.missions.campaign import read_plan

    with pytest.raises(ConfigError, match=r": no campaign_plan\.json; not a campaign folder\.$"):
        read_plan(tmp_path)
    p = tmp_path / "tiny.yaml"
    p.write_text(TINY_RUN)
    out = tmp_path / "c"
    campaign_module.Campaign(CampaignPlan.build(p, [0], [("team.size", [1])]), out, progress=False).run()
    other = CampaignPlan.build(p, [0], [("team.size", [2])])
    with pytest.raises(ConfigError) as err:
        campaign_module.Campaign(other, out, progress=False).run()
    assert str(err.value) == (f"{out} holds a campaign with another plan (vary differ); rerun it with the same "
                              "arguments to resume (other --seeds are fine) or choose another --out.")


def test_a_plan_holds_its_mission_s_sha256_and_names_a_missing_mission_and_an_unvaried_one(mission, tmp_path):
    import hashlib

    from viper_sim.missions.campaign import combo_label

    plan = CampaignPlan.build(mission, [0])
    assert plan.mission_sha256 == hashlib.sha256(b"name: m\n").hexdigest()
    missing = tmp_path / "none.yaml"
    with pytest.raises(ConfigError, match=rf"^campaign: mission file {re.escape(repr(str(missing)))} does not exist"):
        CampaignPlan.build(missing, [0])
    assert combo_label({}) == "(the mission as written)"
    assert combo_label({"a": True, "b": None, "c": 2}) == "a=true b=null c=2"


def test_a_run_believed_but_not_truly_successful_says_so_in_its_progress_line(tmp_path, monkeypatch):
    from viper_sim.episode.runner import Arrival
    from viper_sim.missions import campaign as campaign_module
    from viper_sim.missions import mission as mission_module

    class Staying:
        """Believes it flies to every target; truly never leaves its start."""

        teleports, name, timings = False, "staying", {}

        def start(self, xy):
            self.xy = np.asarray(xy, float).copy()
            return Arrival(self.xy.copy(), self.xy.copy())

        def move(self, targets, hold):
            return Arrival(self.xy.copy(), np.asarray(targets, float).copy(), 1.0)

        def close(self):
            pass

    monkeypatch.setattr(mission_module, "make_mover", lambda checked, seed, **kw: Staying())
    p = tmp_path / "tiny.yaml"
    p.write_text(TINY_RUN)
    plan = CampaignPlan.build(p, [0], sets={"flight.fidelity": "mujoco", "map.sensor_range_m": 20.0,
                                            "limits.max_steps": 10})
    lines = []
    result = campaign_module.Campaign(plan, tmp_path / "c", progress=True, log=lines.append).run()
    (r,) = result["runs"]
    assert r["success"] is True and r["true_success"] is False   # the believed world cleared, the true one not
    assert lines[-1].endswith("| c00 seed 0: believed success")
