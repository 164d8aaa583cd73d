"""The evaluation harness: many episodes, in parallel, resumable, into CSV + JSONL + JSON.

Files in the output folder:

- ``eval_config.json``: the settings that decide the results (planner, evader
  speed, map mode, length limit, seed, failures). A resumed evaluation must match.
- ``runs.csv``: one row per finished run, appended and flushed as each finishes.
  It is the record of what is done: a resumed evaluation skips every
  (map, n, run) key found here and never writes a key twice.
- ``trace.jsonl``: per run, the (trajectory length, cleared rate) after every step
  (for the Fig. 4 plot). Written before the CSV row, so every CSV row has its trace.
- ``summary.json``: success rate and mean trajectory length per team size, from the
  CSV rows of the requested runs (rewritten atomically as runs finish); ``wall_s`` is
  the wall time summed over all sessions of a resumed evaluation.

Seeds: run (map, n, run) uses ``SeedSequence([seed, crc32(map key), n, run])`` for
the start nodes (the world's own draw near the start marker), the planner and the
choice of a failing agent, so any run replays alone, in any order, on any worker.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable

import numpy as np

from viper_sim.episode.runner import EpisodeRunner, planner_decider
from viper_sim.errors import ConfigError
from viper_sim.evaluation.map_sources import MapRef, load_map_source
from viper_sim.evaluation.records import (  # noqa: F401 (read_summary: re-exported for callers of the harness)
    CONFIG_NAME,
    CSV_FIELDS,
    CSV_NAME,
    SUMMARY_NAME,
    TRACE_NAME,
    read_runs,
    read_summary,
    read_traces,
    row_key,
    rows_to_csv,
    unreadable,
)
from viper_sim.io_atomic import make_dirs, write_json_atomic, write_text_atomic
from viper_sim.learning import search_teacher  # noqa: F401 (fills the registry's teacher: entry)
from viper_sim.planners import make_planner
from viper_sim.pursuit import AgentFailure, World, WorldConfig
from viper_sim.pursuit.config import default_max_length
from viper_sim.typed_config import Checked, bounds


def parse_speed(spec: str) -> float | None:
    """'unbounded' -> None; 'bounded:V' -> V metres per decision step (V > 0)."""
    s = str(spec).strip()
    if s == "unbounded":
        return None
    if s.startswith("bounded:"):
        try:
            v = float(s[len("bounded:"):])
        except ValueError:
            v = float("nan")
        if math.isfinite(v) and v > 0:
            return v
    raise ConfigError(f"speed {spec!r}: expected 'unbounded' or 'bounded:V' with V a positive number "
                      "of metres per step.")


def speed_label(speed: float | None) -> str:
    return "unbounded" if speed is None else f"bounded:{speed:g}"


@dataclass(frozen=True)
class EvalSettings(Checked):
    """What decides an episode's outcome besides the map, the team size and the run index."""

    WHAT = "evaluation"

    planner: str = "durham"
    speed: float | None = field(default=None, metadata=bounds(0, lo_open=True))  # m per step; None: unbounded
    known_map: bool = False
    # None: 1000 m, or 3000 m for maps larger than 100 m
    max_length: float | None = field(default=None, metadata=bounds(0, lo_open=True))
    max_steps: int = field(default=128, metadata=bounds(1))
    fail_at_explored: float | None = field(default=None, metadata=bounds(0, 1))
    seed: int = 0
    trace: bool = True


@dataclass(frozen=True)
class EpisodeTask:
    map_key: str
    map_source: str
    n_agents: int
    run: int
    settings: EvalSettings

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.map_key, self.n_agents, self.run)


def episode_seed(seed: int, map_key: str, n_agents: int, run: int) -> int:
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(map_key.encode()), int(n_agents), int(run)])
    return int(ss.generate_state(1)[0])


_PLANNER_CACHE: dict[str, object] = {}


def _planner(spec: str):
    if spec not in _PLANNER_CACHE:  # a policy checkpoint is loaded once per process
        _PLANNER_CACHE[spec] = make_planner(spec)
    return _PLANNER_CACHE[spec]


