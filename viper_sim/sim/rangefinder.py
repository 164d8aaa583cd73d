"""Time-of-flight rangefinder (VL53L1x class) on MuJoCo's ``rangefinder`` sensor.

Noise law from the Crazyflie firmware's zranger2 driver: std(d) = 2.5 mm * (1 + exp(k (d -
2.5 m))) with k chosen so that std(4 m) = 0.2 m; that is 2.5 mm at 1 m, growing steeply
past 2.5 m. Readings beyond ``max_range`` (4 m) or with no surface hit are invalid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.typed_config import Checked, bounds

POSITIVE = bounds(0, lo_open=True)


@dataclass(frozen=True)
class RangeNoise(Checked):
    WHAT = "rangefinder"

    max_range: float = field(default=4.0, metadata=POSITIVE)  # m
    std_a: float = field(default=0.0025, metadata=POSITIVE)  # m, std at d_a
    d_a: float = field(default=2.5, metadata=bounds(0))  # m
    std_b: float = field(default=0.2, metadata=POSITIVE)  # m, std at d_b
    d_b: float = field(default=4.0, metadata=bounds(0))  # m
    outlier_prob: float = field(default=0.0, metadata=bounds(0, 1))
    enabled: bool = True  # False: exact distances (still limited by max_range)
    rate_hz: float = field(default=40.0, metadata=POSITIVE)  # the driver's 25 ms measurement period

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.d_a == self.d_b:  # sigma's growth rate divides by d_b - d_a
            raise ConfigError(f"rangefinder d_a and d_b must differ, both are {self.d_a!r}.")

    @classmethod
    def off(cls) -> "RangeNoise":
        return cls(enabled=False)

    def sigma(self, d: float) -> float:
        """Std of a reading at distance d: the firmware's law, also what the EKF assumes."""
        k = math.log(self.std_b / self.std_a) / (self.d_b - self.d_a)
        return self.std_a * (1.0 + math.exp(k * (d - self.d_a)))


@dataclass
class RangeSample:
    distance: float  # m along the sensor axis
    valid: bool
    sigma: float
    outlier: bool = False


class RangeNoiseModel:
    def __init__(self, noise: RangeNoise | None = None, rng: np.random.Generator | int | None = 0):
        self.noise = noise or RangeNoise()  # checked when built (RangeNoise is Checked)
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    def apply(self, d_true: float) -> RangeSample:
        n = self.noise
        # MuJoCo clamps the reading at the sensor's cutoff: a saturated reading is out of range
        if not np.isfinite(d_true) or d_true < 0 or d_true >= n.max_range - 1e-9:
            return RangeSample(float("nan"), False, float("inf"))
        sigma = n.sigma(d_true)
        if not n.enabled:
            return RangeSample(float(d_true), True, sigma)
        d = d_true + self.rng.normal(0.0, sigma)
        outlier = bool(n.outlier_prob and self.rng.random() < n.outlier_prob)
        if outlier:
            d = self.rng.uniform(0.0, n.max_range)
        return RangeSample(float(max(d, 0.0)), True, sigma, outlier)


class Rangefinder:
    """One drone's downward ToF sensor read from MuJoCo (it returns -1 when nothing is hit)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, sensor: str,
                 noise: RangeNoise | None = None, rng: np.random.Generator | int | None = 0):
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, sensor)
        if sid < 0 or model.sensor_type[sid] != mujoco.mjtSensor.mjSENS_RANGEFINDER:
            raise ConfigError(f"the MuJoCo model has no rangefinder sensor named {sensor!r}.")
        self.data = data
        self.adr = int(model.sensor_adr[sid])
        self.noise_model = RangeNoiseModel(noise, rng)
        self.rate_hz = self.noise_model.noise.rate_hz

    @classmethod
    def for_drone(cls, model, data, i: int, noise: RangeNoise | None = None, rng=0) -> "Rangefinder":
        return cls(model, data, f"range{i}", noise, rng)

    def true_distance(self) -> float:
        d = float(self.data.sensordata[self.adr])
        return d if d >= 0 else float("inf")

    def read(self) -> RangeSample:
        return self.noise_model.apply(self.true_distance())
