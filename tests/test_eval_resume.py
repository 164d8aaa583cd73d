"""Resuming an evaluation (viper_sim/evaluation/harness.py): the CSV is the record of what is done.

The folder of an interrupted evaluation holds a CSV with a key written twice and a torn last
line, and a trace file with the same defects; the pool then delivers one result twice. Every
(map, n, run) key must end up exactly once (its first complete record), the torn lines gone,
only the missing runs dispatched, and the summary counting each run once.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from viper_sim.evaluation import harness
from viper_sim.evaluation.harness import CSV_FIELDS, EvalSettings, Evaluation, read_runs, read_traces
from viper_sim.evaluation.map_sources import MapRef


def row(map_key: str, n: int, run: int, success: int, length: float) -> dict:
    return {"map": map_key, "n": n, "run": run, "seed": 1000 + run, "success": success,
            "trajectory_length": length, "steps": 7, "cleared_rate": 1.0 if success else 0.5, "explored_rate": 1.0,
            "end": "success" if success else "length",
            "max_length": 1000.0, "failed_agent": -1, "planner": "durham", "speed": "unbounded", "map_mode": "unknown",
            "wall_s": 0.5}


def trace(map_key: str, n: int, run: int, length: float) -> dict:
    return {"map": map_key, "n": n, "run": run, "length": [0.0, length], "cleared_rate": [0.2, 1.0]}


def csv_text(rows: list[dict]) -> str:
    lines = [",".join(CSV_FIELDS)]
    lines += [",".join(str(r[f]) for f in CSV_FIELDS) for r in rows]
    return "\n".join(lines) + "\n"


def evaluation(out: Path) -> Evaluation:
    maps = [MapRef("m0", "generated:0"), MapRef("m1", "generated:1")]
    return Evaluation(maps=maps, agents=[2], runs_per_map=2, settings=EvalSettings(planner="durham"), out=out,
                      progress=False, log=lambda s: None)


@pytest.fixture
def interrupted(tmp_path):
    """An output folder as a crash leaves it: m0 done (one key written twice), m1 run 0 torn mid-line."""
    out = tmp_path / "eval"
    out.mkdir()
    first = row("m0", 2, 0, 1, 100.0)
    again = row("m0", 2, 0, 0, 999.0)  # the same key a second time, other values: the first one counts
    done = row("m0", 2, 1, 0, 300.0)
    torn = csv_text([row("m1", 2, 0, 1, 50.0)]).splitlines()[1][:25]  # cut off mid-row, no newline
    (out / "runs.csv").write_text(csv_text([first, again, done]) + torn)
    traces = [trace("m0", 2, 0, 100.0), trace("m0", 2, 0, 999.0), trace("m0", 2, 1, 300.0), trace("m1", 2, 0, 50.0)]
    torn_trace = json.dumps(trace("m1", 2, 1, 1.0))[:30]
    (out / "trace.jsonl").write_text("".join(json.dumps(t) + "\n" for t in traces) + torn_trace)
    (out / "summary.json").write_text(json.dumps({"wall_s": 120.0}))
    return out


def test_read_runs_keeps_the_first_complete_record_of_each_key(interrupted):
    rows = read_runs(interrupted / "runs.csv")
    assert [(r["map"], r["n"], r["run"]) for r in rows] == [("m0", 2, 0), ("m0", 2, 1)]
    assert rows[0]["trajectory_length"] == 100.0 and rows[0]["success"] == 1
    assert rows[1]["trajectory_length"] == 300.0 and rows[1]["success"] == 0
    assert isinstance(rows[0]["n"], int) and isinstance(rows[0]["cleared_rate"], float)
    # a torn trace line is skipped, complete ones are kept as written
    assert [t["length"][-1] for t in read_traces(interrupted / "trace.jsonl")] == [100.0, 999.0, 300.0, 50.0]


def test_a_row_with_a_bad_value_is_dropped_like_a_torn_one(tmp_path):
    bad = row("m0", 2, 0, 1, 100.0)
    bad["steps"] = "seven"
    good = row("m0", 2, 1, 1, 80.0)
    (tmp_path / "runs.csv").write_text(csv_text([bad, good]))
    assert [r["run"] for r in read_runs(tmp_path / "runs.csv")] == [1]
    assert read_runs(tmp_path / "missing.csv") == []


def test_resume_dispatches_only_the_missing_runs_and_writes_each_key_once(interrupted, monkeypatch):
    dispatched = []

    def pool(tasks, workers, on_result):
        dispatched.extend(t.key for t in tasks)
        on_result({"row": row("m1", 2, 0, 1, 40.0), "trace": trace("m1", 2, 0, 40.0)})
        on_result({"row": row("m1", 2, 0, 0, 777.0), "trace": trace("m1", 2, 0, 777.0)})  # delivered twice
        on_result({"row": row("m0", 2, 0, 0, 555.0), "trace": trace("m0", 2, 0, 555.0)})  # finished before the crash
        on_result({"row": row("m1", 2, 1, 1, 60.0), "trace": trace("m1", 2, 1, 60.0)})

    monkeypatch.setattr(harness, "dispatch_local", pool)
    summary = evaluation(interrupted).run()

    assert dispatched == [("m1", 2, 0), ("m1", 2, 1)]
    with open(interrupted / "runs.csv", newline="") as f:
        raw = list(csv.DictReader(f))
    keyed = {(r["map"], int(r["n"]), int(r["run"])): float(r["trajectory_length"]) for r in raw}
    assert len(raw) == 4
    assert keyed == {("m0", 2, 0): 100.0, ("m0", 2, 1): 300.0, ("m1", 2, 0): 40.0, ("m1", 2, 1): 60.0}
    assert (interrupted / "runs.csv").read_text().endswith("\n") and "\r" not in (interrupted / "runs.csv").read_text()
    traces = [json.loads(line) for line in (interrupted / "trace.jsonl").read_text().splitlines()]
    assert sorted((t["map"], t["run"], t["length"][-1]) for t in traces) == [
        ("m0", 0, 100.0), ("m0", 1, 300.0), ("m1", 0, 40.0), ("m1", 1, 60.0)]
    by_n = summary["by_n"]["2"]
    assert summary["runs_done"] == summary["runs_total"] == 4 and summary["complete"]
    assert by_n["runs"] == 4 and by_n["successes"] == 3 and by_n["success_rate"] == 0.75
    # the paper's mean: the failed run (300 m) counts as the 1000 m budget
    assert by_n["mean_length"] == pytest.approx((100.0 + 1000.0 + 40.0 + 60.0) / 4)
    assert json.loads((interrupted / "summary.json").read_text())["by_n"]["2"]["runs"] == 4
    assert summary["wall_s"] >= 120.0  # wall time adds up over the sessions


def test_a_second_resume_of_a_complete_evaluation_dispatches_nothing(interrupted, monkeypatch):
    calls = []

    def pool(tasks, workers, on_result):
        calls.append([t.key for t in tasks])
        for t in tasks:
            key = (t.map_key, t.n_agents, t.run)
            on_result({"row": row(*key, 1, 10.0), "trace": trace(*key, 10.0)})

    monkeypatch.setattr(harness, "dispatch_local", pool)
    evaluation(interrupted).run()
    before = (interrupted / "runs.csv").read_text()
    evaluation(interrupted).run()
    assert calls == [[("m1", 2, 0), ("m1", 2, 1)]]
    assert (interrupted / "runs.csv").read_text() == before
    assert len((interrupted / "trace.jsonl").read_text().splitlines()) == 4


class FakeClock:
    """time.perf_counter for the harness: every call advances by ``step`` seconds."""

    def __init__(self, step: float):
        self.t, self.step = 0.0, step

    def perf_counter(self) -> float:
        self.t += self.step
        return self.t


def test_progress_lines_wall_time_and_the_periodic_summary_follow_the_clock(interrupted, monkeypatch):
    """Clock calls, 5 s apart: t0 = 5; the first summary at 10 (5 s); last summary mark 15. Run
    m1/0 at 20: 15 s in, 4.0 runs/min, ETA 15 s; the summary check at 25 is exactly 10 s after
    the mark (not more: no rewrite). Run m1/1 at 30: 25 s in, 4.8 runs/min; check at 35 (20 s):
    the summary is rewritten, timed at 40: 35 s. Final: 50 - 5 = 45 s, plus the 120 s before."""
    monkeypatch.setattr(harness, "time", FakeClock(5.0))
    seen = []

    def pool(tasks, workers, on_result):
        on_result({"row": row("m1", 2, 0, 1, 40.0), "trace": trace("m1", 2, 0, 40.0)})
        seen.append(json.loads((interrupted / "summary.json").read_text()))
        on_result({"row": row("m1", 2, 1, 0, 60.0), "trace": trace("m1", 2, 1, 60.0)})
        seen.append(json.loads((interrupted / "summary.json").read_text()))

    monkeypatch.setattr(harness, "dispatch_local", pool)
    log = []
    ev = evaluation(interrupted)
    ev.progress, ev.log = True, log.append
    summary = ev.run()
    assert log[0] == f"[eval] resuming: 2 of 4 runs already in {interrupted / 'runs.csv'}"
    assert log[1:] == ["[eval] 3/4 runs | 4.0 runs/min | ETA 0m15s | m1 n=2 run=0: success 40.0 m",
                       "[eval] 4/4 runs | 4.8 runs/min | ETA 0m00s | m1 n=2 run=1: fail (length) 60.0 m"]
    assert (seen[0]["runs_done"], seen[0]["wall_s"]) == (2, 125.0)  # not rewritten at exactly 10 s
    assert (seen[1]["runs_done"], seen[1]["wall_s"]) == (4, 155.0)
    assert summary["wall_s"] == 165.0 and summary["by_n"]["2"]["successes"] == 2


def test_a_fresh_evaluation_ignores_a_stale_summary_and_unreadable_wall_time(tmp_path, monkeypatch):
    monkeypatch.setattr(harness, "time", FakeClock(1.0037))
    monkeypatch.setattr(harness, "dispatch_local", lambda tasks, workers, on_result: None)
    out = tmp_path / "deep" / "er" / "eval"  # parents are created
    out.mkdir(parents=True)
    (out / "summary.json").write_text(json.dumps({"wall_s": 500.0}))  # no runs.csv: nothing to resume
    assert evaluation(out).run()["wall_s"] == 3.01  # t0 at the first call, the total at the fourth, to 0.01 s
    (out / "runs.csv").write_text(csv_text([row("m0", 2, 0, 1, 10.0)]))
    (out / "summary.json").write_text("not json")
    monkeypatch.setattr(harness, "time", FakeClock(1.0037))
    assert evaluation(out).run()["wall_s"] == 3.01
    (out / "summary.json").write_text(json.dumps({"wall_s": None}))
    monkeypatch.setattr(harness, "time", FakeClock(1.0037))
    assert evaluation(out).run()["wall_s"] == 3.01
    assert evaluation(tmp_path / "new" / "nested" / "out").run()["runs_done"] == 0


def test_the_workers_and_a_ray_address_reach_the_dispatcher(interrupted, monkeypatch):
    calls = []
    monkeypatch.setattr(harness, "dispatch_local", lambda tasks, workers, on_result: calls.append(("local", workers)))
    monkeypatch.setattr(harness, "dispatch_ray", lambda tasks, address, on_result: calls.append(
        ("ray", address, [t.key for t in tasks], callable(on_result))))
    ev = evaluation(interrupted)
    ev.workers = 3
    ev.run()
    ev.ray_address = "10.0.0.1:6379"
    ev.run()
    assert calls == [("local", 3), ("ray", "10.0.0.1:6379", [("m1", 2, 0), ("m1", 2, 1)], True)]


def test_rows_are_written_with_unix_line_ends_and_typed_values(interrupted, monkeypatch):
    monkeypatch.setattr(harness, "dispatch_local", lambda tasks, workers, on_result: None)
    evaluation(interrupted).run()
    text = (interrupted / "runs.csv").read_text()
    assert "\r" not in text and text.splitlines()[0] == ",".join(CSV_FIELDS)
    first = read_runs(interrupted / "runs.csv")[0]
    expected = row("m0", 2, 0, 1, 100.0)
    assert first == expected
    assert [type(first[f]).__name__ for f in CSV_FIELDS] == [type(expected[f]).__name__ for f in CSV_FIELDS]


def test_rows_with_an_empty_field_and_a_foreign_header_are_refused(tmp_path):
    from viper_sim.errors import ConfigError

    empty = row("m0", 2, 0, 1, 100.0)
    empty["planner"] = ""
    (tmp_path / "runs.csv").write_text(csv_text([empty, row("m0", 2, 1, 1, 80.0)]))
    assert [r["run"] for r in read_runs(tmp_path / "runs.csv")] == [1]
    (tmp_path / "other.csv").write_text("map,n,run\nm0,2,0\n")
    with pytest.raises(ConfigError, match="unexpected CSV columns"):
        read_runs(tmp_path / "other.csv")
    (tmp_path / "empty.csv").write_text("")
    assert read_runs(tmp_path / "empty.csv") == []


def test_trace_lines_missing_a_field_are_skipped_and_reading_goes_on(tmp_path):
    good = [trace("m0", 2, 0, 1.0), trace("m0", 2, 1, 2.0)]
    bad = [{"n": 2, "run": 0, "length": [1.0], "cleared_rate": [1.0]},  # no map
           {"map": "m0", "n": "two", "run": 0, "length": [1.0], "cleared_rate": [1.0]},
           {"map": "m0", "n": 2, "run": 0, "cleared_rate": [1.0]}]
    lines = [json.dumps(good[0]), "{torn", *map(json.dumps, bad), json.dumps(good[1])]
    (tmp_path / "trace.jsonl").write_text("\n".join(lines) + "\n")
    assert read_traces(tmp_path / "trace.jsonl") == good
    assert read_traces(tmp_path / "none.jsonl") == []
