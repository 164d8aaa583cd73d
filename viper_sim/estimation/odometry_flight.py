"""Closed-loop odometry flight: one Crazyflie flies a path on its own estimate in MuJoCo.

The drone takes off from rest on the floor (its odometry origin), climbs to ``height``,
flies the path's waypoints with the project's waypoint follower at ``speed`` (stopping at
each waypoint), hovers, and the drift report compares the estimate with the truth. The
controller sees only the estimate, so the *true* path drifts away from the commanded one
exactly as a real flow-deck drone's does.

This module flies the ``viper-sim odometry`` command and the benchmark on the project's one
flight stack (``control.flight_stack``), handing it the estimator; control never imports estimation.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from viper_sim.control.flight_stack import build_flight_stack
from viper_sim.control.waypoints import WaypointFollower
from viper_sim.errors import ConfigError
from viper_sim.estimation.estimator_source import EstimatorSource
from viper_sim.estimation.odometry import OdometryLog, SensorSuite, drift_report
from viper_sim.io_atomic import atomic_path, write_json_atomic

PATH_SHAPES = ("square", "line")


def path_waypoints(path: str, length: float) -> np.ndarray:
    """Horizontal waypoints (K, 2) relative to the take-off point, starting at (0, 0).

    ``square``: a closed square of perimeter ``length`` (counter-clockwise);
    ``line``: a straight line of ``length`` along +x; otherwise a file: CSV (x,y per line)
    or JSON (a list of [x, y]) in metres relative to the take-off point.
    """
    if path == "square":
        if not length > 0:
            raise ConfigError(f"length must be positive, got {length}.")
        s = length / 4.0
        return np.array([[0, 0], [s, 0], [s, s], [0, s], [0, 0]], float)
    if path == "line":
        if not length > 0:
            raise ConfigError(f"length must be positive, got {length}.")
        return np.array([[0, 0], [length, 0]], float)
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"path {path!r} is neither 'square', 'line' nor a waypoint file.")
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(p.read_text())
            if not isinstance(data, list):
                raise ConfigError(f"{p}: expected a JSON list of [x, y] waypoints, got a {type(data).__name__}.")
            pts = np.asarray(data, float)
        else:
            with warnings.catch_warnings():  # an empty file is reported below, not as a numpy warning
                warnings.simplefilter("ignore", UserWarning)
                pts = np.loadtxt(p, delimiter=",", ndmin=2, comments="#")
    except (ValueError, TypeError, OSError) as exc:  # not numbers, a JSON object, unreadable
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{p}: cannot read waypoints ({reason}); expected rows of x,y in metres.") from None
    if pts.ndim != 2 or pts.shape[1] < 2 or len(pts) < 1 or not np.isfinite(pts).all():
        raise ConfigError(f"{p}: expected at least one row of finite x,y waypoints, got shape {pts.shape}.")
    pts = pts[:, :2]
    if np.linalg.norm(pts[0]) > 1e-9:
        pts = np.vstack([[0.0, 0.0], pts])  # every flight starts at its take-off point
    return pts


@dataclass
class OdometryFlightResult:
    summary: dict
    log: OdometryLog
    reference: np.ndarray  # (T, 3) commanded path, global
    wall_s: float
    sim_s: float
    cpu_s: float


def fly_odometry(waypoints_xy: np.ndarray, *, height: float = 1.0, speed: float = 0.5, accel: float = 1.0,
                 flow_mode: str = "analytic", noise: str = "full", attitude: str = "true", seed: int = 0,
                 on_estimate: bool = True, floor_texture: str = "noise", timestep: float = 0.002,
                 hover_s: float = 1.0, progress=None) -> OdometryFlightResult:
    """Fly ``waypoints_xy`` (relative to take-off) closed loop and report the drift.

    The project's ``WaypointFollower`` flies the climb and the path (trapezoidal speed
    profile, acceptance radius 5 cm judged on the position the controller sees), then the
    drone hovers ``hover_s`` at the last waypoint.
    """
    if not 0.1 <= height <= 3.5:
        raise ConfigError(f"height must lie in [0.1, 3.5] m (rangefinder limit 4 m), got {height}.")
    if not 0.05 <= speed <= 3.0:
        raise ConfigError(f"speed must lie in [0.05, 3] m/s, got {speed}.")
    wp = np.asarray(waypoints_xy, float)
    suite = SensorSuite.preset(noise, flow_mode=flow_mode, attitude=attitude)
    extent = float(np.abs(wp).max()) + 1.0
    stack = build_flight_stack(None, 1, np.zeros((1, 2)), airframe="crazyflie2", floor_texture=floor_texture,
                               timestep=timestep, floor_margin=extent, controller="pid",
                               estimator=lambda sim: EstimatorSource(sim, [0], suite, seed=seed,
                                                                     fly_on_estimate=[0] if on_estimate else []))
    sim, flight, source = stack.sim, stack.flight, stack.estimator
    takeoff = sim.truth().position[0].copy()
    route = np.vstack([takeoff + [0, 0, height - takeoff[2]], np.c_[wp + takeoff[:2], np.full(len(wp), height)]])
    follower = WaypointFollower([route], speed=speed, accel=accel, acceptance_radius=0.05, yaw_mode="fixed", yaw=0.0)

    # a generous time limit: every segment at the speed limit, three times over, plus slack
    legs = np.linalg.norm(np.diff(np.vstack([takeoff, route]), axis=0), axis=1)
    limit = 3.0 * float(legs.sum()) / speed + 2.0 * len(legs) * speed / accel + 10.0
    t0, c0 = time.perf_counter(), time.process_time()
    chunk = 0.5  # seconds of flight between checks of the follower
    setpoints, hover_left, first = [], hover_s, True
    while sim.time < limit and hover_left > 1e-9 and not sim.crashed[0]:
        fl = flight.run(chunk, follower, reset_controller=first)
        first = False
        setpoints.append(fl.setpoint[:, 0])
        if follower.done[0]:
            hover_left -= chunk
        if progress:
            progress(sim.time, limit)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    duration = sim.time
    log = source.log(0)
    odo = source.odometry(0)
    summary = drift_report(log)
    s = odo.ekf.stats
    summary.update({
        "flow_mode": flow_mode, "noise": noise, "attitude": attitude, "seed": seed, "height_m": height,
        "speed_mps": speed, "flew_on": "estimate" if on_estimate else "truth",
        "reached_last_waypoint": bool(follower.done[0]),
        "flow_scale_error": source.sensors[0].flow.model.scale_error,
        "flow_samples": odo.flow_samples, "flow_invalid": odo.flow_invalid,
        "flow_outliers_injected": odo.flow_outliers, "flow_gate_rejected": s.flow_rejected,
        "range_accepted": s.range_accepted, "range_gate_rejected": s.range_rejected,
        "crashed": bool(sim.crashed[0]), "sim_time_s": duration, "wall_time_s": wall,
        "real_time_factor": duration / wall if wall > 0 else math.inf,
        "cpu_time_s": cpu,  # this process's CPU time: a load-independent cost figure
    })
    source.close()
    return OdometryFlightResult(summary, log, np.concatenate(setpoints), wall, duration, cpu)


def write_outputs(result: OdometryFlightResult, out: str | Path, title: str = "") -> dict[str, Path]:
    """CSV track, a PNG of true vs estimated paths and the JSON summary, each written atomically.

    The summary is written last: a folder holding ``odometry_summary.json`` holds the whole set
    (an interrupted run leaves no summary, and a rerun replaces the partial set)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    a = result.log.arrays()
    paths = {"summary": out / "odometry_summary.json", "track": out / "odometry_track.csv",
             "plot": out / "odometry_paths.png"}
    paths["summary"].unlink(missing_ok=True)  # an older run's summary must not vouch for this run's files
    cols = np.c_[a["t"], a["true_position"], a["est_position"], np.sqrt(a["pos_var"])]
    header = "t,true_x,true_y,true_z,est_x,est_y,est_z,sigma_x,sigma_y,sigma_z"
    with atomic_path(paths["track"]) as tmp:
        np.savetxt(tmp, cols, delimiter=",", header=header, comments="", fmt="%.6f")

    s = result.summary
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [1.2, 1]})
    ax.plot(result.reference[:, 0], result.reference[:, 1], color="0.7", lw=1, ls="--", label="commanded")
    ax.plot(a["true_position"][:, 0], a["true_position"][:, 1], color="C0", lw=1.6, label="true")
    ax.plot(a["est_position"][:, 0], a["est_position"][:, 1], color="C3", lw=1.2, label="estimated")
    ax.plot(*a["true_position"][-1, :2], "o", color="C0")
    ax.plot(*a["est_position"][-1, :2], "x", color="C3")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or f"{s['flow_mode']} flow, seed {s['seed']}, flew on the {s['flew_on']}", fontsize=10)
    err = np.linalg.norm(a["est_position"][:, :2] - a["true_position"][:, :2], axis=1)
    ax2.plot(a["t"], err, color="C3", label="horizontal error")
    ax2.plot(a["t"], 2 * np.sqrt(a["pos_var"][:, :2].sum(1)), color="0.5", ls=":", label="EKF 2-sigma")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("error (m)")
    ax2.legend(loc="upper left", fontsize=8)
    ax2.set_title(f"final {s['final_horizontal_error_m']:.3f} m, RMS {s['rms_horizontal_error_m']:.3f} m, "
                  f"{s['error_pct_of_distance']:.2f} % of {s['horizontal_distance_m']:.1f} m", fontsize=10)
    fig.tight_layout()
    with atomic_path(paths["plot"]) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    write_json_atomic(paths["summary"], result.summary)  # last: marks the set complete
    return paths
