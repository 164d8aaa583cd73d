"""Position control above Betaflight: RC sticks in ANGLE mode, as a companion computer or a
mocap-driven ground station flies a Betaflight quad.

Betaflight stabilises attitude; ``RcPositionController`` turns a position setpoint (the project's
``WaypointFollower``: position, velocity and acceleration feed-forward) and the drone's state into
roll, pitch, yaw-rate and throttle channels:

- acceleration command ``a = kp (p_sp - p) + kd (v_sp - v) + a_ff`` (+ an integral on height, which
  learns the hover throttle), limited to ``max_tilt_deg``;
- tilt: the acceleration in the yaw-aligned frame becomes pitch (nose down to go forward) and
  roll (right side down to go right); stick = angle / ``angle_limit`` (the .cli file's linear rates);
- throttle: the thrust m |a + g| shared by four motors through the inverse of the bridge's thrust
  curve, then Betaflight's analog motor range (``motor_idle`` 5.5 % to full) and the throttle stick's
  ``min_check`` .. 2000 range; the integral absorbs what this model misses;
- yaw: a rate proportional to the heading error; Betaflight's yaw stick is clockwise-positive.

Channels (us): 1 roll, 2 pitch, 3 throttle, 4 yaw (AETR), 5 AUX1 (ARM above 1700), 6 AUX2 (ANGLE).
``BetaflightPilot`` sequences a flight through RC only: wait for the firmware (gyro calibration),
arm (AUX1 high, throttle low), take off (a vertical segment to the hover height), fly waypoint
legs, land (down to the floor, throttle low) and disarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from viper_sim.control.waypoints import WaypointFollower
from viper_sim.errors import ConfigError, LinkError
from viper_sim.mavlink.betaflight_bridge import RC_MAX, RC_MID, RC_MIN
from viper_sim.sim.airframe import GRAVITY
from viper_sim.sim.state import DroneState, yaw_of
from viper_sim.typed_config import Checked, bounds

ARM_HIGH = 1800
MOTOR_IDLE = 0.055  # Betaflight motor_idle 550 (5.5 %): the armed floor of the analog range
MIN_CHECK = 1050


GAIN = bounds(0)  # a gain or limit: a finite number >= 0


@dataclass(frozen=True)
class RcPositionGains(Checked):
    WHAT = "RC position gains"

    kp_xy: float = field(default=3.0, metadata=GAIN)  # 1/s^2
    kd_xy: float = field(default=2.6, metadata=GAIN)  # 1/s
    kp_z: float = field(default=6.0, metadata=GAIN)
    kd_z: float = field(default=4.0, metadata=GAIN)
    ki_z: float = field(default=3.0, metadata=GAIN)  # 1/s^3
    k_yaw: float = field(default=2.0, metadata=GAIN)  # 1/s: yaw rate per rad of heading error
    max_tilt_deg: float = field(default=25.0, metadata=bounds(0, 90, lo_open=True, hi_open=True))
    # the .cli file's angle_limit
    angle_limit_deg: float = field(default=30.0, metadata=bounds(0, 90, lo_open=True, hi_open=True))
    # the .cli file's yaw rate at full stick
    yaw_rate_max_deg_s: float = field(default=200.0, metadata=bounds(0, lo_open=True))
    max_integral_m_s2: float = field(default=4.0, metadata=GAIN)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_tilt_deg >= self.angle_limit_deg:  # the stick would saturate before the tilt limit
            raise ConfigError(f"max_tilt_deg {self.max_tilt_deg} must stay below angle_limit_deg "
                              f"{self.angle_limit_deg}.")


class RcPositionController:
    """Position setpoints -> RC channels in ANGLE mode, per drone (n drones, one state each)."""

    def __init__(self, n: int, mass: float, motors, gains: RcPositionGains | None = None):
        self.n, self.mass, self.motors = n, float(mass), motors
        self.g = gains or RcPositionGains()  # checked when built
        self.integral_z = np.zeros(n)

    def reset(self) -> None:
        self.integral_z[:] = 0.0

    def channels(self, i: int, dt: float, position, velocity, quaternion, sp_pos, sp_vel, sp_acc, sp_yaw,
                 integrate: bool = True) -> tuple[int, int, int, int]:
        """(roll, pitch, throttle, yaw) in us for drone i."""
        g = self.g
        e = np.asarray(sp_pos, dtype=float) - position
        ev = np.asarray(sp_vel, dtype=float) - velocity
        a = np.array([g.kp_xy * e[0] + g.kd_xy * ev[0], g.kp_xy * e[1] + g.kd_xy * ev[1],
                      g.kp_z * e[2] + g.kd_z * ev[2]]) + np.asarray(sp_acc, dtype=float)
        if integrate:
            self.integral_z[i] = float(np.clip(self.integral_z[i] + g.ki_z * e[2] * dt,
                                               -g.max_integral_m_s2, g.max_integral_m_s2))
        a[2] += self.integral_z[i]
        up = max(a[2] + GRAVITY, 0.3 * GRAVITY)
        tan_max = math.tan(math.radians(g.max_tilt_deg))
        h = math.hypot(a[0], a[1])
        if h > up * tan_max:
            a[:2] *= up * tan_max / h
        psi = float(yaw_of(np.asarray(quaternion)[None])[0])
        c, s = math.cos(psi), math.sin(psi)
        fwd, left = c * a[0] + s * a[1], -s * a[0] + c * a[1]
        pitch_deg = math.degrees(math.atan2(fwd, up))  # nose down: forward
        roll_deg = math.degrees(math.atan2(-left, up))  # right side down: to the right (-left)
        thrust = self.mass * math.sqrt(a[0] ** 2 + a[1] ** 2 + up ** 2)
        u = float(self.motors.unit_from_thrust([thrust / 4])[0])
        throttle = MIN_CHECK + (RC_MAX - MIN_CHECK) * max(u - MOTOR_IDLE, 0.0) / (1.0 - MOTOR_IDLE)
        yaw_err = (float(sp_yaw) - psi + math.pi) % (2 * math.pi) - math.pi
        yaw_rate_ccw = math.degrees(g.k_yaw * yaw_err)
        return (_stick(roll_deg / g.angle_limit_deg), _stick(pitch_deg / g.angle_limit_deg),
                int(round(min(max(throttle, RC_MIN), RC_MAX))), _stick(-yaw_rate_ccw / g.yaw_rate_max_deg_s))


def _stick(d: float) -> int:
    return int(round(RC_MID + 500 * min(max(d, -1.0), 1.0)))


@dataclass(frozen=True)
class FlightPlan:
    hover_z: float = 0.5  # m, height of the body centre above the floor (z = 0)
    speed: float = 0.5  # m/s along legs
    accel: float = 1.0
    climb_speed: float = 0.4
    acceptance_radius: float = 0.05
    boot_s: float = 3.0  # RC centred, throttle low, disarmed: gyro calibration and boot grace
    spool_s: float = 0.5  # armed at idle before the take-off


class BetaflightPilot:
    """Flies every drone of a ``BetaflightBridge`` through RC: arm, take-off, legs, land, disarm.

    Phases per drone: ``boot`` -> ``arming`` -> ``flying`` (segments of the follower) -> ``landing`` ->
    ``landed`` (disarmed). ``goto(targets)`` queues new legs; ``step_hook`` is the bridge's
    ``before_step`` callback."""

    def __init__(self, bridge, plan: FlightPlan | None = None, gains: RcPositionGains | None = None,
                 state_source=None):
        """``state_source(i)``: a ``DroneState`` row the position controller flies on (an estimator's,
        ``estimation.EstimatorSource.state``); default the simulator's truth."""
        self.bridge, self.plan = bridge, plan or FlightPlan()
        self.state_source = state_source
        sim = bridge.sim
        self.n = sim.n
        self.ctrl = RcPositionController(self.n, sim.airframe.mass, bridge.motors, gains)
        self.floor_z = sim.truth().position[:, 2].copy()
        self.phase = ["boot"] * self.n
        self.t_phase = np.zeros(self.n)
        self.follower: WaypointFollower | None = None
        self.armed_seen = np.zeros(self.n, dtype=bool)
        self.landed_at = np.full(self.n, np.nan)

    # ------------------------------------------------------------------ commands
    def fly(self, waypoints: list, yaw: float = 0.0) -> None:
        """Legs from where each drone is through ``waypoints[i]`` ((m, 3) arena ENU), heading ``yaw``
        (rad, ENU: counter-clockwise from east)."""
        s = self.bridge.sim.truth()
        self.follower = WaypointFollower([np.asarray(w, dtype=float) for w in waypoints], speed=self.plan.speed,
                                         accel=self.plan.accel, acceptance_radius=self.plan.acceptance_radius,
                                         yaw=yaw)
        self._sp = self.follower.update(self.bridge.sim.time, s)

    def run_until(self, done, timeout_s: float, on_step=None) -> bool:
        """Step the bridge (this pilot setting the RC) until ``done()`` or ``timeout_s`` of simulated
        time; ``on_step(bridge)`` after every step (the tests record the truth there)."""
        br = self.bridge
        t_end = br.sim.time + timeout_s
        while not done():
            if br.sim.time >= t_end:
                return False
            self.step_hook(br)
            br.step()
            if on_step is not None:
                on_step(br)
        return True

    def arm(self, timeout_s: float = 10.0) -> None:
        """Boot (gyro calibration, throttle low) and arm every drone through AUX1; LinkError if one does not."""
        if not self.run_until(lambda: all(p == "armed" for p in self.phase), self.plan.boot_s + timeout_s):
            bad = [i for i, p in enumerate(self.phase) if p != "armed"]
            raise LinkError(f"Betaflight SITL of drone {bad[0]} did not arm within {timeout_s:g} s of simulated "
                            f"time after its boot (its motors never spun up on AUX1).")

    def take_off(self) -> None:
        for i, ph in enumerate(self.phase):
            if ph == "armed":
                self.phase[i] = "flying"
        s = self.bridge.sim.truth()
        wps = [np.array([[p[0], p[1], self.plan.hover_z]]) for p in s.position]
        self.fly(wps, self._yaw())
        self.follower.speed = self.plan.climb_speed

    def land(self) -> None:
        s = self.bridge.sim.truth()
        self.fly([np.array([[p[0], p[1], self.floor_z[i] - 0.05]]) for i, p in enumerate(s.position)], self._yaw())
        self.follower.speed = self.plan.climb_speed * 0.75
        for i in range(self.n):
            self.phase[i] = "landing"

    def _yaw(self) -> float:
        return float(self.follower.yaw[0]) if self.follower is not None else 0.0

    @property
    def done(self) -> np.ndarray:
        return np.zeros(self.n, dtype=bool) if self.follower is None else self.follower.done.copy()

    # ------------------------------------------------------------------ per step
    def step_hook(self, bridge) -> None:
        if not bridge.rc_due:  # sticks change with each RC packet (100 Hz), not each PID step
            return
        sim = bridge.sim
        t = sim.time
        s = sim.truth_view()
        if self.state_source is not None:  # fly on the estimates (the attitude stays the firmware's business)
            est = [self.state_source(i) for i in range(self.n)]
            s = DroneState(np.stack([e.position for e in est]), np.stack([e.velocity for e in est]), s.quaternion,
                           s.body_rates)
        dt = bridge.config.rc_period_s
        if self.follower is not None:
            self._sp = self.follower.update(t, s)
        for i, v in enumerate(bridge.vehicles):
            spinning = max(v.outputs) > 0.01
            ph = self.phase[i]
            aux1 = RC_MIN
            if ph == "boot":
                ch = (RC_MID, RC_MID, RC_MIN, RC_MID)
                if t >= self.plan.boot_s:
                    self.phase[i], self.t_phase[i] = "arming", t
            elif ph == "arming":
                ch, aux1 = (RC_MID, RC_MID, RC_MIN, RC_MID), ARM_HIGH
                self.armed_seen[i] |= spinning
                if self.armed_seen[i] and t - self.t_phase[i] >= self.plan.spool_s:
                    self.phase[i] = "armed"
            elif ph == "landed":
                ch = (RC_MID, RC_MID, RC_MIN, RC_MID)
            else:
                aux1 = ARM_HIGH
                if self.follower is None:
                    ch = (RC_MID, RC_MID, RC_MIN, RC_MID)
                else:
                    sp = self._sp
                    ch = self.ctrl.channels(i, dt, s.position[i], s.velocity[i], s.quaternion[i], sp.position[i],
                                            sp.velocity[i], sp.acceleration[i], sp.yaw[i])
                if ph == "landing" and s.position[i, 2] < self.floor_z[i] + 0.01 and abs(s.velocity[i, 2]) < 0.05:
                    self.phase[i], self.landed_at[i] = "landed", t
                    aux1, ch = RC_MIN, (RC_MID, RC_MID, RC_MIN, RC_MID)
            bridge.set_rc(i, [*ch, aux1, ARM_HIGH])  # AUX2 high: ANGLE mode throughout

    def armed(self) -> np.ndarray:
        return np.array([p in ("armed", "flying", "landing") for p in self.phase])


__all__ = ["RcPositionController", "RcPositionGains", "BetaflightPilot", "FlightPlan"]
