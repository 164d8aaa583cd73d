"""Gain files: ``controllers/<airframe>_<controller>.yaml``, loaded and validated.

Every problem is a ``ConfigError`` that names the file and the field.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from viper_sim.errors import ConfigError
from viper_sim.sim.airframe import load_airframe

CONTROLLERS_DIR = Path(__file__).resolve().parents[2] / "controllers"
CONTROLLER_KINDS = ("pid", "lee")

# field -> expected kind: "vec3" (3 numbers >= 0 unless noted), "pos" (number > 0), "num", "unit"
_SCHEMA = {
    "pid": {
        "rates_hz": {"position": "pos", "attitude": "pos"},
        "position": {"kp": "vec3", "ki": "vec3", "i_limit": "vec3", "vel_max": "vec3"},
        "velocity": {"kp": "vec3", "ki": "vec3", "i_limit": "vec3", "tilt_limit_deg": "pos"},
        "attitude": {"kp": "vec3", "ki": "vec3", "kd": "vec3", "i_limit": "vec3"},
        "rate": {"kp": "vec3", "ki": "vec3", "kd": "vec3", "i_limit": "vec3"},
        "units": {"tilt_unit": "unit", "angle_unit": "unit", "thrust_per_unit": "pos", "torque_per_unit": "vec3"},
    },
    "lee": {
        "rates_hz": {"control": "pos"},
        "position": {"kx": "vec3", "kv": "vec3", "ki": "vec3", "i_limit": "vec3", "tilt_limit_deg": "pos"},
        "attitude": {"kR": "vec3", "kOmega": "vec3"},
    },
}
_OPTIONAL = {("rate", "rate_max"): "vec3"}


def gains_path(airframe: str, kind: str) -> Path:
    return CONTROLLERS_DIR / f"{airframe}_{kind}.yaml"


def _check(value, kind: str, where: str):
    if kind == "unit":
        if value not in ("deg", "rad"):
            raise ConfigError(f"{where} must be 'deg' or 'rad', got {value!r}.")
        return value
    if kind == "vec3":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * 3
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if arr.shape != (3,) or not np.isfinite(arr).all() or (arr < 0).any():
            raise ConfigError(f"{where} must be a number or a list of 3 non-negative numbers (x, y, z), got {value!r}.")
        return arr.tolist()
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} must be a number, got {value!r}.") from None
    if not np.isfinite(v) or (kind == "pos" and v <= 0):
        raise ConfigError(f"{where} must be a positive number, got {value!r}.")
    return v


def validate_gains(raw, source: str) -> dict:
    """Check a gain mapping (from YAML or a sweep) and return a normalised copy."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level.")
    kind = raw.get("controller")
    if kind not in CONTROLLER_KINDS:
        raise ConfigError(f"{source}: field 'controller' must be one of {CONTROLLER_KINDS}, got {kind!r}.")
    airframe = raw.get("airframe")
    load_airframe(airframe) if isinstance(airframe, str) else None
    if not isinstance(airframe, str):
        raise ConfigError(f"{source}: field 'airframe' must name an airframe, got {airframe!r}.")
    out = {"controller": kind, "airframe": airframe, "source": str(raw.get("source", ""))}
    for section, fields in _SCHEMA[kind].items():
        sec = raw.get(section)
        if not isinstance(sec, dict):
            raise ConfigError(f"{source}: section '{section}' is missing or not a mapping.")
        unknown = set(sec) - set(fields) - {f for (s, f) in _OPTIONAL if s == section}
        if unknown:
            raise ConfigError(f"{source}: field '{section}.{sorted(unknown)[0]}' is not known (expected {sorted(fields)}).")
        out[section] = {}
        for f, k in fields.items():
            if f not in sec:
                raise ConfigError(f"{source}: field '{section}.{f}' is missing.")
            out[section][f] = _check(sec[f], k, f"{source}: field '{section}.{f}'")
        for (s, f), k in _OPTIONAL.items():
            if s == section and f in sec:
                out[section][f] = _check(sec[f], k, f"{source}: field '{section}.{f}'")
    return out


def load_gains(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"gain file {path} does not exist.")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]}).") from None
    return validate_gains(raw, str(path))


def loop_divisors(gains: dict, dt: float) -> tuple[int, int]:
    """Physics steps per (outer, inner) controller tick; the rates must divide the physics rate."""
    rates = gains["rates_hz"]
    hz = [rates["position"], rates["attitude"]] if gains["controller"] == "pid" else [rates["control"]] * 2
    divs = []
    for r in hz:
        d = 1.0 / (r * dt)
        if abs(d - round(d)) > 1e-6 or round(d) < 1:
            raise ConfigError(f"controller rate {r} Hz must divide the physics rate {1 / dt:g} Hz (timestep {dt} s).")
        divs.append(int(round(d)))
    return divs[0], divs[1]


def make_controller(airframe: str, kind: str, n_drones: int, dt: float = 0.002, gains: dict | str | Path | None = None):
    """A controller for n drones of ``airframe``; gains from its YAML file unless given."""
    if kind not in CONTROLLER_KINDS:
        raise ConfigError(f"controller must be one of {CONTROLLER_KINDS}, got {kind!r}.")
    if gains is None:
        gains = load_gains(gains_path(airframe, kind))
    elif not isinstance(gains, dict):
        gains = load_gains(gains)
    if gains["controller"] != kind or gains["airframe"] != airframe:
        raise ConfigError(f"gain set is for {gains['airframe']}/{gains['controller']}, not {airframe}/{kind}.")
    af = load_airframe(airframe)
    if kind == "pid":
        from viper_sim.control.pid import CascadedPID

        return CascadedPID(af, gains, n_drones, dt)
    from viper_sim.control.geometric import GeometricController

    return GeometricController(af, gains, n_drones, dt)
