"""What a simulated vehicle flies on: a fast kinematic model, or MuJoCo with the project's controllers.

Both models hold a team of n drones in arena ENU metres and share one interface, which the
vehicle logic (vehicle.py) drives at its tick rate:

- ``set_position_target(i, p, max_speed, climb_speed, yaw=None, accel=None)``: fly to p and hold there;
- ``set_velocity_target(i, v, yaw=None)``: fly at v (world ENU, m/s);
- ``set_motors(i, on)``: disarmed drones get no thrust (and rest on the floor);
- ``step()``: advance ``dt`` seconds of simulation time;
- ``positions()``, ``velocities()``, ``quaternions()`` (w, x, y, z, FLU -> ENU), ``body_rates()`` (FLU);
- ``time``, ``dt``, ``n``, ``ground_z`` (n,), ``crashed`` (n,).

The MuJoCo model is the project's flight stack (``control.flight_stack``): it flies each position
target with the project's WaypointFollower (one straight segment from where the drone is, trapezoidal
speed profile) and the airframe's cascaded PID, so what the vehicle reports is what the physics did.
"""

from __future__ import annotations

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.sim.arena_frame import ArenaFrame
from viper_sim.sim.state import yaw_of

TICK_S = 0.01  # vehicle logic and telemetry clock: one position-loop tick (100 Hz)


