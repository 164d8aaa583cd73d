"""Gain sets as frozen dataclasses: the typed schema of ``controllers/*.yaml``.

:class:`PidGains` (cascaded PID, ``control/pid.py``) and :class:`LeeGains` (geometric,
``control/geometric.py``). Files are read and checked by ``control/config.py``
(:func:`viper_sim.control.config.load_gains`); a per-axis gain (``Vec3``) is 3
non-negative numbers (x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Union

from viper_sim.typed_config import Checked, bounds

Vec3 = tuple[float, float, float]
MAX_GAIN = 1e9
MAX_RATE_HZ = 100_000.0


def _vec3(default=None):
    """A per-axis field: 3 numbers in [0, MAX_GAIN]; required unless a default is given."""
    meta = bounds(0, MAX_GAIN)
    return field(metadata=meta) if default is None else field(default=default, metadata=meta)


def _rate():
    return field(metadata=bounds(0, MAX_RATE_HZ, lo_open=True))


def _tilt_limit():
    return field(metadata=bounds(0, 89, lo_open=True))


# ----------------------------------------------------------------------------- cascaded PID


@dataclass(frozen=True)
class PidRates(Checked):
    position: float = _rate()  # position and velocity loops, Hz
    attitude: float = _rate()  # attitude and rate loops, Hz


@dataclass(frozen=True)
class PidPosition(Checked):
    kp: Vec3 = _vec3()
    ki: Vec3 = _vec3()
    i_limit: Vec3 = _vec3()
    vel_max: Vec3 = _vec3()


@dataclass(frozen=True)
class PidVelocity(Checked):
    kp: Vec3 = _vec3()
    ki: Vec3 = _vec3()
    i_limit: Vec3 = _vec3()
    tilt_limit_deg: float = _tilt_limit()


@dataclass(frozen=True)
class PidAttitude(Checked):
    kp: Vec3 = _vec3()
    ki: Vec3 = _vec3()
    kd: Vec3 = _vec3()
    i_limit: Vec3 = _vec3()


@dataclass(frozen=True)
class PidRate(Checked):
    kp: Vec3 = _vec3()
    ki: Vec3 = _vec3()
    kd: Vec3 = _vec3()
    i_limit: Vec3 = _vec3()
    rate_max: Vec3 | None = field(default=None, metadata=bounds(0, MAX_GAIN))  # body-rate setpoint limit


@dataclass(frozen=True)
class PidUnits(Checked):
    """How the firmware's output units map onto SI (see viper_sim/control/pid.py)."""

    tilt_unit: Literal["deg", "rad"] = "deg"
    angle_unit: Literal["deg", "rad"] = "deg"
    thrust_per_unit: float = field(default=1.0, metadata=bounds(0, MAX_GAIN, lo_open=True))
    torque_per_unit: Vec3 = _vec3((1.0, 1.0, 1.0))


@dataclass(frozen=True)
class PidGains(Checked):
    airframe: str
    controller: Literal["pid"]
    rates_hz: PidRates
    position: PidPosition
    velocity: PidVelocity
    attitude: PidAttitude
    rate: PidRate
    units: PidUnits
    source: str = ""

    def loop_rates(self) -> tuple[float, float]:
        """(outer, inner) loop rates, Hz."""
        return self.rates_hz.position, self.rates_hz.attitude


# ----------------------------------------------------------------------------- geometric (Lee)


@dataclass(frozen=True)
class LeeRates(Checked):
    control: float = _rate()  # the whole law runs at one rate, Hz


@dataclass(frozen=True)
class LeePosition(Checked):
    kx: Vec3 = _vec3()
    kv: Vec3 = _vec3()
    ki: Vec3 = _vec3()
    i_limit: Vec3 = _vec3()
    tilt_limit_deg: float = _tilt_limit()


@dataclass(frozen=True)
class LeeAttitude(Checked):
    kR: Vec3 = _vec3()
    kOmega: Vec3 = _vec3()


@dataclass(frozen=True)
class LeeGains(Checked):
    airframe: str
    controller: Literal["lee"]
    rates_hz: LeeRates
    position: LeePosition
    attitude: LeeAttitude
    source: str = ""

    def loop_rates(self) -> tuple[float, float]:
        return self.rates_hz.control, self.rates_hz.control


Gains = Union[PidGains, LeeGains]
GAIN_CLASSES: dict[str, type] = {"pid": PidGains, "lee": LeeGains}
