"""The closed loop: state (truth or estimate, per drone) -> controller -> motors -> physics.

``Flight.run`` steps the simulation for a duration, asking its target for a setpoint at
the controller's outer-loop rate, and records the flight at that rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from viper_sim.control.types import Setpoint
from viper_sim.errors import ConfigError
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.state import DroneState, StateSource


@dataclass
class FlightLog:
    t: np.ndarray                 # (T,) s
    position: np.ndarray          # (T, n, 3) true position
    velocity: np.ndarray          # (T, n, 3) true velocity
    quaternion: np.ndarray        # (T, n, 4) true attitude
    flown_position: np.ndarray    # (T, n, 3) position the controller used (truth or estimate)
    setpoint: np.ndarray          # (T, n, 3) position setpoint
    thrust: np.ndarray            # (T, n) commanded collective thrust, N
    crashed: np.ndarray           # (n,) bool at the end


class Flight:
    def __init__(self, sim: MultiDroneSim, controller, sources: dict[int, StateSource] | None = None) -> None:
        self.sim, self.controller = sim, controller
        if getattr(controller, "n", sim.n) != sim.n:
            raise ConfigError(f"controller is for {controller.n} drones, the scene has {sim.n}.")
        self.sources: dict[int, StateSource] = {}
        for i, src in (sources or {}).items():
            self.set_source(i, src)

    def set_source(self, drone_index: int, source: StateSource | None) -> None:
        """Fly drone ``drone_index`` on ``source`` (an estimator), or on the truth when None."""
        if not 0 <= drone_index < self.sim.n:
            raise ConfigError(f"drone index {drone_index} is outside 0..{self.sim.n - 1}.")
        if source is None:
            self.sources.pop(drone_index, None)
        elif not callable(getattr(source, "state", None)):
            raise ConfigError(f"state source for drone {drone_index} has no state(drone_index) method.")
        else:
            self.sources[drone_index] = source

    def states(self) -> DroneState:
        s = self.sim.truth()
        for i, src in self.sources.items():
            e = src.state(i)
            s.position[i], s.velocity[i], s.quaternion[i], s.body_rates[i] = (
                e.position, e.velocity, e.quaternion, e.body_rates)
        return s

    def _states_into(self, buf: DroneState, view: DroneState) -> DroneState:
        """``states()`` written into the reused ``buf`` (the hot path: no allocation)."""
        if len(self.sources) < self.sim.n:       # some drones fly on the truth
            np.copyto(buf.position, view.position)
            np.copyto(buf.velocity, view.velocity)
            np.copyto(buf.quaternion, view.quaternion)
            np.copyto(buf.body_rates, view.body_rates)
        for i, src in self.sources.items():
            e = src.state(i)
            buf.position[i], buf.velocity[i], buf.quaternion[i], buf.body_rates[i] = (
                e.position, e.velocity, e.quaternion, e.body_rates)
        return buf

    def run(self, duration: float, target, reset_controller: bool = True) -> FlightLog:
        """Fly for ``duration`` s towards ``target``: a Setpoint, a callable t -> Setpoint,
        or an object with ``update(t, state) -> Setpoint`` (e.g. WaypointFollower)."""
        sim, ctrl = self.sim, self.controller
        if reset_controller:
            ctrl.reset()
        for src in self.sources.values():
            if hasattr(src, "reset"):
                src.reset(sim)
        steppers = [s for s in self.sources.values() if hasattr(s, "step")]
        n_steps = int(round(duration / sim.dt))
        div = ctrl.outer_div
        n_rec = (n_steps + div - 1) // div
        n = sim.n
        log = {k: np.empty((n_rec, n, 3)) for k in ("position", "velocity", "flown", "setpoint")}
        quat, thrust, t_rec = np.empty((n_rec, n, 4)), np.empty((n_rec, n)), np.empty(n_rec)
        if isinstance(target, Setpoint):
            get_sp = lambda t, s: target  # noqa: E731
        elif hasattr(target, "update"):
            get_sp = target.update
        elif callable(target):
            get_sp = lambda t, s: target(t)  # noqa: E731
        else:
            raise ConfigError("flight target must be a Setpoint, a callable or a follower, "
                              f"got {type(target).__name__}.")
        update, set_thrusts, step = ctrl.update, sim.set_thrusts, sim.step
        # the project's controllers end in a mixer whose output is already within motor range
        clip = not hasattr(ctrl, "mixer")
        truth_only = not self.sources
        # physics steps per call: when nothing needs every step, the steps between inner-loop
        # ticks (1 ms physics, 500 Hz loop) go to MuJoCo in one call
        chunk = ctrl.inner_div if (not steppers and div % ctrl.inner_div == 0) else 1
        # the truth as views into mjData (no copies): read by the controller within this step
        # only; the target and the log get copies. truth_view() is asked every step: where
        # the drones' joints are not contiguous in qpos it is a fresh copy, not a view
        truth_view = sim.truth_view
        buf = sim.truth()
        lpos, lvel, lflown, lsp = log["position"], log["velocity"], log["flown"], log["setpoint"]
        sp = None
        r = k = 0
        while k < n_steps:
            ck = ctrl.steps_done
            view = truth_view()
            s = view if truth_only else self._states_into(buf, view)
            if sp is None or ck % div == 0:          # a fresh setpoint for each outer-loop tick
                sp = get_sp(sim.time, sim.truth() if truth_only else
                            DroneState(s.position.copy(), s.velocity.copy(), s.quaternion.copy(), s.body_rates.copy()))
            rec = r < n_rec and k >= r * div
            if rec:
                t_rec[r] = sim.time
                lpos[r], lvel[r], quat[r] = view.position, view.velocity, view.quaternion
                lflown[r], lsp[r] = s.position, sp.position
                r += 1
            m = 1 if chunk == 1 else min(chunk - ck % chunk, n_steps - k)
            set_thrusts(update(s, sp, m), clip)
            if rec:
                thrust[r - 1] = ctrl.thrust
            step(m)
            for src in steppers:
                src.step(sim)
            k += m
        t_rec, quat, thrust = t_rec[:r], quat[:r], thrust[:r]
        log = {key: v[:r] for key, v in log.items()}
        return FlightLog(t_rec, log["position"], log["velocity"], quat, log["flown"], log["setpoint"], thrust,
                         sim.crashed.copy())
