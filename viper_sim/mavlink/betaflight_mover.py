"""``flight.fidelity: betaflight``: every drone of a mission flown by its own Betaflight SITL.

A mover beside ``mujoco`` and ``mujoco+flow`` (``episode.Mover``): the MuJoCo scene of the mission's
map with whoop75 drones on the floor at the start nodes, one configured SITL per drone (its own
port set, ``betaflight_run.betaflight_fleet``), and the RC position controller above the firmware
(``betaflight_pilot``) flying each decision step's straight segments on the truth. ``start`` arms
every drone through AUX1 and takes off to the flight altitudes; ``close`` lands and disarms them and
stops the SITLs. The summary gets the firmware version, its build flags, the lockstep rate and the
late steps (``report_extras``).
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

from viper_sim.episode.runner import Arrival
from viper_sim.errors import ConfigError
from viper_sim.mavlink.betaflight_pilot import FlightPlan
from viper_sim.mavlink.betaflight_run import betaflight_fleet

AIRFRAME = "whoop75"
TRAJECTORY_HZ = 10


class BetaflightMover:
    name = "betaflight"
    teleports = False

    def __init__(self, checked, seed: int, on_estimate: bool = False):
        self.spec, self.occ, self.seed = checked.spec, checked.occ, int(seed)
        self.on_estimate = bool(on_estimate)
        self.name = "betaflight+flow" if on_estimate else "betaflight"
        self.estimator = None
        if self.spec.team.airframe != AIRFRAME:
            raise ConfigError(f"flight.fidelity betaflight flies the {AIRFRAME} airframe (controllers/"
                              f"betaflight_whoop.cli is tuned for it); set team.airframe: {AIRFRAME}, "
                              f"got {self.spec.team.airframe!r}.")
        self.timings = {"physics": 0.0, "firmware_wait": 0.0}
        self.traj_t: list[float] = []
        self.traj_true: list[np.ndarray] = []
        self.traj_believed: list[np.ndarray] = []
        self.crash_events: list = []
        self.sim = None
        self._stack = contextlib.ExitStack()
        self.landing = None

    def start(self, start_xy: np.ndarray) -> Arrival:
        from viper_sim.control.flight_stack import build_flight_stack
        from viper_sim.sim.arena_frame import ArenaFrame

        sp, fl = self.spec, self.spec.flight
        n = sp.team.size
        self.altitudes = fl.altitude_m + fl.altitude_step_m * np.arange(n)
        self.frame = ArenaFrame(fl.arena_scale)
        estimator = None
        if self.on_estimate:
            # deferred: the estimator imports OpenCV; only betaflight+flow missions load it
            from viper_sim.estimation.estimator_source import EstimatorSource, mission_anchors
            from viper_sim.estimation.odometry import sensor_suite

            def estimator(sim):
                anchors = mission_anchors(sp.sensors, self.occ, fl.arena_scale)
                return EstimatorSource(sim, list(range(n)), sensor_suite(sp.sensors), seed=self.seed,
                                       texture_quality=1.0 if fl.floor == "noise" else 0.05,
                                       **({} if anchors is None else {"anchors": anchors}))
        # the firmware is the controller: the stack is the scene, its physics and the estimator
        stack = build_flight_stack(self.occ, n, self.frame.map_to_arena(np.asarray(start_xy, float)),
                                   frame=self.frame, airframe=AIRFRAME, controller=None, estimator=estimator,
                                   wall_height=fl.wall_height_m, floor_texture=fl.floor, texture_seed=self.seed,
                                   timestep=0.001)
        self.scene, self.sim, self.estimator = stack.scene, stack.sim, stack.estimator
        plan = FlightPlan(hover_z=float(self.altitudes[0]), speed=fl.speed_mps, accel=fl.accel_mps2,
                          acceptance_radius=fl.acceptance_radius_m)
        t0 = time.perf_counter()
        source = None if self.estimator is None else self.estimator.state
        try:
            self.bridge, self.pilot, self.procs, self.build = self._stack.enter_context(
                betaflight_fleet(self.sim, plan=plan, state_source=source))
        except BaseException:
            self._stack.close()
            raise
        self._t_wall, self._steps0 = time.perf_counter(), self.bridge.steps
        if self.sim.crash_events:  # on the floor at its start node, a hull already touching a mock-up wall
            ev = self.sim.crash_events[0]
            self.crash_events.extend(self.sim.crash_events)
            xy = self.frame.arena_to_map(self.sim.truth().position)[:, :2]
            return Arrival(xy, xy, 0.0, "crash", f"drone {ev.drone} touches {ev.other} on the floor at its start "
                                                 f"node (a larger flight.arena_scale keeps it clear)")
        self.pilot.arm()
        if self.estimator is not None:  # odometry from here: origins at the take-off points
            self.estimator.restart(self.sim)
        self.pilot.take_off()
        s = self.sim.truth().position
        self.pilot.fly([np.array([[p[0], p[1], z]]) for p, z in zip(s, self.altitudes)])
        arrival = self._fly("take-off")
        self.timings["physics"] += time.perf_counter() - t0
        return arrival

    def move(self, targets_xy: np.ndarray, hold: np.ndarray) -> Arrival:
        t0 = time.perf_counter()
        targets = np.c_[self.frame.map_to_arena(np.asarray(targets_xy, float))[:, :2], self.altitudes]
        held = np.asarray(hold, bool)
        if held.any():
            targets[held] = self._believed()[held]
        self.pilot.fly([t[None, :] for t in targets])
        arrival = self._fly("decision step")
        self.timings["physics"] += time.perf_counter() - t0
        return arrival

    def _fly(self, what: str) -> Arrival:
        sim, fl = self.sim, self.spec.flight
        t_start = sim.time
        crashes = len(sim.crash_events)
        every = max(1, int(round(1.0 / (TRAJECTORY_HZ * self.bridge.config.step_s))))

        def record(br):
            if self.estimator is not None:
                self.estimator.step(sim)  # once per physics step, as Flight.run steps its sources
            if br.steps % every == 0:
                p = sim.truth().position
                self.traj_t.append(float(sim.time))
                self.traj_true.append(p)
                self.traj_believed.append(self._believed())

        done = self.pilot.run_until(lambda: self.pilot.done.all() or len(sim.crash_events) > crashes,
                                    fl.step_timeout_s, record)
        to_map = self.frame.arena_to_map
        xy = to_map(sim.truth().position)[:, :2]
        bxy = to_map(self._believed())[:, :2]
        if len(sim.crash_events) > crashes:
            ev = sim.crash_events[crashes]
            self.crash_events.extend(sim.crash_events[crashes:])
            return Arrival(xy, bxy, sim.time - t_start, "crash",
                           f"drone {ev.drone} hit {ev.other} at t = {ev.time:.2f} s during the {what}")
        if not done:
            late = np.flatnonzero(~self.pilot.done).tolist()
            return Arrival(xy, bxy, sim.time - t_start, "timeout",
                           f"drones {late} did not reach their viewpoints within flight.step_timeout_s = "
                           f"{fl.step_timeout_s:g} s during the {what}")
        return Arrival(xy, bxy, sim.time - t_start)

    def _believed(self) -> np.ndarray:
        if self.estimator is None:
            return self.sim.truth().position
        return np.stack([self.estimator.state(i).position for i in range(self.sim.n)])

    @property
    def sim_time(self) -> float:
        return float(self.sim.time) if self.sim is not None else 0.0

    def report_extras(self) -> dict:
        if self.sim is None:
            return {}
        wall = max(time.perf_counter() - self._t_wall, 1e-9)
        steps = self.bridge.steps - self._steps0
        return {"betaflight": {**self.build.summary(),
                               "lockstep_steps_per_s": round(steps / wall, 1),
                               "real_time_factor": round(steps * self.bridge.config.step_s / wall, 3),
                               "late_steps": int(sum(v.stats.late_steps for v in self.bridge.vehicles)),
                               "state_packets": int(sum(v.stats.state_packets for v in self.bridge.vehicles)),
                               "landing": self.landing}}

    def close(self) -> None:
        if self.sim is not None and self.landing is None and hasattr(self, "pilot"):
            try:
                self.pilot.land()
                est = self.estimator
                ok = self.pilot.run_until(lambda: all(p == "landed" for p in self.pilot.phase), 20.0,
                                          None if est is None else (lambda br: est.step(br.sim)))
                self.landing = {"ok": bool(ok), "detail": "" if ok else
                                f"drones {[i for i, p in enumerate(self.pilot.phase) if p != 'landed']} did not "
                                f"land within 20 s"}
            except Exception as exc:  # noqa: BLE001 - the SITLs are stopped whatever happened
                self.landing = {"ok": False, "detail": f"landing failed: {exc}"}
        self._stack.close()
        if self.estimator is not None:
            self.estimator.close()
            self.estimator = None


__all__ = ["BetaflightMover"]
