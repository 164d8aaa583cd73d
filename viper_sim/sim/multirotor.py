"""Several drones in one MuJoCo model: stepping, disturbances, crashes, randomisation.

``MultiDroneSim`` owns a compiled ``Scene``. Per physics step it optionally adds air
drag (relative to a seeded, gusting wind) and ground effect as external forces, steps
MuJoCo, and turns contacts of a drone's hull with a wall or another drone into crash
events. A crashed drone's motors are cut (it drops) and it stays crashed until reset.
Floor contacts are landings, not crashes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from viper_sim.sim.scene import Scene
from viper_sim.sim.state import DroneState, body_z, quat_to_matrix
from viper_sim.typed_config import Checked, bounds

ROTOR_RADIUS = {"crazyflie2": 0.0225, "x500": 0.127, "whoop75": 0.02}  # m, for the ground-effect model


@dataclass(frozen=True)
class PhysicsOptions(Checked):
    """Optional aerodynamics. All off by default (the controller benchmarks run without them).

    drag_per_kg: linear drag coefficient per kg of vehicle mass (1/s), body axes x, y, z;
        force = -m * drag_per_kg * (v - wind) in body axes. 0.28/s gives about
        0.0076 N/(m/s) on a 27 g Crazyflie, the order of Forster's identified drag.
    ground_effect: Cheeseman-Bennett thrust gain 1 / (1 - (R / 4z)^2), capped at 1.5.
    wind_mean: (3,) m/s, world frame; gust_std, gust_tau: Ornstein-Uhlenbeck gusts (m/s, s).
    seed: gusts are drawn from this seed.
    """

    WHAT = "physics"

    drag: bool = False
    drag_per_kg: tuple[float, float, float] = field(default=(0.28, 0.28, 0.32), metadata=bounds(0))
    ground_effect: bool = False
    wind_mean: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata=bounds(-1e3, 1e3))
    gust_std: float = field(default=0.0, metadata=bounds(0))
    gust_tau: float = field(default=1.0, metadata=bounds(0, lo_open=True))
    seed: int = 0


PERCENT = bounds(0, 100, hi_open=True)  # a percentage in [0, 100)


@dataclass(frozen=True)
class Randomisation(Checked):
    """Per-drone uniform perturbations within +-pct percent, seeded (domain randomisation)."""

    WHAT = "randomisation"

    mass_pct: float = field(default=0.0, metadata=PERCENT)
    inertia_pct: float = field(default=0.0, metadata=PERCENT)
    motor_constant_pct: float = field(default=0.0, metadata=PERCENT)   # thrust per command and yaw torque per newton
    motor_lag_pct: float = field(default=0.0, metadata=PERCENT)        # motor time constant, per motor
    seed: int = 0


@dataclass
class CrashEvent:
    drone: int
    time: float
    position: np.ndarray
    other: str          # "wall{j}" or "drone{k}"


class MultiDroneSim:
    def __init__(self, scene: Scene, physics: PhysicsOptions | None = None,
                 randomisation: Randomisation | None = None) -> None:
        self.scene = scene
        self.model = scene.model
        self.data = scene.data
        self.n = scene.n_drones
        self.airframe = scene.airframe
        self.physics = physics or PhysicsOptions()
        n, m = self.n, self.model
        self._qpos_idx = scene.qpos_adr[:, None] + np.arange(7)
        self._qvel_idx = scene.qvel_adr[:, None] + np.arange(6)
        # drones only: their free joints fill qpos/qvel in order, so a slice + reshape reads them
        self._contiguous = (m.nq == 7 * n and m.nv == 6 * n
                            and np.array_equal(self._qpos_idx.ravel(), np.arange(7 * n))
                            and np.array_equal(self._qvel_idx.ravel(), np.arange(6 * n)))
        self._act = scene.actuator_ids
        self._ctrl_idx = self._act.ravel()
        # the scene's actuators are the motors, in order: assign by slice, not fancy index
        self._ctrl_slice = slice(0, 4 * n) if np.array_equal(self._ctrl_idx, np.arange(4 * n)) else None
        self.max_thrust = m.actuator_ctrlrange[self._act, 1].copy()        # (n, 4) command limits
        # views into mjData made once: attribute access on data builds a new array each time
        self._ctrl_view = self.data.ctrl[self._ctrl_slice].reshape(n, 4) if self._ctrl_slice is not None else None
        self._truth_view = None
        if self._contiguous:
            qp, qv = self.data.qpos.reshape(n, 7), self.data.qvel.reshape(n, 6)
            self._truth_view = DroneState(qp[:, :3], qv[:, :3], qp[:, 3:7], qv[:, 3:6])
        self._zero4 = np.zeros((n, 4))
        p = self.physics
        self._aero = p.drag or p.ground_effect or p.gust_std > 0 or any(v != 0 for v in p.wind_mean)
        self._drag_on = p.drag or p.gust_std > 0 or any(v != 0 for v in p.wind_mean)   # wind acts through drag
        self._wind_mean = np.asarray(p.wind_mean, dtype=float)
        # geom id -> drone index (-1 otherwise), and which geoms are walls
        self._geom_drone = np.full(m.ngeom, -1)
        self._geom_drone[scene.hull_geom_ids] = np.arange(n)
        self._geom_wall = np.zeros(m.ngeom, dtype=bool)
        self._geom_wall[scene.wall_geom_ids] = True
        # a contact between two of these (hull-wall or hull-hull) is a crash; floor contacts are not
        self._crashable = self._geom_wall | (self._geom_drone >= 0)
        self._nominal = dict(mass=m.body_mass[scene.body_ids].copy(), inertia=m.body_inertia[scene.body_ids].copy(),
                             gain=m.actuator_gainprm[self._act, 0].copy(), yaw=m.actuator_gear[self._act, 5].copy(),
                             lag=m.actuator_dynprm[self._act, 0].copy())
        if randomisation is not None:
            self.randomise(randomisation)
        self._rotor_r = ROTOR_RADIUS.get(self.airframe.name, 0.0)
        self._wind_rng = np.random.default_rng(self.physics.seed)
        self.reset()

    # ------------------------------------------------------------------ setup
    def randomise(self, r: Randomisation) -> None:
        """Perturb mass, inertia, motor constants and lag of each drone (from the nominal model)."""
        rng = np.random.default_rng(r.seed)
        n, m, b, a = self.n, self.model, self.scene.body_ids, self._act
        u = lambda pct, shape: 1 + pct / 100 * rng.uniform(-1, 1, shape)  # noqa: E731
        m.body_mass[b] = self._nominal["mass"] * u(r.mass_pct, n)
        m.body_inertia[b] = self._nominal["inertia"] * u(r.inertia_pct, (n, 3))
        k = u(r.motor_constant_pct, (n, 4))
        m.actuator_gainprm[a, 0] = self._nominal["gain"] * k
        m.actuator_gear[a, 5] = self._nominal["yaw"] * u(r.motor_constant_pct, (n, 4))
        m.actuator_dynprm[a, 0] = self._nominal["lag"] * u(r.motor_lag_pct, (n, 4))
        mujoco.mj_setConst(m, self.data)

    def reset(self, positions=None, yaw=None, hover: bool = False) -> None:
        """Back to the scene's starts (or ``positions`` (n, 3) arena metres) at rest, motors
        off, or with ``hover`` the motors already spun up to the nominal hover thrust."""
        mujoco.mj_resetData(self.model, self.data)
        pos = self.scene.starts if positions is None else np.asarray(positions, dtype=float).reshape(self.n, 3)
        q = np.zeros((self.n, 7))
        q[:, :3] = pos
        psi = np.zeros(self.n) if yaw is None else np.broadcast_to(np.asarray(yaw, dtype=float), (self.n,))
        q[:, 3] = np.cos(psi / 2)
        q[:, 6] = np.sin(psi / 2)
        self.data.qpos[self._qpos_idx] = q
        if hover:
            f = self.airframe.hover_thrust / 4
            self.data.ctrl[self._ctrl_idx] = f
            self.data.act[self.model.actuator_actadr[self._ctrl_idx]] = (
                f / self.model.actuator_gainprm[self._ctrl_idx, 0])
        mujoco.mj_forward(self.model, self.data)
        self.crashed = np.zeros(self.n, dtype=bool)
        self.crash_events: list[CrashEvent] = []
        self._wind_rng = np.random.default_rng(self.physics.seed)
        self.gust = np.zeros(3)

    # ------------------------------------------------------------------ stepping
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    def set_thrusts(self, thrusts: np.ndarray, clip: bool = True) -> None:
        """Motor thrust commands (n, 4) in N (clipped to each motor's range unless the caller
        guarantees it, as the mixers do; crashed drones get 0)."""
        t = np.minimum(np.maximum(thrusts, self._zero4), self.max_thrust) if clip else thrusts   # np.clip is slower
        if self.crash_events:
            t = t.copy()
            t[self.crashed] = 0.0
        if self._ctrl_view is not None:
            self._ctrl_view[...] = t
        else:
            self.data.ctrl[self._ctrl_idx] = t.ravel()

    def step(self, n_steps: int = 1) -> None:
        if self._aero:
            for _ in range(n_steps):
                self._apply_aero()
                mujoco.mj_step(self.model, self.data)
                if self.data.ncon:
                    self._check_contacts()
            return
        mujoco.mj_step(self.model, self.data, n_steps)
        if self.data.ncon:
            self._check_contacts()

    def truth(self) -> DroneState:
        """True state of every drone (arrays (n, 3), quaternion (n, 4)); copies, safe to keep."""
        if self._contiguous:
            qp = self.data.qpos.reshape(self.n, 7).copy()
            qv = self.data.qvel.reshape(self.n, 6).copy()
        else:
            qp = self.data.qpos[self._qpos_idx]
            qv = self.data.qvel[self._qvel_idx]
        return DroneState(qp[:, :3], qv[:, :3], qp[:, 3:7], qv[:, 3:6])

    def truth_view(self) -> DroneState:
        """The true state as views into mjData (no copies): valid until the next step, read-only
        by contract. For the flight loop's hot path; ``truth()`` for anything kept."""
        return self._truth_view if self._truth_view is not None else self.truth()

    def motor_forces(self) -> np.ndarray:
        """Actual (lagged) rotor thrusts (n, 4), N."""
        return self.data.actuator_force[self._act]

    # ------------------------------------------------------------------ internals
    def _apply_aero(self) -> None:
        p, d, b = self.physics, self.data, self.scene.body_ids
        dt = self.dt
        if p.gust_std > 0:
            a = np.exp(-dt / p.gust_tau)
            self.gust = a * self.gust + p.gust_std * np.sqrt(1 - a * a) * self._wind_rng.standard_normal(3)
        s = self.truth()
        q = s.quaternion
        b3 = body_z(q)  # body z, world
        force = np.zeros((self.n, 3))
        # drag (also the way wind pushes the drone): body-axis linear drag on air-relative velocity
        if self._drag_on:
            v_rel = s.velocity - (self._wind_mean + self.gust)
            mass = self.model.body_mass[b][:, None]
            cx, cy, cz = p.drag_per_kg
            if cx == cy:     # axisymmetric: c_xy v + (c_z - c_xy) (b3 . v) b3, no rotation matrix needed
                force -= mass * (cx * v_rel + (cz - cx) * (v_rel * b3).sum(1, keepdims=True) * b3)
            else:
                R = quat_to_matrix(q)
                v_b = np.einsum("nji,nj->ni", R, v_rel)
                force -= np.einsum("nij,nj->ni", R, mass * np.asarray(p.drag_per_kg) * v_b)
        if p.ground_effect and self._rotor_r > 0:
            zc = np.maximum(s.position[:, 2], 1e-3)
            gain = np.minimum(1.0 / np.maximum(1 - (self._rotor_r / (4 * zc)) ** 2, 1e-6), 1.5)
            thrust = self.motor_forces().sum(1)
            force += ((gain - 1) * thrust)[:, None] * b3
        d.xfrc_applied[b, :3] = force

    def _check_contacts(self) -> None:
        c = self.data.contact
        c1, c2 = c.geom1, c.geom2
        hit = self._crashable[c1] & self._crashable[c2]     # cheap filter: drones resting on the floor
        if not hit.any():
            return
        g1, g2 = self._geom_drone[c1], self._geom_drone[c2]
        for k in np.flatnonzero(hit):
            pair = ((g1[k], c.geom2[k]), (g2[k], c.geom1[k]))
            for drone, other in pair:
                if drone < 0 or self.crashed[drone]:
                    continue
                if self._geom_wall[other]:
                    name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, int(other))
                elif self._geom_drone[other] >= 0:
                    name = f"drone{self._geom_drone[other]}"
                else:
                    continue
                self.crashed[drone] = True
                self.crash_events.append(CrashEvent(int(drone), self.time, self.truth().position[drone].copy(), name))
                self.data.ctrl[self._act[drone]] = 0.0
