"""Airframes: the MJCF in ``assets/<name>/<name>.xml`` and the figures controllers need.

The MJCF is the single source of truth: mass, inertia, rotor positions, thrust limits,
yaw torque per newton and motor lag are read from it, so a controller's mixer and the
physics can never disagree.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from viper_sim.errors import ConfigError

ASSETS_DIR = Path(__file__).resolve().parents[2] / "assets"
AirframeName = Literal["crazyflie2", "x500", "whoop75"]  # each has assets/<name>/<name>.xml
AIRFRAMES: tuple[str, ...] = get_args(AirframeName)
GRAVITY = 9.81


@dataclass(frozen=True)
class Airframe:
    name: str
    path: Path
    mass: float                  # kg
    inertia: np.ndarray          # (3,) principal moments, kg m^2
    rotor_xy: np.ndarray         # (4, 2) rotor positions in the body frame, m
    yaw_coeff: np.ndarray        # (4,) reaction torque about body z per newton of thrust, m (signed)
    max_thrust: float            # N per motor
    motor_tau: float             # s, first-order motor lag
    hull_half_height: float      # m, for resting on the floor

    def __post_init__(self) -> None:
        # The sign of a rotor's reaction torque is its spin direction (mixers, HIL motor maps read it):
        # a zero would be taken silently for one of the two.
        for k, c in enumerate(np.asarray(self.yaw_coeff, dtype=float).ravel()):
            if not (np.isfinite(c) and c != 0.0):
                raise ConfigError(f"airframe {self.name!r} ({self.path}): motor {k + 1}'s yaw torque per newton "
                                  f"is {c:g}; each rotor needs a signed, finite, non-zero coefficient (its spin "
                                  "direction).")

    @property
    def hover_thrust(self) -> float:
        """Total thrust (N) that balances the weight."""
        return self.mass * GRAVITY

    @property
    def allocation(self) -> np.ndarray:
        """(4, 4) B with [T, tau_x, tau_y, tau_z] = B @ motor_thrusts."""
        x, y = self.rotor_xy[:, 0], self.rotor_xy[:, 1]
        return np.stack([np.ones(4), y, -x, self.yaw_coeff])


def airframe_path(name: str) -> Path:
    if name not in AIRFRAMES:
        raise ConfigError(f"airframe must be one of {AIRFRAMES}, got {name!r}.")
    path = ASSETS_DIR / name / f"{name}.xml"
    if not path.is_file():
        raise ConfigError(f"airframe {name!r}: its MJCF {path} is missing.")
    return path


def _floats(text: str | None, n: int, what: str, path: Path) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in (text or "").split()])
    except ValueError:
        vals = np.zeros(0)
    if vals.size != n:
        raise ConfigError(f"{path}: {what} must hold {n} numbers, got {text!r}.")
    return vals


@lru_cache(maxsize=None)
def load_airframe(name: str) -> Airframe:
    path = airframe_path(name)
    root = ET.parse(path).getroot()
    body = root.find("./worldbody/body[@name='drone0']")
    if body is None:
        raise ConfigError(f"{path}: no body named 'drone0'.")
    inertial = body.find("inertial")
    if inertial is None:
        raise ConfigError(f"{path}: body 'drone0' needs an <inertial> element.")
    mass = float(inertial.get("mass"))
    inertia = _floats(inertial.get("diaginertia"), 3, "inertial diaginertia", path)
    sites = {s.get("name"): s for s in body.iter("site")}
    rotor_xy, yaw, max_thrust, taus = [], [], [], []
    for k in range(1, 5):
        act = root.find(f"./actuator/general[@name='motor{k}_0']")
        if act is None:
            raise ConfigError(f"{path}: actuator 'motor{k}_0' is missing.")
        site = sites.get(act.get("site"))
        if site is None:
            raise ConfigError(f"{path}: actuator motor{k}_0 names site {act.get('site')!r}, which is not in drone0.")
        rotor_xy.append(_floats(site.get("pos"), 3, f"site {site.get('name')} pos", path)[:2])
        gear = _floats(act.get("gear"), 6, f"motor{k}_0 gear", path)
        yaw.append(gear[5])
        max_thrust.append(_floats(act.get("ctrlrange"), 2, f"motor{k}_0 ctrlrange", path)[1])
        taus.append(float(act.get("dynprm", "0").split()[0]))
    hull = body.find("./geom[@name='hull0']")
    if hull is None:
        raise ConfigError(f"{path}: collision geom 'hull0' is missing.")
    half_h = _floats(hull.get("size"), 3, "hull0 size", path)[2]
    return Airframe(name, path, mass, inertia, np.array(rotor_xy), np.array(yaw), float(max_thrust[0]),
                    float(taus[0]), float(half_h))
