"""An EKF per drone as a state source for ``viper_sim.control.flight.Flight``.

``EstimatorSource(sim, drones, suite, seed)`` reads each listed drone's IMU, rangefinder,
(analytic or rendered) flow sensor and, with ``suite.position_fix == "uwb"``, its UWB ranges to
``anchors`` (world metres, ``sim/uwb.py``) after every physics step and answers
``state(i)`` with the estimate: position and velocity from the EKF, attitude from the
truth, the gyro or the complementary filter (``suite.attitude``), body rates from the noisy gyro. The controller
then flies on the estimate (sim/README.md, "State sources"):

    est = EstimatorSource(sim, [0, 1, 2], SensorSuite.preset("full"), seed=7, fly_on_estimate=[0, 2])
    flight = Flight(sim, ctrl, sources={i: est for i in est.drones})   # drone 1 flies on the truth

Every listed drone is estimated; those not in ``fly_on_estimate`` answer ``state`` with
the truth, so their drift is measured without acting on it.

MuJoCo computes sensors at the start of ``mj_step``, so a reading taken after a step
describes the state one physics step (2 ms) earlier: the IMU's latency here.
"""

from __future__ import annotations

import mujoco
import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.estimation.flow_sensor import AnalyticFlowSensor, RenderedFlowSensor
from viper_sim.estimation.odometry import DroneOdometry, OdometryLog, SensorSuite, _log
from viper_sim.sim.camera import DownwardCamera, relative_rotation
from viper_sim.sim.imu import Imu
from viper_sim.sim.rangefinder import Rangefinder
from viper_sim.sim.state import DroneState
from viper_sim.sim.uwb import UwbRanger, box_anchors


class _DroneSensors:
    def __init__(self, sim, i: int, suite: SensorSuite, rng: np.random.Generator, camera_size: int,
                 anchors=None, uwb_rng: np.random.Generator | None = None):
        m, d = sim.model, sim.data
        self.i, self.suite = i, suite
        self.imu = Imu.for_drone(m, d, i, suite.imu, rng)
        self.range = Rangefinder.for_drone(m, d, i, suite.range, rng)
        self.range_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"range_site{i}")
        if self.range_site < 0:
            raise ConfigError(f"the scene has no rangefinder site range_site{i}.")
        self.qvel = int(sim.scene.qvel_adr[i])
        self.qpos = int(sim.scene.qpos_adr[i])
        if suite.flow_mode == "rendered":
            self.camera = DownwardCamera.for_drone(m, d, i, width=camera_size, height=camera_size,
                                                   rate_hz=suite.flow_rate)
            self.flow = RenderedFlowSensor(relative_rotation(m, f"imu{i}", f"down_cam{i}"), self.camera.fovy_deg,
                                           camera_size, noise=suite.flow, rng=rng)
        else:
            self.camera = None
            self.flow = AnalyticFlowSensor(noise=suite.flow, rng=rng)
        self.data = d
        # views into mjData made once (attribute access on data builds a new array each time)
        self._gyro_true = d.sensordata[self.imu._gyro]
        self._accel_true = d.sensordata[self.imu._accel]
        self._rot_view = d.site_xmat[self.imu.site_id].reshape(3, 3)
        self._pos_view = d.qpos[self.qpos:self.qpos + 3]
        self._vel_view = d.qvel[self.qvel:self.qvel + 3]
        self.uwb = None
        if suite.position_fix == "uwb":
            if anchors is None:
                raise ConfigError("the sensor suite has position_fix 'uwb': give the UWB anchors (world metres).")
            self.uwb = UwbRanger(anchors, suite.uwb, uwb_rng)
        self.odo: DroneOdometry | None = None
        self.log = OdometryLog()

    def sensor_offset(self) -> float:
        """How far the flow/range sensors sit below the IMU along body -z (m)."""
        d = self.data
        r = d.site_xmat[self.imu.site_id].reshape(3, 3)
        rel = r.T @ (d.site_xpos[self.range_site] - d.site_xpos[self.imu.site_id])
        return float(-rel[2])

    def reset(self, takeoff: np.ndarray, floor_z: float, texture_quality: float) -> None:
        offset = self.sensor_offset()
        self.floor_z, self.texture_quality = floor_z, texture_quality
        sigma = self.flow.model.flow_sigma(1.0 / self.suite.flow_rate)
        self.odo = DroneOdometry(takeoff, self.imu.rotation(), self.suite, sigma, floor_z,
                                 self.suite.ekf_config(sensor_offset=offset))
        if self.camera is not None:
            self.flow.reset()
        self.log = OdometryLog()

    def read_flow(self, gyro: np.ndarray, dt: float):
        d = self.data
        rot = self.imu.rotation()
        r22 = rot[2, 2]
        height = float(d.site_xpos[self.range_site][2] - self.floor_z)
        if self.camera is not None:
            return self.flow.measure(self.camera.render_gray(), gyro, dt, height / max(r22, 1e-6))
        return self.flow.measure(rot.T @ self._vel_view, r22, height, self._omega_true, gyro, dt, self.texture_quality)

    def read_uwb(self):
        return self.uwb.read(self._pos_view)  # the tag at the body's origin

    def step(self, dt: float, t: float) -> None:
        g_true = self._omega_true = self._gyro_true
        gyro, accel = self.imu.noise_model.sample(g_true, self._accel_true, dt)
        if self.odo.tick(dt, gyro, accel, self._rot_view, self.read_flow, self.range.read, self.read_uwb):
            _log(self.log, self.odo, t, self._pos_view, self._vel_view, False)


