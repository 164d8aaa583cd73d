"""Autopilot motor outputs -> the airframe's motor thrusts: per-airframe motor order and scaling.

Both autopilots number a quad X the same way (PX4 ``quad_x`` / ``CA_ROTOR*``, ArduPilot
``FRAME_CLASS=1 FRAME_TYPE=1``); body FRD, seen from above:

    output 1: front-right, counter-clockwise      output 3: front-left, clockwise
    output 4: back-right,  clockwise              output 2: back-left,  counter-clockwise

The airframes in ``assets/`` number their motors M1 front-right, M2 back-right, M3 back-left,
M4 front-left (the Crazyflie firmware's order). The map is found from the rotor positions in
the MJCF (``viper_sim.sim.airframe``), not hard-coded, so it is always

    autopilot output  1   2   3   4
    airframe motor    M1  M3  M4  M2

Scaling: PX4 sends ``HIL_ACTUATOR_CONTROLS.controls`` in 0..1 per motor; ArduPilot sends PWM
in microseconds, 1000 (off) .. 2000 (full), so u = (pwm - 1000) / 1000. The thrust is
``max_thrust * ((1 - expo) * u + expo * u**2)`` with ``expo`` matching the autopilot's own
thrust linearisation defaults: 0 for PX4 (``THR_MDL_FAC`` 0) and 0.65 for ArduPilot
(``MOT_THST_EXPO`` 0.65). Non-finite or negative commands (a disarmed PX4 may send NaN) give 0.

Spin: x500 props turn as the quad X above (M1 counter-clockwise). The crazyflie2 asset's
props turn the other way (M1 clockwise), so ``spin_reversed`` is True for it: an autopilot
flying it must have its yaw mixing reversed (PX4: flip the sign of ``CA_ROTOR0..3_KM``);
otherwise yaw control diverges. The map reports it rather than hiding it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.mavlink.choices import HIL_AUTOPILOTS
from viper_sim.sim.airframe import Airframe, load_airframe

AUTOPILOTS = HIL_AUTOPILOTS
# autopilot output j (0-based): (sign of body x FLU, sign of body y FLU, spins counter-clockwise seen from above)
QUAD_X_OUTPUTS = ((+1, -1, True), (-1, +1, True), (+1, +1, False), (-1, -1, False))
# Betaflight SITL sends 0..1 per motor in this same quad X order (sitl.c remaps its QUADX M1..M4 so);
# 0.5: half-way between linear and thrust ~ command^2 (a model choice, betaflight_bridge.py)
DEFAULT_EXPO = {"px4": 0.0, "ardupilot": 0.65, "betaflight": 0.5}
PWM_MIN, PWM_MAX = 1000.0, 2000.0


@dataclass(frozen=True)
class MotorMap:
    """Maps an autopilot's first four motor outputs onto one airframe's motors (thrust in N)."""

    airframe: str
    autopilot: str
    order: tuple[int, int, int, int]  # order[j] = airframe motor index (0-based) driven by output j
    max_thrust: float  # N per motor
    expo: float  # thrust curve: 0 linear in u, 1 quadratic
    spin_reversed: bool  # the airframe's props turn opposite to the autopilot's quad X

    def thrusts_from_unit(self, u) -> np.ndarray:
        """(4,) thrusts in the airframe's motor order from motor outputs in 0..1 (only the first 4 used)."""
        f = [0.0, 0.0, 0.0, 0.0]
        lin, quad = self.max_thrust * (1.0 - self.expo), self.max_thrust * self.expo
        for j, k in enumerate(self.order):  # four scalars: plain Python beats numpy's per-call overhead here
            x = float(u[j])
            if x > 0.0:  # NaN and negatives fail this test: no thrust
                x = min(x, 1.0)
                f[k] = lin * x + quad * x * x
        return np.array(f)

    def thrusts_from_pwm(self, pwm) -> np.ndarray:
        """(4,) thrusts from ArduPilot PWM values (microseconds; 1000 off, 2000 full)."""
        pwm = np.asarray(pwm, dtype=float)[:4]
        return self.thrusts_from_unit((pwm - PWM_MIN) / (PWM_MAX - PWM_MIN))

    def unit_from_thrust(self, f_out) -> np.ndarray:
        """Inverse of the thrust curve per output (thrusts in autopilot output order) -> u in 0..1."""
        x = np.clip(np.asarray(f_out, dtype=float) / self.max_thrust, 0.0, 1.0)
        e = self.expo
        if e <= 1e-9:
            return x
        return (-(1.0 - e) + np.sqrt((1.0 - e) ** 2 + 4.0 * e * x)) / (2.0 * e)


def motor_map(airframe: str | Airframe, autopilot: str, expo: float | None = None) -> MotorMap:
    """The documented map for ``airframe`` (name or loaded Airframe) flown by ``autopilot``."""
    if autopilot not in AUTOPILOTS:
        raise ConfigError(f"autopilot must be one of {AUTOPILOTS}, got {autopilot!r}.")
    af = airframe if isinstance(airframe, Airframe) else load_airframe(airframe)
    expo = DEFAULT_EXPO[autopilot] if expo is None else expo
    if not (isinstance(expo, (int, float)) and math.isfinite(expo) and 0.0 <= expo <= 1.0):
        raise ConfigError(f"motor thrust expo must be a number in [0, 1], got {expo!r}.")
    order, spins = [], []
    for sx, sy, ccw in QUAD_X_OUTPUTS:
        match = [k for k, (x, y) in enumerate(af.rotor_xy) if np.sign(x) == sx and np.sign(y) == sy]
        if len(match) != 1:
            raise ConfigError(f"airframe {af.name!r}: its rotor positions {af.rotor_xy.tolist()} are not a quad X.")
        k = match[0]
        order.append(k)
        # a counter-clockwise prop pushes the body clockwise (negative yaw torque about FLU z)
        spins.append((af.yaw_coeff[k] < 0) == ccw)
    if len(set(order)) != 4:
        raise ConfigError(f"airframe {af.name!r}: two autopilot outputs map onto one motor ({order}).")
    if all(spins):
        reversed_ = False
    elif not any(spins):
        reversed_ = True
    else:
        raise ConfigError(f"airframe {af.name!r}: its rotor spin directions {af.yaw_coeff.tolist()} are not a quad X.")
    return MotorMap(af.name, autopilot, tuple(order), float(af.max_thrust), float(expo), reversed_)
