"""What the autopilot senses in HIL, from the project's own sensor models, in NED / FRD.

One ``HilSensors`` per drone reads the MuJoCo truth and the project's sensor models
(``sim.imu.Imu``, ``sim.rangefinder.Rangefinder``, ``estimation.flow_sensor.AnalyticFlowSensor``)
and turns them into the fields of the MAVLink HIL messages (PX4) and of ArduPilot's JSON
frame. Frames and units on the wire:

- IMU: FRD body, accel m/s^2 (about (0, 0, -9.81) at rest), gyro rad/s; MuJoCo gives FLU.
- mag: gauss, FRD body, from a configurable NED field (default: Zurich, PX4 SITL's home).
- baro: ISA pressure (hPa) and temperature (deg C) at home altitude + height, optional noise.
- GPS: lat/lon degE7, alt mm AMSL, eph/epv cm, NED velocity cm/s, from the geodetic home
  (``frames.GeodeticHome``: ENU origin = home), optional white position noise.
- flow (``HIL_OPTICAL_FLOW``): integrated flow in rad about FRD x / y as MAVLink defines it
  (rotation about +x gives +x flow, motion along +y gives -x flow, along +x gives +y flow),
  i.e. integrated_x = raw_y dt and integrated_y = raw_x dt of the Crazyflie-convention raw
  flow; integrated gyro rad FRD; quality 0..255 (0 invalid); distance m.
- range (``DISTANCE_SENSOR``): cm, orientation 25 (MAV_SENSOR_ROTATION_PITCH_270, downward),
  signal_quality 100 valid / 1 invalid (current_distance = max + 1 then).
- truth (``HIL_STATE_QUATERNION``): FRD -> NED quaternion, FRD rates, velocity cm/s,
  specific force in mG.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.estimation.flow_sensor import AnalyticFlowSensor, FlowNoise
from viper_sim.estimation.sensor_modes import NoisePreset
from viper_sim.mavlink.frames import (
    GeodeticHome,
    enu_to_ned,
    flu_to_frd,
    ned_to_enu,
    pressure_at_altitude,
    temperature_at_altitude,
)
from viper_sim.sim.imu import Imu, ImuNoise
from viper_sim.sim.rangefinder import Rangefinder, RangeNoise
from viper_sim.typed_config import Checked, bounds

FIELDS_UPDATED_ALL_BUT_AIRSPEED = 7167  # HIL_SENSOR bits 0-9, 11, 12: accel, gyro, mag, baro, pressure alt, temp
SENSOR_ROTATION_DOWNWARD = 25  # MAV_SENSOR_ROTATION_PITCH_270
G_MG = 9.80665 / 1000.0  # m/s^2 per mG


def _noise_preset(name: str) -> tuple[ImuNoise, FlowNoise, RangeNoise]:
    if name == "full":
        return ImuNoise(), FlowNoise(), RangeNoise()
    if name == "white":
        return ImuNoise.white_only(), FlowNoise.white_only(), RangeNoise()
    return ImuNoise.off(), FlowNoise.off(), RangeNoise.off()


@dataclass(frozen=True)
class HilSensorConfig(Checked):
    """Rates, noise and environment of the HIL sensor set (one for every drone of a bridge)."""

    WHAT = "hil sensors"

    sensor_rate_hz: float = field(default=250.0, metadata=bounds(10, 2000))  # HIL_SENSOR (and the lockstep step)
    gps: bool = True  # False: indoor flight, no HIL_GPS
    gps_rate_hz: float = field(default=10.0, metadata=bounds(1, 50))
    # white noise std, horizontal / vertical, m
    gps_noise_m: tuple[float, float] = field(default=(0.05, 0.08), metadata=bounds(0, 100))
    flow_rate_hz: float = field(default=100.0, metadata=bounds(1, 500))
    state_rate_hz: float = field(default=250.0, metadata=bounds(1, 2000))  # HIL_STATE_QUATERNION (ground truth)
    noise: NoisePreset = "full"  # IMU, flow and range noise presets (estimation.odometry)
    baro_noise_m: float = field(default=0.05, metadata=bounds(0, 10))
    # gauss, Zurich (WMM), 0.486 G
    mag_field_ned: tuple[float, float, float] = field(default=(0.2182, 0.0111, 0.4347), metadata=bounds(-100, 100))
    floor_z: float = 0.0  # m, the floor the flow sensor sees
    texture_quality: float = field(default=1.0, metadata=bounds(0, 1))  # flow quality the floor allows (low: < 0.35)
    seed: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name, n in (("gps_noise_m", 2), ("mag_field_ned", 3)):
            if len(getattr(self, name)) != n:
                raise ConfigError(f"hil sensors {name} must be {n} numbers, got {getattr(self, name)!r}.")


class _Due:
    """Fires at a fixed rate of simulated time (first at t = 0)."""

    def __init__(self, rate_hz: float):
        self.period = 1.0 / rate_hz
        self.next_t = 0.0

    def __call__(self, t: float) -> bool:
        if t + 1e-9 < self.next_t:
            return False
        # catch up without firing a burst after a reset or a jump
        self.next_t = max(self.next_t + self.period, t + 0.5 * self.period)
        return True

    def reset(self) -> None:
        self.next_t = 0.0


class HilSensors:
    """The sensor messages' content for drone ``i`` of a ``MultiDroneSim``."""

    def __init__(self, sim, i: int, home: GeodeticHome | None = None, config: HilSensorConfig | None = None):
        self.sim, self.i = sim, i
        self.home = home or GeodeticHome()
        self.config = cfg = config or HilSensorConfig()
        imu_noise, flow_noise, range_noise = _noise_preset(cfg.noise)
        seed = cfg.seed * 7919 + i  # one independent stream per drone and seed
        self.imu = Imu.for_drone(sim.model, sim.data, i, imu_noise, rng=np.random.default_rng([seed, 1]))
        self.range = Rangefinder.for_drone(sim.model, sim.data, i, range_noise, rng=np.random.default_rng([seed, 2]))
        self.flow = AnalyticFlowSensor(noise=flow_noise, rng=np.random.default_rng([seed, 3]))
        self._rng = np.random.default_rng([seed, 4])
        self.mag_ned = np.asarray(cfg.mag_field_ned, dtype=float)
        self._mag_enu = ned_to_enu(self.mag_ned)
        self._body_id = int(sim.scene.body_ids[i])
        self._mag_e, self._mag_n, self._mag_u = (float(c) for c in self._mag_enu)
        # GeodeticHome.enu_to_geodetic's constants, for the per-step truth message (home is frozen)
        rm, rn = self.home._radii()
        self._rm, self._lon_scale = rm, rn * math.cos(math.radians(self.home.lat_deg))
        self.max_range_cm = int(round(self.range.noise_model.noise.max_range * 100))
        self.dt = 1.0 / cfg.sensor_rate_hz
        self.gps_due, self.flow_due = _Due(cfg.gps_rate_hz), _Due(cfg.flow_rate_hz)
        self.state_due, self.range_due = _Due(cfg.state_rate_hz), _Due(self.range.rate_hz)
        self.reset()

    def reset(self) -> None:
        for due in (self.gps_due, self.flow_due, self.state_due, self.range_due):
            due.reset()
        self._flow_gyro = [0.0, 0.0, 0.0]  # integrated FRD gyro since the last flow sample, rad
        self._flow_t0 = 0.0
        self._range_m = float("nan")
        # the latest IMU sample, FRD, as Python floats (the per-step messages pack floats, not arrays)
        self._accel = (0.0, 0.0, -9.81)
        self._gyro = (0.0, 0.0, 0.0)

    @property
    def accel_frd(self) -> np.ndarray:
        """The latest accelerometer sample, FRD m/s^2 (a copy)."""
        return np.array(self._accel)

    @property
    def gyro_frd(self) -> np.ndarray:
        """The latest gyro sample, FRD rad/s (a copy)."""
        return np.array(self._gyro)

    # ------------------------------------------------------------------ truth in NED / FRD
    def _truth(self):
        s = self.sim.truth_view()
        i = self.i
        return s.position[i], s.velocity[i], s.quaternion[i], s.body_rates[i]

    def _rotation(self) -> np.ndarray:
        """Body (FLU) -> world (ENU) rotation matrix of the drone, from MuJoCo (no copy)."""
        return self.sim.data.xmat[self._body_id].reshape(3, 3)

    def truth_ned(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position NED m, velocity NED m/s, quaternion FRD -> NED, body rates FRD rad/s), relative to home."""
        p, v, q, w = self._truth()
        return enu_to_ned(p), enu_to_ned(v), quat_ned_frd(q), flu_to_frd(w)

    # ------------------------------------------------------------------ IMU (every step)
    def read_imu(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Noisy (accel, gyro) in FRD after ``dt`` s; also integrated for the flow message."""
        self.sample_imu(dt)
        return self.accel_frd, self.gyro_frd

    def sample_imu(self, dt: float) -> None:
        """``read_imu`` without building the returned arrays (the bridge's per-step path)."""
        gyro, accel = self.imu.read(dt)
        a0, a1, a2 = accel.tolist()
        g0, g1, g2 = gyro.tolist()
        self._accel = (a0, -a1, -a2)
        self._gyro = g = (g0, -g1, -g2)
        fg = self._flow_gyro
        fg[0] += g[0] * dt
        fg[1] += g[1] * dt
        fg[2] += g[2] * dt

    def hil_sensor_fields(self, t_us: int) -> tuple:
        """Arguments of ``hil_sensor_encode`` (read_imu first): accel, gyro, mag, baro, fields_updated, id 0."""
        z = float(self.sim.truth_view().position[self.i, 2])
        # the field in the FLU body: R^T mag_enu, R = body (FLU) -> world (ENU) from MuJoCo, row-major
        r = self.sim.data.xmat[self._body_id].tolist()
        e, n, u = self._mag_e, self._mag_n, self._mag_u
        m = (r[0] * e + r[3] * n + r[6] * u, r[1] * e + r[4] * n + r[7] * u, r[2] * e + r[5] * n + r[8] * u)
        alt = self.home.alt_m + z
        if self.config.baro_noise_m > 0:
            alt += self.config.baro_noise_m * float(self._rng.standard_normal())
        a, g = self._accel, self._gyro
        return (t_us, a[0], a[1], a[2], g[0], g[1], g[2], m[0], -m[1], -m[2],
                pressure_at_altitude(alt), 0.0, alt, temperature_at_altitude(alt), FIELDS_UPDATED_ALL_BUT_AIRSPEED, 0)

    # ------------------------------------------------------------------ GPS, truth
    def hil_gps_fields(self, t_us: int) -> tuple:
        p, v, _, _ = self._truth()
        sh, sv = self.config.gps_noise_m
        noise = self._rng.standard_normal(3) * np.array([sh, sh, sv]) if (sh or sv) else np.zeros(3)
        lat, lon, alt = self.home.enu_to_geodetic(np.asarray(p) + noise)
        vn, ve, vd = (float(x) for x in enu_to_ned(v))
        ground = math.hypot(vn, ve)
        cog = int(round(math.degrees(math.atan2(ve, vn)) * 100)) % 36000 if ground > 0.05 else 65535
        eph, epv = (max(1, min(65534, int(math.ceil(s * 100)))) for s in (max(sh, 0.01), max(sv, 0.01)))
        return (t_us, 3, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), eph, epv,
                int(round(ground * 100)), _cm_s(vn), _cm_s(ve), _cm_s(vd), cog, 10, 0, 0)

    def hil_state_fields(self, t_us: int) -> tuple:
        s, i = self.sim.truth_view(), self.i
        e, n, u = s.position[i].tolist()
        ve, vn, vu = s.velocity[i].tolist()
        w = s.body_rates[i].tolist()
        q_ned = quat_ned_frd(s.quaternion[i].tolist())
        home = self.home  # lat / lon / alt as GeodeticHome.enu_to_geodetic gives them, inlined (per step)
        lat = home.lat_deg + math.degrees(n / self._rm)
        lon = home.lon_deg + math.degrees(e / self._lon_scale)
        alt = home.alt_m + u
        vd = -vu  # ENU -> NED (frames.enu_to_ned, per step)
        speed = min(65535, round(math.sqrt(vn * vn + ve * ve + vd * vd) * 100))
        a = self._accel
        return (t_us, q_ned, w[0], -w[1], -w[2],
                round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                _cm_s(vn), _cm_s(ve), _cm_s(vd), speed, speed,
                _int16(a[0] / G_MG), _int16(a[1] / G_MG), _int16(a[2] / G_MG))

    # ------------------------------------------------------------------ flow and range
    def _height_and_body_velocity(self):
        p, v, _, w = self._truth()
        r = self._rotation()
        return float(p[2]) - self.config.floor_z, r.T @ np.asarray(v), float(r[2, 2]), np.asarray(w)

    def read_range(self) -> float:
        """A new rangefinder reading (m, NaN when invalid), kept for the flow message's distance."""
        sample = self.range.read()
        self._range_m = sample.distance if sample.valid else float("nan")
        return self._range_m

    def distance_sensor_fields(self, t_ms: int) -> tuple:
        d = self._range_m
        valid = math.isfinite(d)
        sigma_cm = self.range.noise_model.noise.sigma(d) * 100 if valid else 0.0
        return (t_ms, 1, self.max_range_cm, int(round(d * 100)) if valid else self.max_range_cm + 1, 0, 0,
                SENSOR_ROTATION_DOWNWARD, min(254, int(round(sigma_cm * sigma_cm))) if valid else 255,
                0.0, 0.0, [0.0, 0.0, 0.0, 0.0], 100 if valid else 1)

    def hil_optical_flow_fields(self, t_us: int) -> tuple:
        """The flow integrated since the last flow message (call when ``flow_due``)."""
        t = t_us * 1e-6
        dt = max(t - self._flow_t0, 1e-4)
        height, v_body, r22, w = self._height_and_body_velocity()
        g = self._gyro
        gyro_flu = np.array([g[0], -g[1], -g[2]])
        s = self.flow.measure(v_body, r22, height, w, gyro_flu, dt, self.config.texture_quality)
        quality = int(round(255 * s.quality)) if s.valid else 0
        ig = self._flow_gyro
        d = self._range_m
        out = (t_us, 0, int(round(dt * 1e6)), float(s.raw[1] * dt), float(s.raw[0] * dt), ig[0], ig[1], ig[2],
               int(round(temperature_at_altitude(self.home.alt_m) * 100)), quality, 0, d if math.isfinite(d) else -1.0)
        self._flow_gyro = [0.0, 0.0, 0.0]
        self._flow_t0 = t
        return out

    # ------------------------------------------------------------------ ArduPilot
    def ardupilot_frame(self, timestamp: float) -> dict:
        """ArduPilot's SITL JSON frame (read_imu and, at its rate, read_range first)."""
        p, v, q, _ = self.truth_ned()
        a, g = self._accel, self._gyro
        d = self._range_m
        return {
            "timestamp": timestamp,
            "imu": {"gyro": [float(g[0]), float(g[1]), float(g[2])],
                    "accel_body": [float(a[0]), float(a[1]), float(a[2])]},
            "position": [float(x) for x in p],
            "velocity": [float(x) for x in v],
            "quaternion": q,
            "rng_1": float(d) if math.isfinite(d) else -1.0,
        }


_S = math.sqrt(0.5)


def quat_ned_frd(q) -> list[float]:
    """FLU -> ENU quaternion (w, x, y, z) as the FRD -> NED one, w >= 0: ``frames.quat_enu_flu_to_ned_frd``
    in closed form (q_ned = q_M q q_F with M the ENU/NED swap, F the FLU/FRD flip), for the per-step path."""
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) else (float(c) for c in q)
    out = [-_S * (w + z), -_S * (x + y), _S * (y - x), _S * (z - w)]
    if out[0] < 0:
        out = [-c for c in out]
    return out


def _cm_s(v: float) -> int:
    return _int16(v * 100.0)


def _int16(x: float) -> int:
    r = round(x)  # a Python float rounds to an int (NaN raises, as int() would)
    return -32767 if r < -32767 else 32767 if r > 32767 else r
