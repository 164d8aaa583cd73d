"""The ways agents move between viewpoints (``flight.fidelity``), behind one interface (``episode.Mover``).

- ``ideal``: ``episode.IdealMover``, the world teleports the agents.
- ``mujoco``: :class:`FlightMover` on the truth: every drone flies to its next viewpoint
  in the extruded MuJoCo scene with the waypoint follower and the controller reading
  the true state; believed = true positions.
- ``mujoco+flow``: the same drones, each controller flying on its own flow/IMU/range
  EKF estimate (``estimation.EstimatorSource``); believed = the estimates, so the true
  paths drift away from the plan as a flow-deck drone's do.
- ``betaflight`` / ``betaflight+flow``: ``viper_sim.mavlink.betaflight_mover.BetaflightMover``, each drone
  flown by its own Betaflight SITL (RC position control above the firmware, on the truth or on the EKF).
- ``mavlink``: ``viper_sim.mavlink.mover.MavlinkMover``, the next viewpoints go through the MAVLink
  hand-off to simulated or real vehicles; positions come back from telemetry.

Frames: the planner's positions are map metres; the arena is the map scaled by
``flight.arena_scale`` (``sim.arena_frame.ArenaFrame``, the scene's ``frame``); altitude and speeds are
arena units. The drones, controllers and estimators come from ``control.flight_stack.build_flight_stack``.
"""

from __future__ import annotations

import time

import numpy as np

from viper_sim.control.waypoints import WaypointFollower
from viper_sim.episode.runner import Arrival, IdealMover
from viper_sim.errors import ConfigError
from viper_sim.viz.frames import agent_colour

# seconds of flight between two checks of arrival, crashes and the step timeout
FLIGHT_CHUNK_S = 0.2
# trajectory samples kept per second of flight (the flight log runs at 100 Hz)
TRAJECTORY_HZ = 10


def make_mover(checked, seed: int, record_video: bool = False, tlog_dir=None):
    """The mover of ``checked.spec.flight.fidelity`` (a ``spec.CheckedMission``)."""
    fid = checked.spec.flight.fidelity
    if fid == "ideal":
        return IdealMover()
    if fid in ("mujoco", "mujoco+flow"):
        return FlightMover(checked, seed, on_estimate=fid == "mujoco+flow", record_video=record_video)
    if fid == "mavlink":
        # deferred: the hand-off imports pymavlink; only mavlink missions load it
        from viper_sim.mavlink.mover import MavlinkMover

        return MavlinkMover(checked, seed, tlog_dir)
    if fid in ("betaflight", "betaflight+flow"):
        # deferred: starts Betaflight SITL processes; only betaflight missions load it
        from viper_sim.mavlink.betaflight_mover import BetaflightMover

        return BetaflightMover(checked, seed, on_estimate=fid == "betaflight+flow")
    raise ConfigError(f"flight.fidelity {fid!r}: expected ideal, mujoco, mujoco+flow, mavlink, betaflight or "
                      f"betaflight+flow.")


class _TimedSource:
    """Wraps an ``EstimatorSource`` so the time its sensor + EKF updates take is counted as estimation."""

    def __init__(self, source, timings: dict):
        self.source, self.timings = source, timings

    def state(self, i):
        return self.source.state(i)

    def reset(self, sim):
        self.source.reset(sim)

    def step(self, sim):
        t0 = time.perf_counter()
        self.source.step(sim)
        self.timings["estimation"] += time.perf_counter() - t0