def _level_quaternion(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


class KinematicModel:
    """Point masses that accelerate towards their targets (speed and acceleration limited); no walls."""

    def __init__(self, starts_arena, *, max_accel: float = 4.0, position_gain: float = 2.0, dt: float = TICK_S):
        self.start = np.array(starts_arena, dtype=float)
        self.n = len(self.start)
        self.dt, self.time = float(dt), 0.0
        self.max_accel, self.kp = float(max_accel), float(position_gain)
        self.ground_z = self.start[:, 2].copy()
        self.pos, self.vel = self.start.copy(), np.zeros((self.n, 3))
        self.yaw = np.zeros(self.n)
        self.motors = np.zeros(self.n, dtype=bool)
        self.crashed = np.zeros(self.n, dtype=bool)
        self._target = self.pos.copy()
        self._target_vel = np.zeros((self.n, 3))
        self._use_velocity = np.zeros(self.n, dtype=bool)
        self._speed = np.ones(self.n)
        self._climb = np.ones(self.n)
        self._rates = np.zeros((self.n, 3))

    def set_position_target(self, i: int, p, max_speed: float, climb_speed: float, yaw: float | None = None,
                            accel: float | None = None) -> None:
        self._target[i] = p
        self._use_velocity[i] = False
        self._speed[i], self._climb[i] = max_speed, climb_speed
        if yaw is not None:
            self.yaw[i] = yaw

    def set_velocity_target(self, i: int, v, yaw: float | None = None) -> None:
        self._target_vel[i] = v
        self._use_velocity[i] = True
        if yaw is not None:
            self.yaw[i] = yaw

    def set_motors(self, i: int, on: bool) -> None:
        self.motors[i] = bool(on)

    def step(self) -> None:
        dt = self.dt
        want = self.kp * (self._target - self.pos)
        horiz = np.linalg.norm(want[:, :2], axis=1)
        want[:, :2] *= (np.minimum(horiz, self._speed) / np.maximum(horiz, 1e-12))[:, None]
        want[:, 2] = np.clip(want[:, 2], -self._climb, self._climb)
        want = np.where(self._use_velocity[:, None], self._target_vel, want)
        dv = want - self.vel
        norm = np.linalg.norm(dv, axis=1)
        dv *= (np.minimum(norm, self.max_accel * dt) / np.maximum(norm, 1e-12))[:, None]
        falling = np.zeros_like(self.vel)
        falling[:, 2] = self.vel[:, 2] - 9.81 * dt           # motors off: it drops (and rests on the floor)
        self.vel = np.where(self.motors[:, None], self.vel + dv, falling)
        self.pos = self.pos + self.vel * dt
        below = self.pos[:, 2] < self.ground_z
        self.pos[below, 2] = self.ground_z[below]
        self.vel[below, 2] = np.maximum(self.vel[below, 2], 0.0)
        self.time += dt

    def positions(self) -> np.ndarray:
        return self.pos.copy()

    def velocities(self) -> np.ndarray:
        return self.vel.copy()

    def quaternions(self) -> np.ndarray:
        return _level_quaternion(self.yaw)

    def body_rates(self) -> np.ndarray:
        return self._rates.copy()


class MujocoModel:
    """The team in a MuJoCo scene of the map, flown by the WaypointFollower and the airframe's PID cascade.

    starts_arena: (n, 3) arena metres; the drones rest on the floor below them. frame: the map <-> arena
    transform (``sim.arena_frame.ArenaFrame``) that puts the map's walls into the arena."""

    def __init__(self, starts_arena, *, frame: ArenaFrame, occupancy_map=None, airframe: str = "crazyflie2",
                 wall_height: float = 0.5, controller: str = "pid", accel: float = 1.0, dt: float = TICK_S):
        # deferred: the flight stack imports mujoco; the kinematic model never loads it
        from viper_sim.control.flight_stack import build_flight_stack

        starts = np.asarray(starts_arena, dtype=float)
        self.n = len(starts)
        self.motors = np.zeros(self.n, dtype=bool)
        stack = build_flight_stack(occupancy_map, self.n, starts[:, :2], frame=frame, airframe=airframe,
                                   wall_height=wall_height, controller=controller, armed=self.motors)
        self.scene, self.sim, self.controller, self.flight = stack.scene, stack.sim, stack.controller, stack.flight
        self.dt = float(dt)
        if abs(round(self.dt / self.sim.dt) * self.sim.dt - self.dt) > 1e-9:
            raise ConfigError(f"vehicle tick {self.dt} s is not a whole number of physics steps of {self.sim.dt} s.")
        self.follow_accel = float(accel)   # along a segment, unless the target asks for another
        truth = self.sim.truth()
        self.ground_z = truth.position[:, 2].copy()
        self.yaw = yaw_of(truth.quaternion)
        self._followers: list = [None] * self.n
        self._asked_speed = np.zeros(self.n)
        self._hold = truth.position.copy()           # where a drone without a follower is told to be
        self._velocity = np.zeros((self.n, 3))
        self._use_velocity = np.zeros(self.n, dtype=bool)
        self._started = False

    @property
    def time(self) -> float:
        return self.sim.time

    @property
    def crashed(self) -> np.ndarray:
        return self.sim.crashed

    def set_position_target(self, i: int, p, max_speed: float, climb_speed: float, yaw: float | None = None,
                            accel: float | None = None) -> None:
        from viper_sim.control.waypoints import WaypointFollower

        p = np.asarray(p, dtype=float)
        if yaw is not None:
            self.yaw[i] = yaw
        self._use_velocity[i] = False
        current = self._followers[i]
        same = bool((np.abs(self._hold[i] - p) <= 1e-6).all()) and self._asked_speed[i] == max_speed
        if same and (current is not None or self.motors[i]):
            return  # the same target again (a streamed setpoint, a hold): keep flying or holding as now
        here = self.sim.truth_view().position[i]
        mostly_vertical = abs(p[2] - here[2]) > np.linalg.norm(p[:2] - here[:2])
        speed = min(max_speed, climb_speed) if mostly_vertical else max_speed
        self._asked_speed[i] = max_speed
        self._followers[i] = WaypointFollower([p[None, :]], speed=speed, accel=accel or self.follow_accel,
                                              acceptance_radius=0.02, yaw=self.yaw[i])
        self._hold[i] = p

    def set_velocity_target(self, i: int, v, yaw: float | None = None) -> None:
        if yaw is not None:
            self.yaw[i] = yaw
        if not self._use_velocity[i]:
            self._hold[i] = self.sim.truth_view().position[i]
        self._use_velocity[i] = True
        self._velocity[i] = v
        self._followers[i] = None

    def set_motors(self, i: int, on: bool) -> None:
        if on and not self.motors[i]:
            self._hold[i] = self.sim.truth_view().position[i]
            self._followers[i] = None
        self.motors[i] = bool(on)

    def update(self, t: float, state):
        """The team setpoint (the Flight target protocol): each drone's follower, velocity or hold."""
        from viper_sim.control.types import Setpoint
        from viper_sim.sim.state import DroneState

        n = self.n
        pos, vel, acc = self._hold.copy(), np.zeros((n, 3)), np.zeros((n, 3))
        max_speed = np.full(n, 10.0)
        for i in range(n):
            if not self.motors[i]:
                pos[i] = state.position[i]          # nothing to chase while the motors are off
            elif self._use_velocity[i]:
                pos[i], vel[i] = self._hold[i], self._velocity[i]   # the reference moves in step()
            elif self._followers[i] is not None and self._followers[i].done[0]:
                self._hold[i] = pos[i] = self._followers[i].wp[0, -1, :3]   # arrived: hold there, no more updates
                self._followers[i] = None
            elif self._followers[i] is not None:
                one = DroneState(state.position[i:i + 1], state.velocity[i:i + 1], state.quaternion[i:i + 1],
                                 state.body_rates[i:i + 1])
                sp = self._followers[i].update(t, one)
                pos[i], vel[i], acc[i] = sp.position[0], sp.velocity[0], sp.acceleration[0]
                max_speed[i] = sp.max_speed[0]
        return Setpoint(pos, vel, acc, self.yaw.copy(), max_speed)

    def step(self) -> None:
        # velocity targets move their reference once per tick
        moving = self._use_velocity & self.motors
        self._hold[moving] += self._velocity[moving] * self.dt
        self.flight.run(self.dt, self, reset_controller=not self._started)
        self._started = True

    def positions(self) -> np.ndarray:
        return self.sim.truth_view().position.copy()

    def velocities(self) -> np.ndarray:
        return self.sim.truth_view().velocity.copy()

    def quaternions(self) -> np.ndarray:
        return self.sim.truth_view().quaternion.copy()

    def body_rates(self) -> np.ndarray:
        return self.sim.truth_view().body_rates.copy()