def build_world(occ, n_agents: int, settings: EvalSettings, ep_seed: int):
    """The world of one run (with its failing agent, if any) and that agent's index (-1: none)."""
    max_length = settings.max_length if settings.max_length is not None else default_max_length(occ)
    failures = ()
    failed_agent = -1
    if settings.fail_at_explored is not None:
        failed_agent = int(np.random.default_rng([ep_seed, 7]).integers(n_agents))
        failures = (AgentFailure(failed_agent, at_explored=float(settings.fail_at_explored)),)
    cfg = WorldConfig(
        n_agents=int(n_agents),
        evader_speed=settings.speed,
        known_map=bool(settings.known_map),
        max_length=float(max_length),
        max_steps=int(settings.max_steps),
        failures=failures,
    )
    return World(occ, cfg, seed=ep_seed), failed_agent, float(max_length)


def run_episode(task: EpisodeTask, on_step: Callable | None = None) -> dict:
    """Play one run to the end; return {'row': CSV row dict, 'trace': {...}}. Top-level, so workers can pickle it.

    on_step(world, observations, actions) is called before every step (for pictures).
    """
    t0 = time.perf_counter()
    s = task.settings
    occ = load_map_source(task.map_source)
    ep_seed = episode_seed(s.seed, task.map_key, task.n_agents, task.run)
    world, failed_agent, max_length = build_world(occ, task.n_agents, s, ep_seed)
    planner = _planner(s.planner)
    planner.reset(ep_seed)
    # the one episode loop (agents teleport between viewpoints)
    runner = EpisodeRunner(world, planner_decider(planner, world), on_decision=on_step)
    runner.reset(seed=ep_seed)
    end = runner.run()
    lengths, cleared = runner.trace_length, runner.trace_cleared
    m = world.metrics
    success = bool(world.success)
    length = float(m["trajectory_length"])
    steps = int(m["steps"])
    row = {
        "map": task.map_key,
        "n": task.n_agents,
        "run": task.run,
        "seed": ep_seed,
        "success": int(success),
        "trajectory_length": round(length, 4),
        "steps": steps,
        "cleared_rate": round(float(m["cleared_rate"]), 6),
        "explored_rate": round(float(m["explored_rate"]), 6),
        "end": end,
        "max_length": max_length,
        "failed_agent": failed_agent,
        "planner": s.planner,
        "speed": speed_label(s.speed),
        "map_mode": "known" if s.known_map else "unknown",
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    trace = {"map": task.map_key, "n": task.n_agents, "run": task.run, "success": int(success),
             "length": [round(x, 3) for x in lengths], "cleared_rate": [round(x, 5) for x in cleared]}
    return {"row": row, "trace": trace if s.trace else None}


def length_as_counted(row: dict) -> float:
    """A run's length the paper's way: a failed run counts as its length budget, whatever length it stopped at."""
    return float(row["trajectory_length"]) if int(row["success"]) else float(row["max_length"])


def summarize(rows: list[dict]) -> dict:
    """Per team size: runs, successes, success rate and three mean trajectory lengths.

    ``mean_length`` is the paper's (failed runs count as the budget ``max_length``), ``mean_length_reached``
    the mean of the lengths the runs actually reached, ``mean_length_success`` the mean over successful runs.
    """
    by_n: dict[str, dict] = {}
    for n in sorted({int(r["n"]) for r in rows}):
        rs = [r for r in rows if int(r["n"]) == n]
        ok = [r for r in rs if int(r["success"])]
        by_n[str(n)] = {
            "runs": len(rs),
            "successes": len(ok),
            "success_rate": len(ok) / len(rs),
            "mean_length": float(np.mean([length_as_counted(r) for r in rs])),
            "mean_length_reached": float(np.mean([float(r["trajectory_length"]) for r in rs])),
            "mean_length_success": float(np.mean([float(r["trajectory_length"]) for r in ok])) if ok else None,
            "mean_steps": float(np.mean([int(r["steps"]) for r in rs])),
            "mean_cleared_rate": float(np.mean([float(r["cleared_rate"]) for r in rs])),
            "ends": {e: sum(1 for r in rs if r["end"] == e) for e in sorted({r["end"] for r in rs})},
        }
    return by_n


# ---------------------------------------------------------------- dispatch


def dispatch_local(tasks: list, workers: int, on_result: Callable[[dict], None], fn: Callable | None = None) -> None:
    """Run ``fn(task)`` (default ``run_episode``, looked up at call time) for each task in this process
    (workers <= 1) or in a spawn-context process pool (``fn`` a module-level function: the pool pickles it
    by name; campaigns pass their own)."""
    fn = run_episode if fn is None else fn
    if workers <= 1:
        for t in tasks:
            on_result(fn(t))
        return
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"))
    try:
        futures = [ex.submit(fn, t) for t in tasks]
        for fut in as_completed(futures):
            on_result(fut.result())
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


def dispatch_ray(tasks: list, address: str, on_result: Callable[[dict], None], ray_module=None,
                 fn: Callable | None = None) -> None:
    """Run the same per-task function (``fn``, the per-episode one by default) as Ray tasks on the cluster
    at ``address``."""
    fn = run_episode if fn is None else fn
    if ray_module is None:
        try:
            import ray as ray_module  # noqa: PLC0415
        except ImportError:
            raise ConfigError("ray address: running on a Ray cluster needs the 'ray' package "
                              "(pip install 'ray[default]').") from None
    ray = ray_module
    try:
        ray.init(address=None if address == "local" else address, ignore_reinit_error=True, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise ConfigError(f"ray address {address}: cannot connect to a Ray cluster there ({exc}).") from None
    remote = ray.remote(fn)
    pending = [remote.remote(t) for t in tasks]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            on_result(ray.get(ref))


# ---------------------------------------------------------------- the evaluation


@dataclass
class Evaluation:
    """An evaluation over maps x team sizes x runs, writing into ``out``."""

    maps: list[MapRef]
    agents: list[int]
    runs_per_map: int
    settings: EvalSettings
    out: Path
    workers: int = 1
    ray_address: str | None = None
    maps_spec: str = ""
    progress: bool = True
    log: Callable[[str], None] = field(default=lambda s: print(s, file=sys.stderr, flush=True))

    def tasks(self) -> list[EpisodeTask]:
        # map-major order: an interrupted evaluation has the same maps done for every n
        return [EpisodeTask(m.key, m.source, n, r, self.settings)
                for m in self.maps for r in range(self.runs_per_map) for n in self.agents]

    def _config_record(self) -> dict:
        s = asdict(self.settings)
        s.pop("trace")
        return s

    def _check_config(self) -> None:
        path = self.out / CONFIG_NAME
        mine = self._config_record()
        if path.exists():
            try:
                theirs = json.loads(path.read_text())
            except (OSError, ValueError) as exc:
                raise unreadable(path, "evaluation config", exc) from None
            if not isinstance(theirs, dict):
                raise ConfigError(f"{path}: expected a JSON object of evaluation settings, "
                                  f"got a {type(theirs).__name__}; "
                                  f"remove it or use another output folder.")
            diff = [k for k in mine if theirs.get(k) != mine[k]]
            if diff:
                k = diff[0]
                raise ConfigError(f"{self.out}: holds an evaluation with {k}={theirs.get(k)!r}, not {mine[k]!r}; "
                                  f"use another output folder or the same settings to resume it.")
        else:
            write_json_atomic(path, mine)

    def summary(self, rows: list[dict], wall_s: float | None = None) -> dict:
        wanted = {t.key for t in self.tasks()}
        mine = [r for r in rows if row_key(r) in wanted]
        s = self.settings
        return {
            "planner": s.planner,
            "speed": speed_label(s.speed),
            "map_mode": "known" if s.known_map else "unknown",
            "maps": self.maps_spec,
            "n_maps": len(self.maps),
            "runs_per_map": self.runs_per_map,
            "agents": list(self.agents),
            "seed": s.seed,
            "max_length": s.max_length,
            "max_steps": s.max_steps,
            "fail_at_explored": s.fail_at_explored,
            "runs_total": len(wanted),
            "runs_done": len(mine),
            "runs_expected_per_n": {str(n): len(self.maps) * self.runs_per_map for n in self.agents},
            "complete": len(mine) == len(wanted),
            "mean_length_is": "mean over all runs, a failed run counted as the length budget max_length (the paper's "
                              "convention); mean_length_reached: as reached; mean_length_success: successful runs only",
            "by_n": summarize(mine),
            "csv": CSV_NAME,
            "trace": TRACE_NAME if s.trace else None,
            "wall_s": wall_s,
        }

    def run(self) -> dict:
        csv_path, trace_path, summary_path = self.out / CSV_NAME, self.out / TRACE_NAME, self.out / SUMMARY_NAME
        # Read (and so check) what an earlier session left before anything is created or rewritten.
        rows = read_runs(csv_path)
        old_traces = read_traces(trace_path)
        make_dirs(self.out)
        self._check_config()
        # rewrite both files with only complete, unique records (drops a line cut off by a crash)
        finished = {row_key(r) for r in rows}
        write_text_atomic(csv_path, rows_to_csv(rows))
        traces, seen = [], set()
        for t in old_traces:
            k = (str(t["map"]), int(t["n"]), int(t["run"]))
            if k in finished and k not in seen:
                seen.add(k)
                traces.append(t)
        write_text_atomic(trace_path, "".join(json.dumps(t) + "\n" for t in traces))

        todo = [t for t in self.tasks() if t.key not in finished]
        total = len(self.tasks())
        if finished:
            self.log(f"[eval] resuming: {total - len(todo)} of {total} runs already in {csv_path}")
        # wall time adds up over the sessions of a resumed evaluation
        earlier_s = 0.0
        if finished and summary_path.exists():
            try:
                earlier_s = float(json.loads(summary_path.read_text()).get("wall_s") or 0.0)
            except (OSError, ValueError, TypeError, AttributeError):  # only a figure of the report: start at 0
                earlier_s = 0.0
        t0 = time.perf_counter()

        def elapsed() -> float:
            return round(earlier_s + time.perf_counter() - t0, 2)

        done_here = 0
        write_json_atomic(summary_path, self.summary(rows, wall_s=elapsed()))

        csv_f = open(csv_path, "a", newline="")
        trace_f = open(trace_path, "a")
        writer = csv.DictWriter(csv_f, fieldnames=CSV_FIELDS, lineterminator="\n")
        last_summary = time.perf_counter()

        def on_result(result: dict) -> None:
            nonlocal done_here, last_summary
            row = result["row"]
            if row_key(row) in finished:
                return  # never a key twice (a duplicate delivery from a pool)
            if result.get("trace") is not None:
                trace_f.write(json.dumps(result["trace"]) + "\n")
                trace_f.flush()
            writer.writerow(row)
            csv_f.flush()
            finished.add(row_key(row))
            rows.append(row)
            done_here += 1
            if self.progress:
                el = time.perf_counter() - t0
                left = len(todo) - done_here
                eta = el / done_here * left
                self.log(f"[eval] {total - len(todo) + done_here}/{total} runs | "
                         f"{60 * done_here / max(el, 1e-9):.1f} runs/min | "
                         f"ETA {_fmt_s(eta)} | {row['map']} n={row['n']} run={row['run']}: "
                         f"{'success' if row['success'] else 'fail (' + row['end'] + ')'} "
                         f"{row['trajectory_length']:.1f} m")
            if time.perf_counter() - last_summary > 10.0:
                write_json_atomic(summary_path, self.summary(rows, wall_s=elapsed()))
                last_summary = time.perf_counter()

        try:
            if todo:
                if self.ray_address:
                    dispatch_ray(todo, self.ray_address, on_result)
                else:
                    dispatch_local(todo, self.workers, on_result)
        finally:
            csv_f.close()
            trace_f.close()
            summary = self.summary(rows, wall_s=elapsed())
            write_json_atomic(summary_path, summary)
        return summary


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{(s % 3600) // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"