class FlightMover:
    """Drones in MuJoCo, flown by the waypoint follower and the project's controller."""

    teleports = False

    def __init__(self, checked, seed: int, on_estimate: bool, record_video: bool = False):
        self.spec = checked.spec
        self.occ = checked.occ
        self.gains = checked.gains
        self.seed = int(seed)
        self.on_estimate = bool(on_estimate)
        self.name = "mujoco+flow" if on_estimate else "mujoco"
        self.record_video = record_video
        self.timings = {"physics": 0.0, "estimation": 0.0, "rendering": 0.0}
        # trajectories at TRAJECTORY_HZ: time (s), true and believed arena positions (n, 3)
        self.traj_t: list[float] = []
        self.traj_true: list[np.ndarray] = []
        self.traj_believed: list[np.ndarray] = []
        self.video_qpos: list[np.ndarray] = []  # one qpos snapshot per flight chunk
        self.video_t: list[float] = []  # its simulated time (the flight GIF's clock)
        self.crash_events: list = []
        self.sim = None

    # ---------------------------------------------------------------- set-up
    def start(self, start_xy: np.ndarray) -> Arrival:
        # deferred: the flight stack imports mujoco (and the estimator OpenCV); ideal missions never load them
        from viper_sim.control.flight_stack import build_flight_stack
        from viper_sim.estimation.estimator_source import EstimatorSource, mission_anchors
        from viper_sim.estimation.odometry import sensor_suite
        from viper_sim.sim.arena_frame import ArenaFrame
        from viper_sim.sim.multirotor import PhysicsOptions

        sp, fl = self.spec, self.spec.flight
        n = sp.team.size
        t0 = time.perf_counter()
        self.frame = ArenaFrame(fl.arena_scale)
        self.altitudes = fl.altitude_m + fl.altitude_step_m * np.arange(n)
        # the drones start hovering at their flight altitudes above the start nodes (take-off is not
        # part of the mission: on the floor a drone at a node beside a wall would touch it)
        starts = self.frame.map_to_arena(np.c_[np.asarray(start_xy, float), self.altitudes])
        physics = PhysicsOptions(drag=fl.drag, ground_effect=fl.ground_effect, gust_std=fl.gust_std_mps,
                                 seed=self.seed)
        estimator = None
        if self.on_estimate:
            def estimator(sim):
                anchors = mission_anchors(sp.sensors, self.occ, fl.arena_scale)
                return EstimatorSource(sim, list(range(n)), sensor_suite(sp.sensors), seed=self.seed,
                                       texture_quality=1.0 if fl.floor == "noise" else 0.05,
                                       **({} if anchors is None else {"anchors": anchors}))
        stack = build_flight_stack(self.occ, n, starts, frame=self.frame, airframe=sp.team.airframe,
                                   wall_height=fl.wall_height_m, floor_texture=fl.floor, texture_seed=self.seed,
                                   physics=physics, hover=True, controller=fl.controller, gains=self.gains,
                                   estimator=estimator, flown_source=lambda est: _TimedSource(est, self.timings))
        self.scene, self.sim, self.flight, self.estimator = stack.scene, stack.sim, stack.flight, stack.estimator
        self._first = True
        self.timings["physics"] += time.perf_counter() - t0
        # settle: hold the start position until every drone is within the acceptance radius
        return self._fly(self._believed_arena(), what="start hover")

    # ---------------------------------------------------------------- state
    def _true_arena(self) -> np.ndarray:
        return self.sim.truth().position

    def _believed_arena(self) -> np.ndarray:
        if self.estimator is None:
            return self._true_arena()
        return np.stack([self.estimator.state(i).position for i in range(self.sim.n)])

    def _believed_sigma(self) -> np.ndarray | None:
        """Per drone, the 1-sigma horizontal position uncertainty along its worst axis, map metres
        (``DroneOdometry.horizontal_sigma`` in the mode ``sensing.sigma`` names)."""
        if self.estimator is None:
            return None
        mode = self.spec.sensing.sigma
        sigma = [self.estimator.odometry(i).horizontal_sigma(mode) for i in range(self.sim.n)]
        return np.asarray(sigma) / self.frame.arena_scale

    def _arrival(self, flight_s: float, end: str | None = None, detail: str = "") -> Arrival:
        to_map = self.frame.arena_to_map
        return Arrival(to_map(self._true_arena())[:, :2], to_map(self._believed_arena())[:, :2], flight_s, end, detail,
                       believed_sigma=self._believed_sigma())

    # ---------------------------------------------------------------- flying
    def move(self, targets_xy: np.ndarray, hold: np.ndarray) -> Arrival:
        targets = np.c_[self.frame.map_to_arena(np.asarray(targets_xy, float))[:, :2], self.altitudes]
        held = np.asarray(hold, bool)
        if held.any():  # a lost agent hovers where it believes it is
            targets[held] = self._believed_arena()[held]
        return self._fly(targets, what="decision step")

    def _fly(self, targets_arena: np.ndarray, what: str) -> Arrival:
        fl = self.spec.flight
        sim, flight = self.sim, self.flight
        follower = WaypointFollower([t[None, :] for t in targets_arena], speed=fl.speed_mps, accel=fl.accel_mps2,
                                    acceptance_radius=fl.acceptance_radius_m, yaw_mode="fixed")
        t_start = sim.time
        crashes_before = len(sim.crash_events)
        every = max(1, int(round(100 / TRAJECTORY_HZ)))
        while True:
            t0 = time.perf_counter()
            est0 = self.timings["estimation"]
            log = flight.run(FLIGHT_CHUNK_S, follower, reset_controller=self._first)
            self._first = False
            # the estimator's share was counted inside the flight; physics is the rest
            self.timings["physics"] += time.perf_counter() - t0 - (self.timings["estimation"] - est0)
            for k in range(0, len(log.t), every):
                self.traj_t.append(float(log.t[k]))
                self.traj_true.append(log.position[k].copy())
                self.traj_believed.append(log.flown_position[k].copy())
            if self.record_video:
                self.video_qpos.append(sim.data.qpos.copy())
                self.video_t.append(float(sim.time))
            if len(sim.crash_events) > crashes_before:
                ev = sim.crash_events[crashes_before]
                self.crash_events.extend(sim.crash_events[crashes_before:])
                p = self.frame.arena_to_map(np.asarray(ev.position, float))
                return self._arrival(sim.time - t_start, "crash",
                                     f"drone {ev.drone} hit {ev.other} at t = {ev.time:.2f} s during the {what}, "
                                     f"map ({p[0]:.1f}, {p[1]:.1f}) m")
            if follower.done.all():
                return self._arrival(sim.time - t_start)
            if sim.time - t_start > fl.step_timeout_s:
                late = np.flatnonzero(~follower.done).tolist()
                return self._arrival(sim.time - t_start, "timeout",
                                     f"drones {late} did not reach their viewpoints within flight.step_timeout_s = "
                                     f"{fl.step_timeout_s:g} s during the {what}")

    @property
    def sim_time(self) -> float:
        return float(self.sim.time) if self.sim is not None else 0.0

    # ---------------------------------------------------------------- the 3D video
    def render_video(self, max_frames: int, size: tuple[int, int]) -> list[np.ndarray]:
        """Frames (H, W, 3) of the recorded flight from a tilted overview camera (no physics is run): each drone a
        sphere in its agent colour (the 2D pictures' colours) with its true path so far, and the simulated clock."""
        import mujoco

        if self.sim is None or not self.video_qpos:
            return []
        t0 = time.perf_counter()
        m = self.scene.model
        data = mujoco.MjData(m)
        width, height = int(size[0]), int(size[1])
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, height)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        w, h = self.occ.size_m
        middle = self.occ.cell_to_world([(self.occ.rows - 1) / 2, (self.occ.cols - 1) / 2])  # of the map's cells
        cam.lookat[:] = [*self.frame.map_to_arena(middle), 0.0]
        cam.distance = 1.25 * max(w, h) * self.frame.arena_scale
        cam.elevation = -55.0
        cam.azimuth = 90.0
        picks = np.unique(np.linspace(0, len(self.video_qpos) - 1, max_frames).round().astype(int))
        # a Crazyflie is a few pixels from this far: mark each drone with a sphere in its agent colour
        radius = 0.02 * max(w, h) * self.frame.arena_scale
        opt = mujoco.MjvOption()
        opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = False  # no yellow range rays
        # the agent colours of the 2D pictures: no specular highlight, and dimmed so that light plus emission
        # scale them without clipping a channel (a clipped channel turns orange yellow and blue cyan)
        colours = [np.r_[0.4 * np.asarray(agent_colour(i)) / 255.0, 1.0].astype(np.float32) for i in range(self.sim.n)]
        frames = []
        with mujoco.Renderer(m, height, width) as renderer:
            for k in picks:
                data.qpos[:] = self.video_qpos[k]
                mujoco.mj_forward(m, data)
                renderer.update_scene(data, camera=cam, scene_option=opt)
                scn = renderer.scene
                for i in range(self.sim.n):
                    if scn.ngeom >= scn.maxgeom:
                        break
                    adr = int(self.scene.qpos_adr[i])
                    mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                        np.array([radius, 0.0, 0.0]), data.qpos[adr:adr + 3].copy(),
                                        np.eye(3).ravel(), colours[i])
                    scn.geoms[scn.ngeom].emission = 1.0  # bright whatever the light
                    scn.geoms[scn.ngeom].specular = 0.0
                    scn.ngeom += 1
                self._draw_paths(scn, self.video_t[k], colours, radius * 0.25)
                frames.append(self._clock(renderer.render().copy(), self.video_t[k]))
        self.timings["rendering"] += time.perf_counter() - t0
        return frames

    def _draw_paths(self, scn, t: float, colours, width: float, max_points: int = 120) -> None:
        """Each drone's true path up to time t, as line segments in its colour (at most max_points per drone)."""
        import mujoco

        times = np.asarray(self.traj_t)
        upto = int(np.searchsorted(times, t, side="right"))
        if upto < 2:
            return
        path = np.asarray(self.traj_true[:upto])                    # (k, n, 3) arena metres
        keep = np.unique(np.linspace(0, upto - 1, min(upto, max_points)).round().astype(int))
        for i in range(path.shape[1]):
            pts = path[keep, i]
            for a, b in zip(pts[:-1], pts[1:]):
                if scn.ngeom >= scn.maxgeom:
                    return
                g = scn.geoms[scn.ngeom]
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                                    colours[i])
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width, a.astype(np.float64),
                                     b.astype(np.float64))
                g.emission, g.specular = 1.0, 0.0
                scn.ngeom += 1

    @staticmethod
    def _clock(frame: np.ndarray, t: float) -> np.ndarray:
        from PIL import Image, ImageDraw, ImageFont

        pic = Image.fromarray(frame)
        d = ImageDraw.Draw(pic)
        font = ImageFont.load_default(size=max(10, frame.shape[0] // 16))
        text = f"t = {t:6.1f} s (simulated)"
        d.rectangle([0, 0, int(d.textlength(text, font=font)) + 8, font.size + 6], fill=(255, 255, 255))
        d.text((4, 2), text, fill=(0, 0, 0), font=font)
        return np.asarray(pic)

    def close(self) -> None:
        if self.estimator is not None:
            self.estimator.close()
            self.estimator = None


# ----------------------------------------------------------------------------- MAVLink


def mavlink_available() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(f"viper_sim.mavlink.{m}") is not None
               for m in ("vehicle", "handoff", "arena", "safety"))


def check_mavlink(spec, where: str) -> None:
    """Rules for ``flight.fidelity: mavlink`` checked before anything starts."""
    if not mavlink_available():
        raise ConfigError(f"{where}: flight.fidelity mavlink needs viper_sim.mavlink (vehicle, handoff, arena, "
                          "safety), "
                          "not available in this install.")
    v = spec.vehicles
    if v.kind == "real" and len(v.endpoints) != spec.team.size:
        raise ConfigError(f"{where}: vehicles.endpoints lists {len(v.endpoints)} endpoints but team.size is "
                          f"{spec.team.size}; real vehicles need one endpoint per agent.")
    if v.alt_min_m > spec.flight.altitude_m or spec.flight.altitude_m > v.alt_max_m:
        raise ConfigError(f"{where}: flight.altitude_m = {spec.flight.altitude_m:g} lies outside the vehicles' "
                          f"safety band [{v.alt_min_m:g}, {v.alt_max_m:g}] m.")
    if v.align == "origin" and v.origin_xy is None:
        raise ConfigError(f"{where}: vehicles.align: origin needs vehicles.origin_xy, the motion-capture frame's "
                          "origin as [x, y] map metres.")
