"""Frame conversions for the MAVLink layer: the only place in the project where NED exists.

The project's world frame is ENU (x east, y north, z up) with FLU bodies (x forward,
y left, z up); MAVLink and both autopilots use NED with FRD bodies. Everything that
crosses into or out of ``viper_sim/mavlink/`` goes through these functions:

- positions and velocities: ENU (x, y, z) <-> NED (y, x, -z);
- body vectors (accelerations, rates, flow): FLU (x, y, z) <-> FRD (x, -y, -z);
- attitude quaternions (w, x, y, z), body -> world: ENU/FLU <-> NED/FRD;
- geodetic: a local tangent plane (flat earth, WGS-84 radii at the home latitude)
  around a configurable home; accurate to millimetres over an indoor arena and to
  about 0.1 % over a kilometre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRAVITY = 9.80665
_A = 6378137.0  # WGS-84 semi-major axis, m
_E2 = 6.69437999014e-3  # WGS-84 first eccentricity squared

# q_enu = Q_NED_TO_ENU * q_ned * Q_FRD_TO_FLU (quaternion products), with the constant rotations below.
_R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # same matrix both ways
_R_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(v) -> np.ndarray:
    """(..., 3) ENU -> NED; the same swap serves positions and velocities."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


ned_to_enu = enu_to_ned  # the swap is its own inverse


def flu_to_frd(v) -> np.ndarray:
    """(..., 3) body vector FLU -> FRD (accelerations, angular rates, magnetic field)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


frd_to_flu = flu_to_frd


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0."""
    t = np.trace(r)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s])
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s])
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _matrix_from_quat(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_enu_flu_to_ned_frd(q) -> np.ndarray:
    """Attitude (w, x, y, z), FLU body -> ENU world, as the FRD body -> NED world quaternion."""
    return _quat_from_matrix(_R_ENU_NED @ _matrix_from_quat(q) @ _R_FLU_FRD)


def quat_ned_frd_to_enu_flu(q) -> np.ndarray:
    """Attitude (w, x, y, z), FRD body -> NED world, as the FLU body -> ENU world quaternion."""
    return _quat_from_matrix(_R_ENU_NED @ _matrix_from_quat(q) @ _R_FLU_FRD)


def euler_ned_frd(q_ned) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of an FRD -> NED quaternion, as MAVLink's ATTITUDE message carries them."""
    w, x, y, z = q_ned
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def euler_ned_frd_of_enu_flu(q_enu) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in NED/FRD of an FLU -> ENU quaternion (w, x, y, z), in scalar math (telemetry's
    hot path): the same as ``euler_ned_frd(quat_enu_flu_to_ned_frd(q))``, i.e. roll, -pitch, pi/2 - yaw."""
    w, x, y, z = (float(c) for c in q_enu)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, -pitch, _wrap(math.pi / 2 - yaw)


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading from east counter-clockwise (ENU) -> heading from north clockwise (NED), wrapped to (-pi, pi]."""
    return _wrap(math.pi / 2 - yaw_enu)


yaw_ned_to_enu = yaw_enu_to_ned  # pi/2 - yaw is its own inverse


def _wrap(a: float) -> float:
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


@dataclass(frozen=True)
class GeodeticHome:
    """The geodetic point that the local ENU origin is tied to (degrees, metres above mean sea level)."""

    lat_deg: float = 47.397742  # PX4 SITL's default home (Zurich)
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        from viper_sim.errors import ConfigError

        for name, lo, hi in (("lat_deg", -89.0, 89.0), ("lon_deg", -180.0, 180.0), ("alt_m", -500.0, 9000.0)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ConfigError(f"home.{name} must be a number in [{lo:g}, {hi:g}], got {v!r}.")

    def _radii(self) -> tuple[float, float]:
        """Meridian and prime-vertical radii of curvature at the home latitude."""
        s = math.sin(math.radians(self.lat_deg))
        d = 1.0 - _E2 * s * s
        return _A * (1 - _E2) / d ** 1.5, _A / math.sqrt(d)

    def enu_to_geodetic(self, p_enu) -> tuple[float, float, float]:
        """Local ENU (m) -> (lat deg, lon deg, alt m AMSL)."""
        rm, rn = self._radii()
        e, n, u = (float(x) for x in p_enu)
        lat = self.lat_deg + math.degrees(n / rm)
        lon = self.lon_deg + math.degrees(e / (rn * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_m + u

    def geodetic_to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """(lat deg, lon deg, alt m AMSL) -> local ENU (m)."""
        rm, rn = self._radii()
        n = math.radians(lat_deg - self.lat_deg) * rm
        e = math.radians(lon_deg - self.lon_deg) * rn * math.cos(math.radians(self.lat_deg))
        return np.array([e, n, alt_m - self.alt_m])


def pressure_at_altitude(alt_m: float) -> float:
    """Static pressure (hPa) of the ISA troposphere at ``alt_m`` above mean sea level."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


def temperature_at_altitude(alt_m: float) -> float:
    """ISA temperature (deg C) at ``alt_m`` above mean sea level."""
    return 15.0 - 0.0065 * alt_m


__all__ = [
    "GRAVITY", "GeodeticHome", "enu_to_ned", "ned_to_enu", "flu_to_frd", "frd_to_flu",
    "quat_enu_flu_to_ned_frd", "quat_ned_frd_to_enu_flu", "euler_ned_frd",
    "euler_ned_frd_of_enu_flu", "yaw_enu_to_ned", "yaw_ned_to_enu",
    "pressure_at_altitude", "temperature_at_altitude",
]
