"""Mission campaigns: runs x reports x table, resuming after kill -9, same seeds same table, Ray, bad input.

Tiny ideal-fidelity missions (a 40 m dungeon, greedy planner, 8 m sensor range): each run is
a fraction of a second."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from viper_sim.cli import main
from viper_sim.errors import ConfigError
from viper_sim.missions.campaign import (
    RESULT,
    Campaign,
    CampaignPlan,
    format_campaign,
    paired_comparison,
    parse_seeds,
    parse_vary,
    read_campaign,
    run_campaign,
    run_folder,
    table_without_timing,
    wilson_interval,
)

REPO = Path(__file__).resolve().parents[1]
TINY = """\
name: tiny
seed: 0
map: {seed: 0, tiles: 8, sensor_range_m: 8.0}
team: {size: 2}
planner: greedy
limits: {max_steps: 20}
outputs: {plots: false}
"""
VARY = [("team.size", [2, 3])]
SEEDS = [0, 1, 2]


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    p = tmp_path_factory.mktemp("mission") / "tiny.yaml"
    p.write_text(TINY)
    return p


@pytest.fixture(scope="module")
def uninterrupted(mission, tmp_path_factory):
    """The 2 x 3 campaign, on two local worker processes, never interrupted."""
    out = tmp_path_factory.mktemp("campaign") / "c"
    return out, run_campaign(mission, SEEDS, VARY, out=out, workers=2, progress=False)


def _summaries(out: Path) -> dict:
    return {p.parent.relative_to(out).as_posix(): p for p in sorted(out.glob("runs/*/*/summary.json"))}


def test_a_2_x_3_campaign_writes_6_reports_and_a_table_that_counts_them(uninterrupted):
    out, result = uninterrupted
    found = _summaries(out)
    assert sorted(found) == [f"runs/c{c:02d}/seed-{s:04d}" for c in (0, 1) for s in SEEDS]
    assert result["complete"] and result["runs_done"] == result["runs_total"] == 6
    for combo in result["combinations"]:
        ss = [json.loads(found[f"runs/c{combo['index']:02d}/seed-{s:04d}"].read_text()) for s in SEEDS]
        assert all(s["team_size"] == combo["values"]["team.size"] for s in ss)
        assert combo["runs"] == 3
        assert combo["true_successes"] == sum(s["true_success"] for s in ss)
        assert combo["believed_successes"] == sum(s["success"] for s in ss)
        assert combo["runs_with_false_clearance"] == sum(bool(s["false_clearance_steps"]) for s in ss) == 0
        assert combo["mean_steps"] == pytest.approx(sum(s["steps"] for s in ss) / 3)
        assert combo["mean_true_cleared_rate"] == pytest.approx(sum(s["true_cleared_rate"] for s in ss) / 3)
        # the paper's length: a failed run counts as the 1000 m budget
        want = [s["trajectory_length_m"] if s["true_success"] else 1000.0 for s in ss]
        assert combo["mean_length_m"] == pytest.approx(sum(want) / 3)
        lo, hi = combo["true_success_ci95"]
        assert lo <= combo["true_success_rate"] <= hi
    # what the tiny mission gives (greedy, ideal): 3 agents clear one of the three maps, 2 none
    assert [c["true_successes"] for c in result["combinations"]] == [0, 1]
    # campaign.json (written last) holds the same table; --report prints it again
    assert json.loads((out / RESULT).read_text())["combinations"] == result["combinations"]
    assert (out / "campaign_outcomes.png").stat().st_size > 0
    text = format_campaign(result)
    assert "team.size=2 (3/3 runs)" in text and "team.size=3 (3/3 runs)" in text and "33.3 [6.1, 79.2]" in text


def test_report_reprints_the_table(uninterrupted, capsys):
    out, result = uninterrupted
    assert main(["campaign", "--report", str(out)]) == 0
    assert capsys.readouterr().out.strip() == format_campaign(result)


def test_the_same_seeds_give_the_same_table(uninterrupted, mission, tmp_path):
    again = run_campaign(mission, SEEDS, VARY, out=tmp_path / "again", workers=1, progress=False)
    assert table_without_timing(again) == table_without_timing(uninterrupted[1])
    strip = lambda rs: [{k: v for k, v in r.items() if k not in ("decision_s", "wall_s")} for r in rs]  # noqa: E731
    assert strip(again["runs"]) == strip(uninterrupted[1]["runs"])


def test_kill_9_mid_campaign_then_rerun_runs_nothing_twice_and_gives_the_same_table(uninterrupted, mission,
                                                                                    tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "viper_sim.cli", "campaign", str(mission), "--seeds", "0:3", "--vary",
           "team.size=2,3", "--workers", "1", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(_summaries(out)) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    before = {k: (p.stat().st_mtime_ns, p.read_bytes()) for k, p in _summaries(out).items()}
    assert 2 <= len(before) < 6, "the kill should land mid-campaign"
    assert not (out / RESULT).exists()
    text = subprocess.run(cmd[:-1], cwd=REPO, capture_output=True, text=True, check=True).stdout  # not --quiet
    after = _summaries(out)
    assert len(after) == 6
    # the runs finished before the kill were not run again: their summaries are the same files
    assert {k: (after[k].stat().st_mtime_ns, after[k].read_bytes()) for k in before} == before
    resumed = read_campaign(out)
    assert table_without_timing(resumed) == table_without_timing(uninterrupted[1])
    assert "6/6 runs done" in text


def test_a_torn_run_is_removed_and_run_again(uninterrupted, mission, tmp_path):
    out = tmp_path / "torn"
    plan = CampaignPlan.build(mission, SEEDS, VARY)
    Campaign(plan, out, progress=False).run()
    torn = run_folder(out, 1, 2)
    (torn / "summary.json").unlink()  # as if killed between its last step and its summary
    (torn / "leftover.txt").write_text("from the torn run")
    kept = run_folder(out, 0, 0) / "summary.json"
    stamp = kept.stat().st_mtime_ns
    result = Campaign(plan, out, progress=False).run()
    assert (torn / "summary.json").is_file() and not (torn / "leftover.txt").exists()
    assert kept.stat().st_mtime_ns == stamp
    assert table_without_timing(result) == table_without_timing(uninterrupted[1])


class FakeRay:
    """Stands in for the ray module: remote functions run when their result is waited for."""

    def __init__(self):
        self.init_args, self.submitted = None, 0

    def init(self, **kw):
        self.init_args = kw

    def remote(self, fn):
        fake = self

        class Remote:
            def remote(self, *args):
                fake.submitted += 1
                return fn, args

        return Remote()

    def wait(self, refs, num_returns=1):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        fn, args = ref
        return fn(*args)


def test_ray_runs_ship_their_reports_back(uninterrupted, mission, tmp_path):
    ray = FakeRay()
    plan = CampaignPlan.build(mission, SEEDS, VARY)
    result = Campaign(plan, tmp_path / "ray", ray_address="ray://head:10001", progress=False, ray_module=ray).run()
    assert ray.submitted == 6 and ray.init_args["address"] == "ray://head:10001"
    assert len(_summaries(tmp_path / "ray")) == 6
    assert (run_folder(tmp_path / "ray", 0, 1) / "steps.csv").is_file()
    assert table_without_timing(result) == table_without_timing(uninterrupted[1])


def test_wilson_interval_figures():
    assert wilson_interval(1, 3) == pytest.approx((0.0615, 0.7923), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 30)[0] == 0.0 and wilson_interval(0, 30)[1] == pytest.approx(0.1135, abs=1e-4)
    assert wilson_interval(30, 30) == pytest.approx((0.8865, 1.0), abs=1e-4)


def _rec(combo, seed, ok, length=100.0, steps=10, fc=0):
    return {"combo": combo, "seed": seed, "true_success": ok, "length_counted_m": length if ok else 1000.0,
            "steps": steps, "false_clearance_steps": fc}


def test_the_sim_to_real_gap_pairs_each_flown_combination_with_its_ideal_twin_by_seed():
    combos = [{"index": i, "label": f"c{i}", "values": v} for i, v in enumerate(
        [{"flight.fidelity": "ideal", "team.size": 3}, {"flight.fidelity": "mujoco+flow", "team.size": 3},
         {"flight.fidelity": "ideal", "team.size": 4}, {"flight.fidelity": "mujoco+flow", "team.size": 4}])]
    records = ([_rec(0, s, True) for s in range(4)] + [_rec(1, 0, True), _rec(1, 1, False, fc=3), _rec(1, 2, False),
                                                       _rec(1, 3, True)]
               + [_rec(2, s, s < 2) for s in range(4)] + [_rec(3, s, s in (0, 3)) for s in range(4)])
    gap = paired_comparison(combos, records, "flight.fidelity", "ideal")
    assert [(g["baseline"], g["combination"]) for g in gap] == [("c0", "c1"), ("c2", "c3")]
    assert gap[0]["true_success_drop"] == 0.5 and gap[0]["seeds_lost"] == [1, 2] and gap[0]["seeds_gained"] == []
    assert gap[0]["mean_length_change_m"] == pytest.approx((2 * 900.0) / 4)
    assert gap[0]["false_clearance_share"] == 0.25 and gap[0]["baseline_false_clearance_share"] == 0.0
    assert gap[1]["true_success_drop"] == 0.0 and gap[1]["seeds_lost"] == [1] and gap[1]["seeds_gained"] == [3]
    assert gap[1]["seeds_outcome_differs"] == 2


def test_seeds_and_vary_options():
    assert parse_seeds("0:5") == [0, 1, 2, 3, 4] and parse_seeds("7") == [7] and parse_seeds("0,3,9") == [0, 3, 9]
    assert parse_vary("sensors.noise=off,full") == ("sensors.noise", [False, "full"])  # YAML's off ...
    assert parse_vary("team.size=3,4") == ("team.size", [3, 4])
    for bad in ("x", "5:2", "1,1", "-1"):  # the library names the value; the command line adds its flag
        with pytest.raises(ConfigError, match=r"^seeds '"):
            parse_seeds(bad)
    with pytest.raises(ConfigError, match=r"^vary 'team.size'"):
        parse_vary("team.size")


def test_bad_campaigns_exit_2_with_one_sentence(mission, tmp_path, capsys):
    cases = [
        ["campaign", str(mission), "--vary", "team.size=2,99", "--out", str(tmp_path / "a")],  # out of bounds
        ["campaign", str(mission), "--vary", "nope.key=1,2", "--out", str(tmp_path / "b")],
        ["campaign", str(mission), "--vary", "seed=1,2", "--out", str(tmp_path / "c")],  # the seed is the campaign's
        ["campaign", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "d")],
        ["campaign", "--report", str(tmp_path)],
        ["campaign", str(mission), "--seeds", "3:1"],
    ]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("viper-sim: error:") and "\n" not in err and "Traceback" not in err, err
    assert "--seeds '3:1'" in err  # the last case: the command line names its flag
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()  # checked before anything is written


def test_another_plan_in_the_same_folder_is_refused(uninterrupted, mission):
    out, _ = uninterrupted
    with pytest.raises(ConfigError, match="another plan"):
        run_campaign(mission, SEEDS, [("team.size", [2, 4])], out=out, progress=False)


def test_a_campaign_file_lists_combinations_crossed_with_vary(mission, tmp_path, capsys):
    f = tmp_path / "camp.yaml"
    f.write_text(f"campaign:\n  mission: {mission}\n  seeds: [0, 1]\n  workers: 1\n"
                 "  combinations:\n    - {team.size: 2}\n    - {team.size: 3, evader.speed_m_per_step: 8.0}\n"
                 "  vary: {map.islands: [0, 1]}\n  set: {limits.max_steps: 4}\n")
    out = tmp_path / "out"
    assert main(["campaign", str(f), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    result = read_campaign(out)
    assert [c["values"] for c in result["combinations"]] == [
        {"team.size": 2, "map.islands": 0}, {"team.size": 2, "map.islands": 1},
        {"team.size": 3, "evader.speed_m_per_step": 8.0, "map.islands": 0},
        {"team.size": 3, "evader.speed_m_per_step": 8.0, "map.islands": 1}]
    assert result["runs_done"] == 8 and all(r["steps"] <= 4 for r in result["runs"])
    assert "4 combination(s) x 2 seed(s)" in text
    # the command line adds to it: one more seed resumes the same folder
    assert main(["campaign", str(f), "--seeds", "0:3", "--out", str(out), "--quiet"]) == 0
    assert read_campaign(out)["runs_done"] == 12
    capsys.readouterr()
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"campaign:\n  mission: {mission}\n  combinatons: []\n")
    assert main(["campaign", str(bad)]) == 2 and "unknown: combinatons" in capsys.readouterr().err


def test_the_demo_campaign_file_validates(capsys):
    assert main(["validate", str(REPO / "missions" / "campaign_demo.yaml")]) == 0
    assert "valid campaign: 4 combination(s) x 12 seed(s) of demo.yaml" in capsys.readouterr().out


def test_ctrl_c_stops_the_campaign_and_the_cut_run_is_run_again(uninterrupted, mission, tmp_path):
    out = tmp_path / "sigint"
    cmd = [sys.executable, "-m", "viper_sim.cli", "campaign", str(mission), "--seeds", "0:3", "--vary",
           "team.size=2,3", "--workers", "1", "--out", str(out), "--quiet"]
    # SIGINT's default action in the child: a shell starts a background job with SIGINT ignored, and a child
    # inherits that (pytest run with `&` then saw the campaign ignore Ctrl-C and exit 0)
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while len(_summaries(out)) < 1 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=60) == 130  # the campaign stops; it does not go on to the next run
    assert len(_summaries(out)) < 6 and not (out / RESULT).exists()
    subprocess.run(cmd, cwd=REPO, check=True, capture_output=True)
    assert table_without_timing(read_campaign(out)) == table_without_timing(uninterrupted[1])


def test_a_word_yaml_reads_as_a_boolean_still_names_its_choice(mission, tmp_path):
    # sensors.noise=off and sensors.attitude=true are words of a choice, not booleans: the labels say so
    result = run_campaign(mission, [0], [parse_vary("sensors.attitude=true,complementary"),
                                         parse_vary("sensors.noise=off")], {"limits.max_steps": 2},
                          out=tmp_path / "words", progress=False)
    assert [c["label"] for c in result["combinations"]] == ["sensors.attitude=true sensors.noise=off",
                                                           "sensors.attitude=complementary sensors.noise=off"]
