"""Tuning tools: step responses, path tracking and gain sweeps, with plots.

All runs use one drone in an open scene, starting in hover at ``height`` (motors spun
up, controller settled for ``settle`` seconds before the test begins).
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from viper_sim.control.config import gains_path, gains_to_dict, load_gains, validate_gains
from viper_sim.control.flight_stack import build_flight_stack
from viper_sim.control.trajectories import PathReference
from viper_sim.control.types import Setpoint
from viper_sim.errors import ConfigError
from viper_sim.io_atomic import atomic_path, write_text_atomic
from viper_sim.sim.multirotor import PhysicsOptions
from viper_sim.typed_config import read_yaml_mapping

AXES = {"x": 0, "y": 1, "z": 2}


def _flight(airframe: str, controller: str, gains: dict | None, dt: float, height: float,
            physics: PhysicsOptions | None = None):
    stack = build_flight_stack(None, 1, [[0.0, 0.0, height]], airframe=airframe, timestep=dt, physics=physics,
                               hover=True, controller=controller, gains=gains)
    return stack.sim, stack.flight


@dataclass
class StepResult:
    airframe: str
    controller: str
    axis: str
    size: float
    t: np.ndarray
    response: np.ndarray          # position along the axis minus its start, m
    metrics: dict = field(default_factory=dict)


def step_metrics(t: np.ndarray, y: np.ndarray, size: float, band: float = 0.05) -> dict:
    """Rise time (10-90 %), overshoot (% of the step), settling time (last entry into
    +-band of the step around its target), steady-state error (mean over the last 0.5 s)."""
    t = t - t[0]
    s = np.sign(size) if size else 1.0
    yn = y * s / abs(size)                                        # normalised: 0 -> 1
    i10 = np.flatnonzero(yn >= 0.1)
    i90 = np.flatnonzero(yn >= 0.9)
    rise = float(t[i90[0]] - t[i10[0]]) if i10.size and i90.size else float("nan")
    overshoot = float(max(0.0, yn.max() - 1.0) * 100)
    outside = np.flatnonzero(np.abs(yn - 1.0) > band)
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] + 1 < len(t):
        settle = float(t[outside[-1] + 1])
    else:
        settle = float("nan")                                     # never settled in the window
    tail = t >= t[-1] - 0.5
    sse = float(abs(size) - np.mean(y[tail] * s))
    return {"rise_time_s": rise, "overshoot_pct": overshoot, "settling_time_s": settle,
            "settling_band_pct": band * 100, "steady_state_error_m": sse}


def step_test(airframe: str = "crazyflie2", controller: str = "pid", axis: str = "x", size: float = 0.5, *,
              duration: float = 4.0, dt: float = 0.002, gains: dict | None = None, height: float = 1.0,
              settle: float = 1.0, band: float = 0.05) -> StepResult:
    if axis not in AXES:
        raise ConfigError(f"axis must be one of {tuple(AXES)}, got {axis!r}.")
    if size == 0:
        raise ConfigError("step size must be non-zero.")
    sim, flight = _flight(airframe, controller, gains, dt, height)
    start = sim.truth().position.copy()
    flight.run(settle, Setpoint.hold(start))
    target = start.copy()
    target[0, AXES[axis]] += size
    log = flight.run(duration, Setpoint.hold(target), reset_controller=False)
    k = AXES[axis]
    y = log.position[:, 0, k] - start[0, k]
    r = StepResult(airframe, controller, axis, float(size), log.t - log.t[0], y, step_metrics(log.t, y, size, band))
    r.metrics["crashed"] = bool(log.crashed.any())
    return r


@dataclass
class TrackResult:
    airframe: str
    controller: str
    path: str
    speed: float
    t: np.ndarray
    reference: np.ndarray      # (T, 3)
    position: np.ndarray       # (T, 3)
    metrics: dict = field(default_factory=dict)


def track_test(airframe: str = "crazyflie2", controller: str = "pid", path: str = "square", speed: float = 0.5, *,
               size: float = 1.0, laps: float = 1.0, dt: float = 0.002, gains: dict | None = None,
               height: float = 1.0, settle: float = 1.0) -> TrackResult:
    """Fly ``laps`` of the path (side / width ``size`` m) at ``speed``; RMSE of position
    against the time-parameterised reference, per axis and in 3D."""
    ref = PathReference(path, speed, size, [[0.0, 0.0, height]])
    sim, flight = _flight(airframe, controller, gains, dt, height)
    # start hovering where the path starts
    start = np.array([[0.0, 0.0, height]]) + ref.start_offset()
    sim.reset(positions=start, hover=True)
    flight.run(settle, Setpoint.hold(start))
    t0 = sim.time
    duration = ref.lead_in + laps * ref.period
    log = flight.run(duration, lambda t: ref(t - t0), reset_controller=False)
    err = log.position[:, 0] - log.setpoint[:, 0]
    rmse = np.sqrt(np.mean(err**2, axis=0))
    m = {"rmse_x_m": float(rmse[0]), "rmse_y_m": float(rmse[1]), "rmse_z_m": float(rmse[2]),
         "rmse_m": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
         "max_error_m": float(np.linalg.norm(err, axis=1).max()),
         "duration_s": float(duration), "crashed": bool(log.crashed.any())}
    return TrackResult(airframe, controller, path, float(speed), log.t - t0, log.setpoint[:, 0], log.position[:, 0], m)


# ---------------------------------------------------------------- sweeps
_COMPONENTS = {"x": [0], "y": [1], "z": [2], "xy": [0, 1], "xyz": [0, 1, 2]}


def parse_grid(spec: str) -> dict[str, list[float]]:
    """A YAML file path, or inline ``attitude.kp.xy=6,8,10;rate.kp.xy=200,250``.

    Keys: ``section.field`` (all components) or ``section.field.x|y|z|xy|xyz``."""
    p = Path(spec)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        if not p.is_file():
            raise ConfigError(f"sweep grid file {p} does not exist.")
        raw = read_yaml_mapping(p, "sweep grid")  # binary, invalid or non-mapping files: one sentence
        if not raw:
            raise ConfigError(f"{p}: a sweep grid must map gain keys to lists of values.")
        items = raw.items()
        where = str(p)
    else:
        items = []
        for part in filter(None, (s.strip() for s in spec.split(";"))):
            if "=" not in part:
                raise ConfigError(f"sweep grid entry {part!r} must look like section.field=v1,v2.")
            k, v = part.split("=", 1)
            items.append((k.strip(), [x for x in v.split(",") if x.strip()]))
        where = "inline grid"
    grid = {}
    for k, vals in items:
        vals = vals if isinstance(vals, list) else [vals]
        try:
            grid[str(k)] = [float(v) for v in vals]
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: values of {k!r} must be numbers, got {vals!r}.") from None
        if not grid[str(k)]:
            raise ConfigError(f"{where}: {k!r} has no values.")
    if not grid:
        raise ConfigError(f"{where}: the sweep grid is empty.")
    return grid


def apply_gain(gains: dict, key: str, value: float) -> dict:
    parts = key.split(".")
    if len(parts) not in (2, 3):
        raise ConfigError(f"sweep key {key!r} must be section.field or section.field.x|y|z|xy|xyz.")
    sec, fld = parts[0], parts[1]
    if sec not in gains or not isinstance(gains[sec], dict) or fld not in gains[sec]:
        raise ConfigError(f"sweep key {key!r}: the gain file has no field '{sec}.{fld}'.")
    cur = gains[sec][fld]
    if isinstance(cur, list):
        comps = _COMPONENTS.get(parts[2] if len(parts) == 3 else "xyz")
        if comps is None:
            raise ConfigError(f"sweep key {key!r}: component must be one of {tuple(_COMPONENTS)}.")
        cur = list(cur)
        for c in comps:
            cur[c] = value
        gains[sec][fld] = cur
    else:
        gains[sec][fld] = value
    return gains


def sweep(airframe: str, controller: str, grid: dict[str, list[float]], test: str = "step", *, base: dict | None = None,
          progress=print, max_overshoot: float = 10.0, **test_kwargs) -> list[dict]:
    """Run ``test`` (step or track) for every combination; ranked best first.

    step: candidates that settle with overshoot <= max_overshoot rank first, by settling
    time; the rest after, by settling time. track: by 3D RMSE. Crashes rank last."""
    if test not in ("step", "track"):
        raise ConfigError(f"sweep test must be 'step' or 'track', got {test!r}.")
    base = base or load_gains(gains_path(airframe, controller))
    keys = list(grid)
    rows = []
    combos = list(itertools.product(*(grid[k] for k in keys)))
    for j, combo in enumerate(combos):
        g = gains_to_dict(base)  # a plain mapping to edit; validate_gains builds the candidate's gain set
        for k, v in zip(keys, combo):
            apply_gain(g, k, v)
        g = validate_gains(g, f"sweep candidate {j + 1}")
        if test == "step":
            m = step_test(airframe, controller, gains=g, **test_kwargs).metrics
        else:
            m = track_test(airframe, controller, gains=g, **test_kwargs).metrics
        row = {**dict(zip(keys, combo)), **m}
        rows.append(row)
        if progress:
            summary = (f"settle {m['settling_time_s']:.2f} s, overshoot {m['overshoot_pct']:.1f} %" if test == "step"
                       else f"rmse {m['rmse_m'] * 100:.2f} cm")
            progress(f"[{j + 1}/{len(combos)}] {', '.join(f'{k}={v:g}' for k, v in zip(keys, combo))}: {summary}")

    def rank(r):
        if r.get("crashed"):
            return (3, 0.0)
        if test == "track":
            return (0, r["rmse_m"])
        st = r["settling_time_s"]
        st = np.inf if np.isnan(st) else st
        return (0 if r["overshoot_pct"] <= max_overshoot and np.isfinite(st) else 1, st)

    rows.sort(key=rank)
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    return rows


# ---------------------------------------------------------------- output
def _save_fig(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path


def plot_step(r: StepResult, path: str | os.PathLike) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = r.metrics
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(r.t, r.response, label=f"{r.axis} response")
    ax.axhline(r.size, color="k", lw=0.8, ls="--", label="target")
    b = m["settling_band_pct"] / 100 * abs(r.size)
    ax.axhspan(r.size - b, r.size + b, color="g", alpha=0.12, label=f"+-{m['settling_band_pct']:g} % band")
    if np.isfinite(m["settling_time_s"]):
        ax.axvline(m["settling_time_s"], color="g", lw=0.8)
    ax.set(xlabel="time since step (s)", ylabel=f"{r.axis} (m)",
           title=f"{r.airframe} / {r.controller}: {r.size:g} m step in {r.axis}  "
                 f"rise {m['rise_time_s']:.2f} s, overshoot {m['overshoot_pct']:.1f} %, "
                 f"settle {m['settling_time_s']:.2f} s")
    ax.title.set_fontsize(9)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = _save_fig(fig, Path(path))
    plt.close(fig)
    return out


def plot_track(r: TrackResult, path: str | os.PathLike) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = r.metrics
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
    a1.plot(r.reference[:, 0], r.reference[:, 1], "k--", lw=1, label="reference")
    a1.plot(r.position[:, 0], r.position[:, 1], lw=1.2, label="flown")
    a1.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title=f"{r.path} at {r.speed:g} m/s")
    a1.legend(fontsize=8)
    err = r.position - r.reference
    for k, name in enumerate("xyz"):
        a2.plot(r.t, err[:, k] * 100, label=f"{name}: rmse {m[f'rmse_{name}_m'] * 100:.2f} cm")
    a2.set(xlabel="time (s)", ylabel="error (cm)",
           title=f"{r.airframe} / {r.controller}: rmse {m['rmse_m'] * 100:.2f} cm")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    out = _save_fig(fig, Path(path))
    plt.close(fig)
    return out


def write_table(rows: list[dict], path: str | os.PathLike) -> Path:
    """Ranked sweep rows as CSV."""
    keys = list(rows[0]) if rows else []
    keys = ["rank"] + [k for k in keys if k != "rank"]
    lines = [",".join(keys)] + [",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]) for k in keys)
                                for r in rows]
    write_text_atomic(path, "\n".join(lines) + "\n")
    return Path(path)
