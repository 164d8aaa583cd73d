"""Trajectory lengths the paper's way: a failed run counts as the length budget; three plainly named means."""

from __future__ import annotations

import json

import pytest

from viper_sim.evaluation.cli_eval import format_table
from viper_sim.evaluation.harness import EvalSettings, Evaluation, length_as_counted, read_runs, summarize
from viper_sim.evaluation.map_sources import resolve_maps


def evaluate(out, settings: EvalSettings, maps="generated:2", agents=(3,)) -> dict:
    ev = Evaluation(maps=resolve_maps(maps), agents=list(agents), runs_per_map=1, settings=settings, out=out,
                    maps_spec=maps, progress=False)
    return ev.run()


def test_a_run_cut_off_by_the_step_limit_counts_as_the_whole_budget(tmp_path):
    # three decision steps never clear a 100 m dungeon: both runs fail early, far below 1000 m
    summary = evaluate(tmp_path, EvalSettings(planner="greedy", max_steps=3, seed=0))
    rows = read_runs(tmp_path / "runs.csv")
    assert [r["end"] for r in rows] == ["steps", "steps"]
    assert all(r["trajectory_length"] < 100.0 and r["max_length"] == 1000.0 for r in rows)
    s = summary["by_n"]["3"]
    assert s["success_rate"] == 0.0
    assert s["mean_length"] == 1000.0
    assert s["mean_length_reached"] == pytest.approx(sum(r["trajectory_length"] for r in rows) / 2)
    assert s["mean_length_reached"] < 100.0
    assert s["mean_length_success"] is None
    assert json.loads((tmp_path / "summary.json").read_text())["by_n"]["3"]["mean_length"] == 1000.0


def test_a_run_past_a_custom_budget_counts_as_that_budget_not_as_what_it_reached(tmp_path):
    summary = evaluate(tmp_path, EvalSettings(planner="greedy", max_length=40.0, seed=0))
    rows = read_runs(tmp_path / "runs.csv")
    assert [r["end"] for r in rows] == ["length", "length"]
    assert all(r["trajectory_length"] > 40.0 for r in rows)
    s = summary["by_n"]["3"]
    assert s["mean_length"] == 40.0
    assert s["mean_length_reached"] > 40.0


def test_the_three_means_are_distinct_columns():
    rows = [dict(n=4, success=1, trajectory_length=200.0, steps=20, cleared_rate=1.0, end="success", max_length=1000.0),
            dict(n=4, success=1, trajectory_length=300.0, steps=30, cleared_rate=1.0, end="success", max_length=1000.0),
            dict(n=4, success=0, trajectory_length=350.0, steps=128, cleared_rate=0.7, end="steps", max_length=1000.0),
            dict(n=4, success=0, trajectory_length=1004.0, steps=99, cleared_rate=0.8, end="length", max_length=1000.0)]
    assert [length_as_counted(r) for r in rows] == [200.0, 300.0, 1000.0, 1000.0]
    s = summarize(rows)["4"]
    assert s["mean_length"] == pytest.approx(625.0)  # (200 + 300 + 1000 + 1000) / 4
    assert s["mean_length_reached"] == pytest.approx(463.5)  # (200 + 300 + 350 + 1004) / 4
    assert s["mean_length_success"] == pytest.approx(250.0)
    summary = {"planner": "greedy", "map_mode": "unknown", "speed": "unbounded", "n_maps": 4, "runs_per_map": 1,
               "runs_expected_per_n": {"4": 4}, "complete": True, "by_n": {"4": s}}
    header, line = format_table(summary).splitlines()[1:3]
    assert "failures at budget" in header and "mean length reached" in header and "mean length, successes" in header
    assert "50.0 % (  625.0)" in line and "463.5" in line and "250.0" in line
