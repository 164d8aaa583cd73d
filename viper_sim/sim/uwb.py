"""UWB two-way ranging to fixed anchors: the Crazyflie's Loco Positioning deck in TWR mode.

A position fix that flow odometry lacks: each reading is the distance from the drone's tag to
one anchor, anchors taken in turn (round robin), as the firmware's TWR tag does
(crazyflie-firmware ``src/deck/drivers/src/lpsTwrTag.c``). Figures and their sources:

- ``ekf_sigma_m`` 0.25 m: the standard deviation that driver hands the Kalman estimator with
  every distance (``dist.stdDev = 0.25``); the EKF here is told the same.
- ``sigma_m`` 0.10 m: the simulated reading's Gaussian error; Bitcraze gives the system's
  accuracy as about +-10 cm. So the filter, like the firmware's, assumes worse ranges than it gets.
- ``rate_hz`` 100: readings per second over all anchors. Assumed, not sourced: the deck's TWR
  rate depends on the anchor count and the TDMA set-up.
- ``outlier_prob`` 0: the share of readings with a multipath or non-line-of-sight error
  (``outlier_m`` added, always longer: a reflected path is never shorter than the direct one).
  Off by default: the demo's mock-up walls are below the drones and block no radio path.

Anchor positions are world (arena) metres; ``box_anchors`` places the usual eight, at the
corners of a box around the flight area, four low and four high.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.typed_config import Checked, bounds


@dataclass(frozen=True)
class UwbNoise(Checked):
    WHAT = "UWB ranging"

    sigma_m: float = field(default=0.10, metadata=bounds(0, 10))
    ekf_sigma_m: float = field(default=0.25, metadata=bounds(0, 10, lo_open=True))
    rate_hz: float = field(default=100.0, metadata=bounds(0, 1000, lo_open=True))
    outlier_prob: float = field(default=0.0, metadata=bounds(0, 1))
    outlier_m: float = field(default=0.5, metadata=bounds(0, 100))


@dataclass
class UwbSample:
    anchor: np.ndarray  # (3,) world metres
    distance: float  # m
    sigma: float  # the std the EKF is told (UwbNoise.ekf_sigma_m)
    outlier: bool = False


def box_anchors(lo_xy, hi_xy, z_low: float = 0.1, z_high: float = 2.0) -> np.ndarray:
    """(8, 3): the corners of the box [lo_xy, hi_xy] x [z_low, z_high], low ones first."""
    (x0, y0), (x1, y1) = np.asarray(lo_xy, float), np.asarray(hi_xy, float)
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return np.array([(x, y, z) for z in (z_low, z_high) for x, y in corners], float)


ANCHOR_REACH_M = 1000.0  # anchors lie within this many metres of the arena's origin on every axis


def check_anchors(anchors, what: str = "UWB anchors") -> np.ndarray:
    """The anchors as a finite (n, 3) array within ``ANCHOR_REACH_M`` of the origin, of at least 4 points not
    all in one plane (a fix in 3D needs that), or one sentence naming what is wrong."""
    a = np.asarray(anchors, float) if len(anchors) else np.zeros((0, 3))
    if a.ndim != 2 or a.shape[1] != 3 or not np.isfinite(a).all():
        raise ConfigError(f"{what} must be a list of [x, y, z] points in metres, got shape {a.shape}.")
    if len(a) and np.abs(a).max() > ANCHOR_REACH_M:
        raise ConfigError(f"{what} must lie within {ANCHOR_REACH_M:g} m of the arena's origin on every axis, "
                          f"got a coordinate of {float(np.abs(a).max()):g} m.")
    if len(a) < 4:
        raise ConfigError(f"{what}: a position fix needs at least 4 anchors, got {len(a)}.")
    if np.linalg.matrix_rank(a[1:] - a[0], tol=1e-6) < 3:
        raise ConfigError(f"{what} all lie in one plane (or on a line): the height is then not fixed; "
                          f"place at least one anchor off that plane.")
    return a


class UwbRanger:
    """One tag's readings: ``read(p_true)`` ranges the next anchor in turn."""

    def __init__(self, anchors, noise: UwbNoise | None = None, rng: np.random.Generator | int | None = 0):
        self.anchors = check_anchors(anchors)
        self.noise = noise or UwbNoise()
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._next = 0

    def read(self, p_true) -> UwbSample:
        a = self.anchors[self._next]
        self._next = (self._next + 1) % len(self.anchors)
        nz = self.noise
        d = float(np.linalg.norm(np.asarray(p_true, float) - a)) + float(self.rng.normal(0.0, nz.sigma_m))
        outlier = bool(nz.outlier_prob > 0 and self.rng.random() < nz.outlier_prob)
        if outlier:
            d += nz.outlier_m
        return UwbSample(a.copy(), max(d, 0.0), nz.ekf_sigma_m, outlier)
