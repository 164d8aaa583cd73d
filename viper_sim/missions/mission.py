"""The scripting API: load or build a mission, override fields, run it whole or one decision at a time.

    from viper_sim.missions import Mission

    mission = Mission.from_file("missions/demo.yaml", overrides={"team.size": 4})
    result = mission.run(out="out/demo")                # progress on a terminal, report folder
    print(result.summary["true_cleared_rate"])

    m = Mission.from_dict({"map": {"seed": 2, "tiles": 8}, "planner": "greedy"})
    m.add_callback(lambda mission, info: mission.fail_agent(1) if info.step == 5 else None)
    info = m.reset(out="out/scripted")                  # step it yourself, gymnasium style
    while not m.done:
        info = m.step()
    result = m.finish()

Callbacks ``fn(mission, info)`` run after every decision step (``info`` is a
:class:`StepInfo`); they may call :meth:`Mission.fail_agent`, :meth:`Mission.steer_evader`
or :meth:`Mission.stop`, log, or read ``mission.world`` / ``mission.truth_world`` /
``mission.mover`` (``mover.sim`` is the MuJoCo simulation of the flight fidelities).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from viper_sim.episode.runner import EpisodeRunner, StepOutcome, planner_decider, truth_config
from viper_sim.errors import ConfigError
from viper_sim.io_atomic import check_output_path, write_json_atomic
from viper_sim.mavlink.safety import airframe_radius_m, check_fits
from viper_sim.missions import report as rep
from viper_sim.missions.evaders import SimulatedEvaders
from viper_sim.missions.movers import make_mover
from viper_sim.missions.spec import (
    CheckedMission,
    MissionSpec,
    apply_overrides,
    check_mission,
    load_mission,
    mission_to_dict,
)
from viper_sim.pursuit import World, WorldConfig
from viper_sim.pursuit.config import default_max_length
from viper_sim.sim.arena_frame import ArenaFrame
from viper_sim.typed_config import from_dict
from viper_sim.viz.episode_gif import MissionRecorder, save_gif


@dataclass
class StepInfo:
    """What a callback (and ``Mission.step``) gets after a decision step (step 0: after the reset)."""

    step: int
    believed_cleared_rate: float
    true_cleared_rate: float
    false_clear_cells: int
    trajectory_length_m: float
    flight_time_s: float
    detections: list = field(default_factory=list)  # new detections at this step
    outcome: StepOutcome | None = None
    done: bool = False


@dataclass
class MissionResult:
    summary: dict
    out: Path

    @property
    def success(self) -> bool:
        return bool(self.summary["success"])


class ProgressPrinter:
    """Decision steps, cleared rate, flight time: one rewritten line on a terminal, else a line every 10 steps."""

    def __init__(self, stream=None, max_steps: int = 128):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.max_steps = max_steps
        self.t0 = time.perf_counter()

    def __call__(self, mission: "Mission", info: StepInfo) -> None:
        dry = mission.spec.flight.fidelity == "mavlink" and mission.spec.vehicles.dry_run
        line = ("DRY RUN (nothing flies) | " if dry else "") + (
                f"step {info.step:>3}/{self.max_steps} | cleared {100 * info.believed_cleared_rate:5.1f} % believed, "
                f"{100 * info.true_cleared_rate:5.1f} % true | length {info.trajectory_length_m:6.1f} m | "
                f"flight {info.flight_time_s:6.1f} s | {time.perf_counter() - self.t0:5.1f} s wall")
        if self.tty:
            self.stream.write("\r" + line + ("\n" if info.done else ""))
            self.stream.flush()
        elif info.done or info.step % 10 == 0:
            print(line, file=self.stream, flush=True)


class Mission:
    """One mission: a validated :class:`MissionSpec` plus the state of its run."""

    def __init__(self, spec: MissionSpec, base_dir: str | Path = ".", where: str = "mission"):
        if not isinstance(spec, MissionSpec):
            raise ConfigError(f"Mission(spec): expected a MissionSpec, got {type(spec).__name__}.")
        self.spec, self.base_dir, self.where = spec, Path(base_dir), where
        self.callbacks: list[Callable] = []
        self._runner: EpisodeRunner | None = None
        self._finished: MissionResult | None = None

    # ------------------------------------------------------------------ building
    @classmethod
    def from_file(cls, path: str | Path, overrides: dict | None = None) -> "Mission":
        path = Path(path)
        return cls(load_mission(path, overrides), base_dir=path.resolve().parent, where=path.name)

    @classmethod
    def from_dict(cls, data: dict, overrides: dict | None = None, where: str = "mission") -> "Mission":
        spec = from_dict(MissionSpec, data, where)
        return cls(apply_overrides(spec, overrides or {}, where), where=where)

    def override(self, key: str, value) -> "Mission":
        """A new Mission with the dotted field ``key`` set (``m.override("flight.fidelity", "ideal")``)."""
        m = Mission(apply_overrides(self.spec, {key: value}, self.where), self.base_dir, self.where)
        m.callbacks = list(self.callbacks)
        return m

    def validate(self) -> CheckedMission:
        """Every schema and cross-field rule (files, starts, checkpoint), with nothing run or written."""
        return check_mission(self.spec, self.base_dir, self.where)

    def check_fit(self) -> str | None:
        """For a fidelity that flies: ConfigError (naming the drone and the wall) unless each drone fits at its start
        and along its first leg (the planner's first decision), airframe radius plus margin (``vehicles.
        safety_margin_m`` for MAVLink vehicles) against the arena's walls; returns what was checked."""
        sp, fl = self.spec, self.spec.flight
        if fl.fidelity == "ideal" or fl.wall_height_m < fl.altitude_m:
            return None   # teleporting, or walls the drones fly over (a mock-up arena's markers)
        checked = self.validate()
        world = World(checked.occ, self._world_config(checked.occ), seed=sp.seed)
        obs = world.reset(start_nodes=checked.start_nodes, seed=sp.seed)
        starts = np.asarray(world.agent_xy, float).copy()
        planner = checked.planner.planner  # resolved once, when the mission was checked
        planner.reset(sp.seed)
        targets = world.layout.xy[world.resolve_actions(planner_decider(planner, world)(obs))]
        margin = sp.vehicles.safety_margin_m if fl.fidelity == "mavlink" else 0.0
        where = f"{self.where}: "
        try:
            check_fits(checked.occ, starts, fl.arena_scale, sp.team.airframe, margin)
            check_fits(checked.occ, starts, fl.arena_scale, sp.team.airframe, margin, what="first leg",
                       ends_map_xy=targets)
        except ConfigError as exc:
            raise ConfigError(where + str(exc)) from None
        need = airframe_radius_m(sp.team.airframe) + margin
        return f"each {sp.team.airframe} fits at its start and along its first leg ({need:.3f} m from every wall)"

    def add_callback(self, fn: Callable) -> None:
        if not callable(fn):
            raise ConfigError(f"Mission.add_callback: expected a function fn(mission, info), got "
                              f"{type(fn).__name__}.")
        self.callbacks.append(fn)

    def _need_reset(self, what: str) -> None:
        if self._runner is None:
            raise ConfigError(f"Mission.{what}: the mission has not started; call reset() (or run()) first.")

    # ------------------------------------------------------------------ state
    @property
    def world(self):
        return self._runner.world if self._runner else None

    @property
    def truth_world(self):
        """The world stepped on the true positions (the planner's world when agents teleport)."""
        if self._runner is None:
            return None
        return self._runner.truth_world if self._runner.truth_world is not None else self._runner.world

    @property
    def mover(self):
        return self._runner.mover if self._runner else None

    @property
    def evaders(self):
        self._need_reset("evaders")
        return self._evaders

    @property
    def done(self) -> bool:
        return self._runner is None or self._runner.done

    # ------------------------------------------------------------------ running
    def _world_config(self, occ) -> WorldConfig:
        sp = self.spec
        max_length = sp.limits.max_length_m if sp.limits.max_length_m is not None else default_max_length(occ)
        world_kw = {} if sp.map.sensor_range_m is None else {"sensor_range": sp.map.sensor_range_m}
        return WorldConfig(n_agents=sp.team.size, evader_speed=sp.evader.speed_m_per_step, known_map=sp.map.known,
                           max_length=float(max_length), max_steps=sp.limits.max_steps, failures=tuple(sp.failures),
                           **world_kw)

    def start_xy(self) -> np.ndarray:
        """(team.size, 2) map metres where the team starts: ``team.starts`` snapped to viewpoints, or the
        world's draw from the mission's seed (what ``viper-sim vehicle --mission`` stands its drones on)."""
        checked = self.validate()
        world = World(checked.occ, self._world_config(checked.occ), seed=self.spec.seed)
        world.reset(start_nodes=checked.start_nodes, seed=self.spec.seed)
        return np.asarray(world.agent_xy, float).copy()

    def reset(self, out: str | Path | None = None) -> StepInfo:
        """Validate, create the report folder, build the worlds, planner and mover, and take off."""
        self._t0 = time.perf_counter()
        sp = self.spec
        self.out = check_output_path(out if out is not None else sp.outputs.dir, "dir")
        checked = self.validate()  # before anything is created
        self.checked = checked
        planner = checked.planner.planner  # resolved once, when the mission was checked
        planner.reset(sp.seed)
        occ = checked.occ
        cfg = self._world_config(occ)
        world = World(occ, cfg, seed=sp.seed)
        flight = sp.flight.fidelity != "ideal"
        truth = World(occ, truth_config(cfg), seed=sp.seed) if flight else None
        self.report = rep.ReportWriter(self.out, mission_to_dict(sp))
        self._render_s = 0.0
        self._recorder = None
        if sp.outputs.gif_2d:
            # believed and true side by side (one panel when the agents teleport), each at least 500 px wide
            self._recorder = MissionRecorder(truth, title=f"{sp.name}: {sp.planner}, {sp.flight.fidelity}")
        mover = make_mover(checked, sp.seed, record_video=sp.outputs.video_3d and flight, tlog_dir=self.out / "tlogs")
        self._runner = EpisodeRunner(world, planner_decider(planner, world), mover, truth,
                                     on_decision=self._on_decision,
                                     clearing_k=sp.sensing.k_sigma if sp.sensing.clearing == "conservative" else None)
        self._outside_bound = []  # (step, agent) whose true position lay outside k_sigma x its sigma
        self._evaders = SimulatedEvaders(sp.evader.simulated, occ, sp.seed)
        self._flight_s = self._plan_s = self._world_s = 0.0
        self._false_union = np.zeros(occ.shape, dtype=bool)
        self._false_last = np.zeros(occ.shape, dtype=bool)   # the last step's false clearance
        self._agent_paths = []  # ideal: agent positions after every step
        self._finished = None
        try:
            start_nodes = checked.start_nodes
            if hasattr(mover, "locate"):   # vehicles the toolkit did not start may say where the team starts
                start_nodes = mover.locate(world.layout, start_nodes)
            self._runner.reset(start_nodes=start_nodes, seed=sp.seed)
        except BaseException:
            mover.close()
            raise
        if self._runner.start_arrival is not None:
            self._flight_s += self._runner.start_arrival.flight_s
        self._evaders.place(self.truth_world)
        self._agent_paths.append(np.asarray(world.agent_xy, float).copy())
        self._plan = [np.asarray(world.agent_xy, float).copy()]   # the starts, then each step's viewpoints
        self._start_rates = (float(world.metrics["cleared_rate"]), float(self.truth_world.metrics["cleared_rate"]))
        info = StepInfo(0, *self._start_rates, 0, 0.0, self._flight_s, done=self.done)
        self._write_status()
        return info

    def _on_decision(self, world, obs, actions) -> None:
        if actions is not None:   # where the team is sent this step: the plan (plan.csv, the Crazyflie export)
            self._plan.append(np.asarray(world.layout.xy[world.resolve_actions(actions)], float).copy())
        if self._recorder is not None:
            self._record_frame(world, obs, actions)

    def _record_frame(self, world, obs, actions) -> None:
        t0 = time.perf_counter()
        self._recorder(world, obs, actions)
        self._render_s += time.perf_counter() - t0

    def step(self) -> StepInfo:
        """One decision step: plan, move, update both worlds, detect evaders, record the row, run callbacks."""
        if self._runner is None:
            raise ConfigError("Mission.step: call reset() first.")
        if self.done:
            raise ConfigError("Mission.step: the mission is over; call finish() for the report.")
        r = self._runner
        out = r.step()
        self._plan_s += out.plan_s
        self._world_s += out.world_s
        truth = self.truth_world
        m, tm = r.world.metrics, truth.metrics
        if out.arrival is not None:
            self._flight_s += out.arrival.flight_s
            errs = np.linalg.norm(out.arrival.believed_xy - out.arrival.true_xy, axis=1)
            err = float(np.max(errs))
            sigma = out.arrival.believed_sigma
            if sigma is not None:  # how often the k-sigma bound conservative clearing relies on fails
                bound = self.spec.sensing.k_sigma * np.asarray(sigma, float)
                self._outside_bound += [(out.step, int(i)) for i in np.flatnonzero(errs > bound)]
        else:
            err, sigma = 0.0, None
        if out.false_clear_mask is not None:
            self._false_union |= out.false_clear_mask
            self._false_last = out.false_clear_mask.copy()
        self._agent_paths.append(np.asarray(truth.agent_xy, float).copy())
        new = self._evaders.update(truth, out.step)
        if self.spec.limits.wall_time_s is not None and time.perf_counter() - self._t0 > self.spec.limits.wall_time_s:
            r.stop("wall_time", f"limits.wall_time_s = {self.spec.limits.wall_time_s:g} s passed")
        row = {
            "step": out.step,
            "trajectory_length_m": round(float(m["trajectory_length"]), 4),
            "true_trajectory_length_m": round(float(tm["trajectory_length"]), 4),
            "believed_cleared_rate": round(float(m["cleared_rate"]), 6),
            "true_cleared_rate": round(float(tm["cleared_rate"]), 6),
            "false_clear_cells": out.false_clear_cells,
            "explored_rate": round(float(m["explored_rate"]), 6),
            "recontaminated_cells": int(m["recontaminated"]),
            "flight_s": round(out.arrival.flight_s, 3) if out.arrival is not None else 0.0,
            "max_position_error_m": round(err, 4),
            "max_position_sigma_m": round(float(np.max(sigma)), 4) if sigma is not None else "",
            "failed_agents": " ".join(str(i) for i in np.flatnonzero(r.world.failed_agents)),
            "detections": " ".join(str(d["evader"]) for d in new),
            "end": r.end or "",
        }
        self.report.add_step(row, self._status())
        info = StepInfo(out.step, float(m["cleared_rate"]), float(tm["cleared_rate"]), out.false_clear_cells,
                        float(m["trajectory_length"]), self._flight_s, new, out, self.done)
        for fn in self.callbacks:
            fn(self, info)
        return info

    def run(self, out: str | Path | None = None, progress: bool | Callable | None = None) -> MissionResult:
        """Reset, step to the end, write the report. Ctrl-C stops cleanly with a partial report (end: interrupted)."""
        self.reset(out)
        if progress is None or progress is True:
            progress = ProgressPrinter(max_steps=self.spec.limits.max_steps)
        try:
            while not self.done:
                info = self.step()
                if progress:
                    progress(self, info)
        except KeyboardInterrupt:
            if isinstance(progress, ProgressPrinter) and progress.tty:
                progress.stream.write("\n")  # end the rewritten progress line
            self.stop("interrupted", "stopped by Ctrl-C (SIGINT); the report holds the steps finished before it")
        return self.finish()

    # ------------------------------------------------------------------ events
    def fail_agent(self, agent: int) -> None:
        """Agent ``agent`` is lost from the next step on: it neither moves nor senses (a lost drone hovers)."""
        self._need_reset(f"fail_agent({agent!r})")
        n = self.spec.team.size
        if isinstance(agent, bool) or not isinstance(agent, (int, np.integer)) or not 0 <= int(agent) < n:
            raise ConfigError(f"Mission.fail_agent({agent!r}): expected an agent index in 0..{n - 1}.")
        mask = np.zeros(n, dtype=bool)
        mask[int(agent)] = True
        self._runner.world.apply_failures(also=mask)
        if self._runner.truth_world is not None and not self._runner.truth_world.done:
            self._runner.truth_world.apply_failures(also=mask)

    def steer_evader(self, index: int, xy) -> None:
        """Move simulated evader ``index`` to the map point ``xy`` (it must be contaminated there)."""
        what = f"Mission.steer_evader({index!r}, {xy!r})"
        self._need_reset(what.removeprefix("Mission."))
        k = len(self._evaders)
        if k == 0:
            raise ConfigError(f"{what}: this mission has no simulated evaders (evader.simulated is empty); add one, "
                              "e.g. evader: {simulated: [{kind: random_walk}]}.")
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= int(index) < k:
            raise ConfigError(f"{what}: expected an evader index in 0..{k - 1}.")
        try:
            point = np.asarray(xy, dtype=float)
        except (TypeError, ValueError):
            point = np.zeros(0)
        if point.shape != (2,) or not np.isfinite(point).all():
            raise ConfigError(f"{what}: expected a finite (x, y) map point in metres.")
        self._evaders.steer(int(index), point.tolist(), self.truth_world)

    def stop(self, reason: str = "stopped", detail: str = "") -> None:
        if self._runner is not None:
            self._runner.stop(reason, detail)

    # ------------------------------------------------------------------ the report
    def _status(self) -> dict:
        w = self._runner.world
        return {"state": "running", "steps": int(w.metrics["steps"]), "end": self._runner.end,
                "believed_cleared_rate": float(w.metrics["cleared_rate"]),
                "true_cleared_rate": float(self.truth_world.metrics["cleared_rate"])}

    def _write_status(self) -> None:
        write_json_atomic(self.out / rep.STATUS, self._status())

    def finish(self) -> MissionResult:
        """Close the mover and write the rest of the report, ``summary.json`` last. Safe to call twice."""
        if self._finished is not None:
            return self._finished
        if self._runner is None:
            raise ConfigError("Mission.finish: the mission was never started (call reset() or run()).")
        r, sp = self._runner, self.spec
        if r.end is None:
            r.stop("stopped", "finished before the world's end")
        if r.on_decision is not None:
            r.on_decision(r.world, r.observations, None)  # the last frame of the 2D GIF
        mover = r.mover
        t_render = time.perf_counter()
        traj_rows, paths_true, paths_believed, drift = self._trajectories(mover)
        self.report.write_trajectories(traj_rows)
        self.report.write_detections(self._evaders.detections)
        self.report.write_plan(self._plan)
        files = {"steps": rep.STEPS, "trajectories": rep.TRAJECTORIES, "detections": rep.DETECTIONS,
                 "mission": rep.MISSION, "plan": rep.PLAN}
        title = f"{sp.name}: {sp.planner}, {sp.flight.fidelity}, seed {sp.seed}"
        if sp.outputs.plots:
            rep.plot_cleared(self.report.rows, self._start_rates, self.out / rep.PLOT_CLEARED, title)
            rep.plot_map(self.checked.occ, paths_true, paths_believed,
                         self._false_union if r.truth_world is not None else None, self.out / rep.PLOT_MAP, title,
                         self._evaders.detections, false_last=self._false_last if r.truth_world is not None else None,
                         arena_scale=sp.flight.arena_scale if sp.flight.fidelity != "ideal" else None)
            files.update(plot_cleared=rep.PLOT_CLEARED, plot_map=rep.PLOT_MAP)
        if self._recorder is not None and self._recorder.frames:
            save_gif(self._recorder.frames, self.out / rep.GIF_2D)
            files["gif_2d"] = rep.GIF_2D
        self._render_s += time.perf_counter() - t_render
        if hasattr(mover, "render_video") and sp.outputs.video_3d:
            frames = mover.render_video(sp.outputs.video_frames, sp.outputs.video_size)
            if frames:
                t0 = time.perf_counter()
                rep.save_rgb_gif(frames, self.out / rep.GIF_3D)
                mover.timings["rendering"] = mover.timings.get("rendering", 0.0) + time.perf_counter() - t0
                files["video_3d"] = rep.GIF_3D
        for name in getattr(mover, "tlog_files", lambda: [])():
            files.setdefault("tlogs", []).append(name)
        files.update(status=rep.STATUS, summary=rep.SUMMARY)   # the report lists exactly what it wrote
        mover.close()
        landing = getattr(mover, "landing", None)
        if landing is not None and not landing["ok"]:   # a vehicle still armed: said whatever ended the mission
            if r.end in ("crash", "timeout", "link_lost", "refused"):
                r.end_detail = f"{r.end_detail}; then the landing failed: {landing['detail']}"
            else:
                r.end, r.end_detail = "land_failed", landing["detail"]
        summary = self._summary(files, drift)
        summary.update(getattr(mover, "report_extras", dict)())
        self.report.write_summary(summary)
        self._finished = MissionResult(summary, self.out)
        return self._finished

    def _trajectories(self, mover):
        """Trajectory CSV rows, per-agent true / believed paths (map metres) for the plot, and drift statistics."""
        n = self.spec.team.size
        rows = []
        if getattr(mover, "traj_t", None):
            t = np.asarray(mover.traj_t)
            pt, pb = np.asarray(mover.traj_true), np.asarray(mover.traj_believed)  # (T, n, 3) arena metres
            to_map = ArenaFrame(self.spec.flight.arena_scale).arena_to_map
            mt, mb = to_map(pt), to_map(pb)    # map metres (heights stay arena metres)
            for k in range(len(t)):
                for i in range(n):
                    rows.append({"t_s": round(float(t[k]), 3), "agent": i,
                                 "true_x": round(mt[k, i, 0], 4), "true_y": round(mt[k, i, 1], 4),
                                 "true_z": round(pt[k, i, 2], 4), "believed_x": round(mb[k, i, 0], 4),
                                 "believed_y": round(mb[k, i, 1], 4), "believed_z": round(pb[k, i, 2], 4)})
            paths_true = [mt[:, i, :2] for i in range(n)]
            paths_believed = [mb[:, i, :2] for i in range(n)]
            err = np.linalg.norm(pb[:, :, :2] - pt[:, :, :2], axis=2)  # (T, n) arena metres
            dist = np.linalg.norm(np.diff(pt[:, :, :2], axis=0), axis=2).sum(0)
            final = err[-1]
            if not getattr(mover, "measures_truth", True):   # telemetry only: nothing to compare it with
                return rows, paths_true, paths_believed, {
                    "measured": False, "why": mover.drift_why, "distance_flown_m": float(dist.sum())}
            drift = {"measured": True,"final_error_m": final.tolist(), "final_error_m_mean": float(final.mean()),
                     "final_error_m_max": float(final.max()), "rms_error_m": float(np.sqrt(np.mean(err ** 2))),
                     "distance_flown_m": float(dist.sum()), "distance_flown_m_per_agent": dist.tolist(),
                     "error_pct_of_distance": float(100 * final.sum() / dist.sum()) if dist.sum() > 1e-9
                     else None,
                     # each agent's final error as a share of its own distance flown (None: it did not move)
                     "error_pct_of_own_distance": [float(100 * e / d) if d > 1e-9 else None
                                                   for e, d in zip(final, dist)],
                     "units": "arena metres (map metres x flight.arena_scale)"}
            return rows, paths_true, paths_believed, drift
        paths = np.asarray(self._agent_paths)  # (steps + 1, n, 2): the agents' nodes after every step
        for k in range(len(paths)):
            for i in range(n):
                rows.append({"t_s": k, "agent": i,
                             "true_x": round(paths[k, i, 0], 4), "true_y": round(paths[k, i, 1], 4),
                             "true_z": 0.0, "believed_x": round(paths[k, i, 0], 4),
                             "believed_y": round(paths[k, i, 1], 4), "believed_z": 0.0})
        return rows, [paths[:, i] for i in range(n)], [paths[:, i] for i in range(n)], None

    def _summary(self, files: dict, drift: dict | None) -> dict:
        r, sp = self._runner, self.spec
        w, truth = r.world, self.truth_world
        m, tm = w.metrics, truth.metrics
        rows = self.report.rows
        false_steps = [int(row["step"]) for row in rows if int(row["false_clear_cells"]) > 0]
        mover = r.mover
        crashes = [{"drone": int(e.drone), "time_s": float(e.time), "other": str(e.other)}
                   for e in getattr(mover, "crash_events", [])]
        t = {"planning": self._plan_s, "world_2d": self._world_s}
        t.update({k: float(v) for k, v in getattr(mover, "timings", {}).items()})
        t["rendering"] = t.get("rendering", 0.0) + self._render_s
        t.setdefault("mavlink", 0.0)
        t["total"] = time.perf_counter() - self._t0
        map_name = self.spec.map.file or f"generated seed {sp.map.seed} ({sp.map.tiles} x {sp.map.tiles} tiles)"
        return {
            "mission": sp.name,
            "complete": r.end != "interrupted",
            "success": bool(w.success),
            "true_success": bool(truth.success),
            "end": r.end,
            "end_detail": r.end_detail,
            "map": map_name,
            "team_size": sp.team.size,
            "airframe": sp.team.airframe,
            "planner": sp.planner,
            "fidelity": sp.flight.fidelity,
            "seed": sp.seed,
            "steps": int(m["steps"]),
            "trajectory_length_m": float(m["trajectory_length"]),
            "true_trajectory_length_m": float(tm["trajectory_length"]),
            "believed_cleared_rate": float(m["cleared_rate"]),
            "true_cleared_rate": float(tm["cleared_rate"]),
            "explored_rate": float(m["explored_rate"]),
            "false_clearance_steps": false_steps,
            "max_false_clear_cells": max((int(row["false_clear_cells"]) for row in rows), default=0),
            "false_clear_cells_ever": int(self._false_union.sum()),
            "clearing": sp.sensing.clearing,
            "k_sigma": sp.sensing.k_sigma,
            # agent-steps whose true position lay outside k_sigma x the estimator's sigma (None: no estimator)
            "k_sigma_bound_failures": (None if not any(row.get("max_position_sigma_m", "") != "" for row in rows)
                                       else {"agent_steps": len(self._outside_bound),
                                             "of_agent_steps": len(rows) * sp.team.size,
                                             "steps": sorted({s for s, _ in self._outside_bound})}),
            "failed_agents": np.flatnonzero(w.failed_agents).tolist(),
            "drift": drift,
            "flight_time_s": self._flight_s,
            "crashes": crashes,
            "evaders": len(self._evaders),
            "detections": list(self._evaders.detections),
            "undetected_evaders": [e.index for e in self._evaders.evaders if e.detected_step is None],
            "timing_s": t,
            "files": files,
        }

    def __enter__(self) -> "Mission":
        return self

    def __exit__(self, *exc) -> None:
        if self._runner is not None and self._finished is None:
            if exc[0] is KeyboardInterrupt:
                self.stop("interrupted", "stopped by Ctrl-C (SIGINT)")
            self.finish()
