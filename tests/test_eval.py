"""The evaluation harness: files, resume without duplicates, CSV/JSON agreement, dispatch, CLI errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import viper_sim.evaluation.harness as harness
from viper_sim.cli import main
from viper_sim.errors import ConfigError
from viper_sim.evaluation.harness import (
    CSV_FIELDS,
    EpisodeTask,
    EvalSettings,
    Evaluation,
    dispatch_local,
    dispatch_ray,
    parse_speed,
    read_runs,
    run_episode,
    summarize,
)
from viper_sim.evaluation.map_sources import resolve_maps
from viper_sim.maps import save_npy
from viper_sim.maps.dungeon import generate_dungeon

# short episodes keep the suite fast; the harness does not care how long they are
FAST = EvalSettings(planner="random", max_steps=6, seed=3)


def make_eval(out: Path, settings: EvalSettings = FAST, maps="generated:2", agents=(2, 3), runs=1,
              workers=1) -> Evaluation:
    return Evaluation(maps=resolve_maps(maps), agents=list(agents), runs_per_map=runs, settings=settings, out=out,
                      workers=workers, maps_spec=maps, progress=False)


def csv_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_parse_speed():
    assert parse_speed("unbounded") is None
    assert parse_speed("bounded:20") == 20.0
    for bad in ("fast", "bounded:", "bounded:-1", "bounded:inf", "bounded:x"):
        with pytest.raises(ConfigError, match=r"^speed '"):  # the value in words; eval's CLI adds the flag
            parse_speed(bad)


def test_resolve_maps(tmp_path):
    with pytest.raises(ConfigError, match="no map files"):
        resolve_maps(str(tmp_path))
    for k in (3, 12, 7):
        save_npy(generate_dungeon(k, tiles=8), tmp_path / f"{k}.npy")
    (tmp_path / "notes.txt").write_text("not a map")
    assert [m.key for m in resolve_maps(str(tmp_path))] == ["3", "7", "12"]  # numeric order
    assert [m.key for m in resolve_maps(str(tmp_path), map_range="5-12")] == ["7", "12"]
    assert [m.key for m in resolve_maps(str(tmp_path), limit=1)] == ["3"]
    assert [m.key for m in resolve_maps("generated:3")] == ["generated:0", "generated:1", "generated:2"]
    with pytest.raises(ConfigError):
        resolve_maps("generated:zero")
    with pytest.raises(ConfigError, match="no such folder"):
        resolve_maps(str(tmp_path / "missing"))
    with pytest.raises(ConfigError, match="map range"):
        resolve_maps(str(tmp_path), map_range="12-5")


def test_evaluation_writes_csv_trace_and_a_summary_that_agree(tmp_path):
    summary = make_eval(tmp_path).run()
    rows = csv_rows(tmp_path / "runs.csv")
    assert len(rows) == 4 and list(rows[0]) == CSV_FIELDS
    assert ({(r["map"], r["n"], r["run"]) for r in rows}
            == {(f"generated:{m}", str(n), "0") for m in (0, 1) for n in (2, 3)})
    disk = json.loads((tmp_path / "summary.json").read_text())
    assert disk == json.loads(json.dumps(summary))
    assert disk["complete"] and disk["runs_done"] == 4
    for n in ("2", "3"):
        mine = [r for r in rows if r["n"] == n]
        assert disk["by_n"][n]["runs"] == len(mine)
        assert disk["by_n"][n]["successes"] == sum(int(r["success"]) for r in mine)
        assert disk["by_n"][n]["mean_length_reached"] == pytest.approx(
            np.mean([float(r["trajectory_length"]) for r in mine]))
        counted = [float(r["trajectory_length"]) if r["success"] == "1" else float(r["max_length"]) for r in mine]
        assert disk["by_n"][n]["mean_length"] == pytest.approx(np.mean(counted))
    traces = [json.loads(line) for line in (tmp_path / "trace.jsonl").read_text().splitlines()]
    assert len(traces) == 4
    by_key = {(r["map"], int(r["n"])): r for r in rows}
    for t in traces:
        r = by_key[(t["map"], t["n"])]
        assert len(t["length"]) == int(r["steps"]) + 1 == len(t["cleared_rate"])
        assert t["length"][-1] == pytest.approx(float(r["trajectory_length"]), abs=1e-3)
        assert t["cleared_rate"][-1] == pytest.approx(float(r["cleared_rate"]), abs=1e-4)
        assert all(b >= a for a, b in zip(t["length"], t["length"][1:]))


def test_an_interrupted_evaluation_resumes_without_redoing_or_duplicating(tmp_path, monkeypatch):
    real = harness.run_episode
    calls = []

    def flaky(task, on_step=None):
        calls.append(task.key)
        if len(calls) == 3:
            raise KeyboardInterrupt  # the user pressed Ctrl-C during the third run
        return real(task, on_step)

    monkeypatch.setattr(harness, "run_episode", flaky)
    with pytest.raises(KeyboardInterrupt):
        make_eval(tmp_path).run()
    first = csv_rows(tmp_path / "runs.csv")
    assert len(first) == 2
    interrupted = json.loads((tmp_path / "summary.json").read_text())
    assert not interrupted["complete"] and interrupted["wall_s"] > 0

    # a crash mid-write leaves a torn last line; it must be dropped, not duplicated or kept
    with open(tmp_path / "runs.csv", "a") as f:
        f.write("generated:1,2,0,123,1,55.")
    calls.clear()
    summary = make_eval(tmp_path).run()
    assert len(calls) == 2  # only the two missing runs
    rows = csv_rows(tmp_path / "runs.csv")
    keys = [(r["map"], r["n"], r["run"]) for r in rows]
    assert len(keys) == len(set(keys)) == 4
    assert rows[:2] == first  # finished runs untouched
    assert summary["complete"] and summary["runs_done"] == 4
    assert summary["wall_s"] > interrupted["wall_s"]  # wall time adds up over sessions
    assert len((tmp_path / "trace.jsonl").read_text().splitlines()) == 4

    # nothing left to do: a third call runs nothing and changes nothing
    calls.clear()
    make_eval(tmp_path).run()
    assert calls == [] and csv_rows(tmp_path / "runs.csv") == rows


def test_resume_refuses_different_settings(tmp_path):
    make_eval(tmp_path, agents=(2,), maps="generated:1").run()
    with pytest.raises(ConfigError, match="planner"):
        make_eval(tmp_path, settings=EvalSettings(planner="greedy", max_steps=6, seed=3), agents=(2,),
                  maps="generated:1").run()


def test_runs_replay_exactly_and_workers_agree_with_a_single_process(tmp_path):
    task = EpisodeTask("generated:1", "generated:1", 3, 0, FAST)
    a, b = run_episode(task)["row"], run_episode(task)["row"]
    for k in ("seed", "success", "trajectory_length", "steps", "cleared_rate"):
        assert a[k] == b[k]
    one = make_eval(tmp_path / "one", agents=(3,)).run()
    two = make_eval(tmp_path / "two", agents=(3,), workers=2).run()  # spawn-context process pool
    r1 = sorted((r["map"], r["trajectory_length"], r["cleared_rate"]) for r in read_runs(tmp_path / "one" / "runs.csv"))
    r2 = sorted((r["map"], r["trajectory_length"], r["cleared_rate"]) for r in read_runs(tmp_path / "two" / "runs.csv"))
    assert r1 == r2 and one["by_n"] == two["by_n"]


class FakeRay:
    """Stands in for the ray module: remote functions run when their result is waited for."""

    def __init__(self):
        self.init_args = None
        self.submitted = 0

    def init(self, **kw):
        self.init_args = kw

    def remote(self, fn):
        fake = self

        class Remote:
            def remote(self, *args):
                fake.submitted += 1
                return ("ref", fn, args)

        return Remote()

    def wait(self, refs, num_returns=1):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        _, fn, args = ref
        return fn(*args)


def test_ray_dispatch_runs_the_same_episode_function():
    ray = FakeRay()
    tasks = [EpisodeTask(f"generated:{m}", f"generated:{m}", 2, 0, FAST) for m in range(2)]
    got = []
    dispatch_ray(tasks, "ray://head:10001", got.append, ray_module=ray)
    assert ray.init_args["address"] == "ray://head:10001" and ray.submitted == 2
    local = []
    dispatch_local(tasks, 1, local.append)
    strip = lambda r: {k: v for k, v in r.items() if k != "wall_s"}  # noqa: E731
    assert [strip(g["row"]) for g in got] == [strip(l_["row"]) for l_ in local]


def test_failure_option_stops_one_agent(tmp_path):
    s = EvalSettings(planner="greedy", max_steps=8, seed=1, fail_at_explored=0.0)
    worlds = []
    res = run_episode(EpisodeTask("generated:0", "generated:0", 3, 0, s),
                      on_step=lambda w, o, a: worlds.append(w) if a is None else None)
    k = res["row"]["failed_agent"]
    assert 0 <= k < 3
    assert worlds[-1].metrics["agent_lengths"][k] == 0.0
    assert worlds[-1].failed_agents[k]


def test_summarize_counts():
    rows = [dict(n=3, success=1, trajectory_length=100.0, steps=10, cleared_rate=1.0, end="success", max_length=1000.0),
            dict(n=3, success=0, trajectory_length=1001.0, steps=90, cleared_rate=0.5, end="length", max_length=1000.0)]
    s = summarize(rows)["3"]
    assert s["success_rate"] == 0.5 and s["mean_length"] == pytest.approx(550.0) and s["mean_length_success"] == 100.0
    assert s["mean_length_reached"] == pytest.approx(550.5)
    assert s["ends"] == {"length": 1, "success": 1}


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["eval", "--maps", str(empty), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no map files" in err and len(err.splitlines()) == 1
    assert main(["eval", "--maps", "generated:1", "--speed", "warp", "--out", str(tmp_path / "o")]) == 2
    assert "--speed" in capsys.readouterr().err
    assert main(["eval", "--maps", "generated:1", "--planner", "nope", "--out", str(tmp_path / "o")]) == 2


def test_cli_eval_prints_the_table_and_writes_the_plot(tmp_path, capsys):
    out = tmp_path / "ev"
    rc = main(["eval", "--planner", "random", "--agents", "2", "--maps", "generated:2", "--max-steps", "5",
               "--seed", "1", "--out", str(out), "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "planner random" in text and "%" in text
    assert (out / "fig4_cleared_vs_length.png").stat().st_size > 10_000
    assert len(read_runs(out / "runs.csv")) == 2


def test_resolve_maps_from_several_specs(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for folder, names in ((a, ["3", "12", "x"]), (b, ["4"])):
        folder.mkdir()
        for n in names:
            np.save(folder / f"{n}.npy", np.zeros((4, 4), dtype=np.uint8))
    refs = resolve_maps([str(a), str(b / "4.npy"), "generated:1"])
    assert [m.key for m in refs] == ["3", "12", "x", "4", "generated:0"]
    # --map-range filters the folders only; --limit-maps counts across all specs
    assert [m.key for m in resolve_maps([str(a), str(b / "4.npy")], map_range="10-20")] == ["12", "4"]
    assert [m.key for m in resolve_maps([str(a), str(b)], limit=4)] == ["3", "12", "x", "4"]
    np.save(b / "3.npy", np.zeros((4, 4), dtype=np.uint8))
    with pytest.raises(ConfigError, match="the map name '3' comes twice"):
        resolve_maps([str(a), str(b)])
    with pytest.raises(ConfigError, match="map range applies to a folder"):
        resolve_maps([str(b / "4.npy"), "generated:2"], map_range="1-5")