def mission_anchors(sensors, occ, arena_scale: float) -> np.ndarray | None:
    """The UWB anchors (arena metres) a mission's ``sensors`` block asks for: None without ``position_fix: uwb``;
    ``sensors.uwb_anchors``, or when that is empty the 8 corners of the box of map ``occ`` (its ``size_m`` x
    ``arena_scale``) at 0.1 and 2.0 m (``sim.uwb.box_anchors``)."""
    if getattr(sensors, "position_fix", "none") != "uwb":
        return None
    given = getattr(sensors, "uwb_anchors", ())
    if given:
        return np.asarray(given, float)
    w, h = (float(v) * arena_scale for v in occ.size_m)
    return box_anchors((0.0, 0.0), (w, h))


class EstimatorSource:
    """Flow/IMU/range EKF odometry for the listed drones of a ``MultiDroneSim``."""

    def __init__(self, sim, drones, suite: SensorSuite | None = None, seed: int = 0, camera_size: int = 64,
                 floor_z: float = 0.0, texture_quality: float = 1.0, fly_on_estimate=None, anchors=None):
        self.suite = suite or SensorSuite()
        self.seed, self.floor_z, self.texture_quality = seed, floor_z, texture_quality
        self.drones = [int(i) for i in drones]
        for i in self.drones:
            if not 0 <= i < sim.n:
                raise ConfigError(f"drone index {i} is outside 0..{sim.n - 1}.")
        self.sim = sim
        # drones whose state() is the estimate; the others answer with the truth while their
        # estimator still runs (a comparison flight). Default: all estimated drones.
        self.fly_on_estimate = set(self.drones if fly_on_estimate is None else (int(i) for i in fly_on_estimate))
        self._last_step_time = -1.0
        # one independent, seeded stream per drone: adding a drone never changes another's noise
        seeds = np.random.SeedSequence(seed).spawn(max(self.drones) + 1)
        # the UWB readings draw from streams of their own: a position fix changes no other sensor's noise
        uwb_seeds = np.random.SeedSequence([seed, 1]).spawn(max(self.drones) + 1)
        self.sensors = {i: _DroneSensors(sim, i, self.suite, np.random.default_rng(seeds[i]), camera_size,
                                         anchors, np.random.default_rng(uwb_seeds[i]))
                        for i in self.drones}
        self.restart(sim)

    def restart(self, sim) -> None:
        """New odometry: origins at the drones' current positions, their take-off points."""
        mujoco.mj_forward(sim.model, sim.data)
        tr = sim.truth()
        for i, s in self.sensors.items():
            s.reset(tr.position[i].copy(), self.floor_z, self.texture_quality)
        self._t_start = sim.time
        self._last_step_time = -1.0

    def reset(self, sim) -> None:
        """Called by ``Flight.run``: a flight that continues keeps its odometry (it never
        jumps back to the origin mid-flight); a simulation reset back to t=0 restarts it."""
        if sim.time < self._t_start or sim.time <= 1e-12:
            self.restart(sim)

    def step(self, sim) -> None:
        # Flight steps each registered source once per physics step; registered for several
        # drones, this object must still advance only once per step
        t = sim.time
        if t == self._last_step_time:
            return
        self._last_step_time = t
        dt = sim.dt
        for s in self.sensors.values():
            s.step(dt, t)

    def state(self, drone_index: int) -> DroneState:
        if drone_index not in self.fly_on_estimate:
            return self.sim.truth().row(drone_index)
        s = self.sensors[drone_index]
        x = s.odo.ekf.kf.x
        if s.odo.attitude is None:  # 'true' attitude: the simulator's own quaternion
            q = self.sim.data.qpos[s.qpos + 3:s.qpos + 7].copy()
        else:
            q = np.empty(4)
            mujoco.mju_mat2Quat(q, s.odo.rot.ravel())
        return DroneState(x[:3] + s.odo.ekf.takeoff, x[3:6].copy(), q, s.odo.gyro.copy())

    def odometry(self, drone_index: int) -> DroneOdometry:
        return self.sensors[drone_index].odo

    def log(self, drone_index: int) -> OdometryLog:
        return self.sensors[drone_index].log

    def close(self) -> None:
        for s in self.sensors.values():
            if s.camera is not None:
                s.camera.close()
