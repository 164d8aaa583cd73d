"""Downward optical-flow sensor (PMW3901 / Crazyflie flow-deck class), two modes, one noise model.

Output convention (the Crazyflie's): flow in rad/s in the body (IMU) frame, FLU axes,

    raw_x = v_bx * R22 / z - omega_y
    raw_y = v_by * R22 / z + omega_x

where v_b is the body-frame velocity, z the height above the floor, R22 the cosine of the
tilt (body z . world z) and omega the body rates. ``flow`` is the *derotated* value
raw - rotation, i.e. ideally v_b[:2] * R22 / z, the quantity the EKF fuses. In pixels per
sample the deck reports raw * dt * Npix / theta_pix with theta_pix = 2 sin(aperture / 2).

- ``AnalyticFlowSensor`` computes the ideal raw flow from true velocity, height and rates.
- ``RenderedFlowSensor`` tracks a grid of points between consecutive downward frames with
  OpenCV's pyramidal Lucas-Kanade, derotates every point with the gyro rates (full
  rotation between frames, not only the small-angle centre term), takes the median and
  converts it to rad/s; quality is the fraction of points tracked.

Both pass through ``FlowDriftModel``: a per-flight scale error, white noise in counts,
quantisation to counts, outliers, dropout over low texture (low quality), and invalid
samples below the minimum height or above the maximum flow rate. Every random draw comes
from the Generator given at construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.typed_config import Checked, bounds


@dataclass(frozen=True)
class FlowDeckSpec(Checked):
    """Figures of the PMW3901 flow deck (DESIGN.md, Crazyflie firmware)."""

    WHAT = "flow deck"

    npix: int = field(default=35, metadata=bounds(1))  # pixels across the aperture
    aperture_deg: float = field(default=42.0, metadata=bounds(0, 180, lo_open=True, hi_open=True))
    rate_hz: float = field(default=100.0, metadata=bounds(0, lo_open=True))
    min_height: float = field(default=0.08, metadata=bounds(0))  # m, below it the lens cannot focus
    max_rate: float = field(default=7.0, metadata=bounds(0, lo_open=True))  # rad/s, above it the sensor loses track
    px_per_count: float = field(default=0.1, metadata=bounds(0, lo_open=True))  # the deck reports counts of 0.1 px

    @property
    def theta_pix(self) -> float:
        return 2.0 * math.sin(math.radians(self.aperture_deg) / 2.0)

    def counts_per_rad(self, dt: float) -> float:
        """Counts in one sample of length dt per rad/s of flow."""
        return dt * self.npix / self.theta_pix / self.px_per_count


@dataclass(frozen=True)
class FlowNoise(Checked):
    """The drift and noise model shared by both modes (all magnitudes per sample)."""

    WHAT = "flow noise"

    scale_sigma: float = field(default=0.03, metadata=bounds(0))  # std of the per-flight scale error (a few %)
    scale_error: float | None = None  # fixed per-flight scale error; drawn when None
    noise_counts: float = field(default=2.0, metadata=bounds(0))  # white noise std, counts (0.2 px)
    quantise: bool = True  # round to whole counts
    outlier_prob: float = field(default=0.005, metadata=bounds(0, 1))  # chance a sample is an outlier
    # outlier offset magnitude range, counts
    outlier_counts: tuple[float, float] = field(default=(10.0, 25.0), metadata=bounds(0))
    # below it the sample is dropped (low texture / low light)
    min_quality: float = field(default=0.35, metadata=bounds(0, 1))
    # above it no texture dropout; linear dropout chance between
    good_quality: float = field(default=0.7, metadata=bounds(0, 1))

    @classmethod
    def off(cls) -> "FlowNoise":
        """No noise, no scale error, no quantisation, no outliers, no texture dropout."""
        return cls(scale_sigma=0.0, scale_error=0.0, noise_counts=0.0, quantise=False,
                   outlier_prob=0.0, min_quality=0.0, good_quality=0.0)

    @classmethod
    def white_only(cls, noise_counts: float = 2.0) -> "FlowNoise":
        """Gaussian white noise only: what a consistent EKF can model exactly."""
        return replace(cls.off(), noise_counts=noise_counts)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.good_quality < self.min_quality:
            raise ConfigError(f"flow noise good_quality={self.good_quality} must be >= min_quality={self.min_quality}.")


@dataclass
class FlowSample:
    """One flow-deck reading. ``flow`` is derotated (rad/s, body x/y); ``raw`` is not."""

    raw: np.ndarray
    flow: np.ndarray
    valid: bool
    quality: float
    dt: float
    reason: str = ""  # why it is invalid, empty when valid
    outlier: bool = False  # ground truth for tests: this sample was made an outlier
    counts: np.ndarray = field(default_factory=lambda: np.zeros(2))


class FlowDriftModel:
    """Scale error, noise, quantisation, outliers, dropout and validity: one per flight."""

    def __init__(self, spec: FlowDeckSpec | None = None, noise: FlowNoise | None = None,
                 rng: np.random.Generator | int | None = 0):
        self.spec = spec or FlowDeckSpec()
        self.noise = noise or FlowNoise()
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        if self.noise.scale_error is not None:
            self.scale_error = float(self.noise.scale_error)
        else:
            self.scale_error = float(self.rng.normal(0.0, self.noise.scale_sigma))
        self.n_outliers = 0  # outliers injected into otherwise valid samples
        self._k = 1024  # draws come in blocks of 1024 samples: one Generator call per block

    def _draws(self) -> np.ndarray:
        """(noise x, noise y, outlier?, outlier size, outlier angle, dropout?) for one sample."""
        if self._k >= 1024:
            blk = np.empty((1024, 6))
            blk[:, :2] = self.rng.standard_normal((1024, 2))
            blk[:, 2:] = self.rng.random((1024, 4))
            self._blk, self._k = blk, 0
        row = self._blk[self._k]
        self._k += 1
        return row

    def flow_sigma(self, dt: float) -> float:
        """Std of the derotated flow from white noise and quantisation, rad/s (for the EKF)."""
        cpr = self.spec.counts_per_rad(dt)
        var = self.noise.noise_counts ** 2 + (1.0 / 12.0 if self.noise.quantise else 0.0)
        return math.sqrt(var) / cpr

    def apply(self, raw_ideal: np.ndarray, rotation: np.ndarray, dt: float, distance: float,
              quality: float = 1.0) -> FlowSample:
        """Turn the ideal raw flow into a reading; ``rotation`` is the gyro-predicted part of raw."""
        spec, nz = self.spec, self.noise
        cpr = spec.counts_per_rad(dt)
        u = self._draws()
        counts = np.asarray(raw_ideal, float) * ((1.0 + self.scale_error) * cpr)
        if nz.noise_counts > 0:
            counts = counts + nz.noise_counts * u[:2]
        outlier = bool(u[2] < nz.outlier_prob)
        if outlier:
            lo, hi = nz.outlier_counts
            mag = lo + (hi - lo) * u[3]
            ang = 2.0 * math.pi * u[4]
            counts = counts + mag * np.array([math.cos(ang), math.sin(ang)])
        if nz.quantise:
            counts = np.round(counts)
        raw = counts / cpr
        flow = raw - np.asarray(rotation, float)
        reason = ""
        if not np.isfinite(distance) or distance < spec.min_height:
            reason = "below minimum height"
        elif max(abs(raw[0]), abs(raw[1])) > spec.max_rate:
            reason = "flow above maximum rate"
        elif quality < nz.min_quality:
            reason = "low texture"
        elif quality < nz.good_quality:
            p_drop = (nz.good_quality - quality) / max(nz.good_quality - nz.min_quality, 1e-9)
            if u[5] < p_drop:
                reason = "low texture dropout"
        valid = reason == ""
        if valid and outlier:
            self.n_outliers += 1
        return FlowSample(raw=raw, flow=flow, valid=valid, quality=float(quality), dt=dt,
                          reason=reason, outlier=outlier and valid, counts=counts)


def rotation_flow(gyro: np.ndarray) -> np.ndarray:
    """The rotational part of raw flow for body rates (p, q, r): (-q, +p)."""
    return np.array([-gyro[1], gyro[0]], float)


class AnalyticFlowSensor:
    """Flow from true velocity, height and rates: the deck's own measurement model."""

    def __init__(self, spec: FlowDeckSpec | None = None, noise: FlowNoise | None = None,
                 rng: np.random.Generator | int | None = 0):
        self.model = FlowDriftModel(spec, noise, rng)
        self.spec = self.model.spec

    @staticmethod
    def ideal_raw(v_body: np.ndarray, r22: float, height: float, omega: np.ndarray) -> np.ndarray:
        z = max(height, 1e-6)
        return np.asarray(v_body[:2], float) * r22 / z + rotation_flow(omega)

    def measure(self, v_body: np.ndarray, r22: float, height: float, omega_true: np.ndarray,
                gyro_meas: np.ndarray, dt: float, texture_quality: float = 1.0) -> FlowSample:
        """``height`` is above the floor; derotation uses the measured gyro, as on the drone."""
        raw = self.ideal_raw(v_body, r22, height, omega_true)
        distance = height / max(r22, 1e-6)
        return self.model.apply(raw, rotation_flow(gyro_meas), dt, distance, texture_quality)


def _rodrigues(rotvec: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return np.eye(3)
    k = rotvec / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * kx @ kx


class RenderedFlowSensor:
    """Lucas-Kanade flow between consecutive downward frames, derotated with the gyro.

    Camera convention (MuJoCo): the camera looks along its -z axis, x to the image right,
    y to the image top; frames are upright (row 0 at the top). ``cam_to_body`` rotates
    camera-frame vectors into the body (IMU) frame.
    """

    def __init__(self, cam_to_body: np.ndarray, fovy_deg: float = 42.0, size: int = 64,
                 grid: int = 8, spec: FlowDeckSpec | None = None, noise: FlowNoise | None = None,
                 rng: np.random.Generator | int | None = 0, fb_threshold_px: float = 0.5,
                 blur_sigma: float = 1.0):
        if size < 16 or grid < 2:
            raise ConfigError("rendered flow needs frames of >= 16 px and a grid of >= 2 points a side, "
                              f"got size={size}, grid={grid}.")
        self.model = FlowDriftModel(spec, noise, rng)
        self.spec = self.model.spec
        self.cam_to_body = np.asarray(cam_to_body, float)
        self.size = size
        self.focal = (size / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)  # px
        self.centre = (size - 1) / 2.0
        margin = max(8, size // 8)  # keep the LK window inside the frame
        ticks = np.linspace(margin, size - 1 - margin, grid)
        uu, vv = np.meshgrid(ticks, ticks)
        self.points = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float32)
        # Rays of the grid points in the camera frame (z = -1 plane).
        self._rays = np.stack([(self.points[:, 0] - self.centre) / self.focal,
                               -(self.points[:, 1] - self.centre) / self.focal,
                               -np.ones(len(self.points))], 1)
        self.fb_threshold = fb_threshold_px
        self.blur_sigma = blur_sigma
        self.lk = dict(winSize=(11, 11), maxLevel=2, minEigThreshold=1e-3,
                       criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        self._prev = None

    def _project(self, rays: np.ndarray) -> np.ndarray:
        z = -rays[:, 2]
        return np.stack([self.centre + self.focal * rays[:, 0] / z,
                         self.centre - self.focal * rays[:, 1] / z], 1)

    def track(self, prev: np.ndarray, cur: np.ndarray, gyro_body: np.ndarray, dt: float):
        """Median raw and derotated pixel displacement (du right, dv down) and quality."""
        pts = self.points.reshape(-1, 1, 2)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pts, None, **self.lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, nxt, None, **self.lk)
        fb_err = np.linalg.norm((back - pts).reshape(-1, 2), axis=1)
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb_err < self.fb_threshold)
        quality = float(ok.mean())
        if ok.sum() < 3:
            return None, None, quality
        disp = (nxt.reshape(-1, 2) - self.points)[ok]
        # Pure rotation between frames: a world-fixed ray d becomes R_delta^T d in the new
        # camera frame. Subtract that displacement point by point (full derotation).
        omega_cam = self.cam_to_body.T @ np.asarray(gyro_body, float)
        r_delta = _rodrigues(omega_cam * dt)
        rot_pts = self._project(self._rays[ok] @ r_delta)  # rows: (R^T d)^T = d^T R
        rot_disp = rot_pts - self.points[ok]
        raw_med = np.median(disp, axis=0)
        derot_med = np.median(disp - rot_disp, axis=0)
        return raw_med, derot_med, quality

    def _disp_to_flow(self, disp: np.ndarray, dt: float) -> np.ndarray:
        """Image displacement at the centre -> flow in rad/s, body x/y (deck convention)."""
        ang_cam = np.array([disp[0] / self.focal, -disp[1] / self.focal, 0.0])
        return -(self.cam_to_body @ ang_cam)[:2] / dt

    def measure(self, frame: np.ndarray, gyro_meas: np.ndarray, dt: float, distance: float) -> FlowSample:
        """``frame``: uint8 grey or RGB image; ``distance``: along the optical axis (validity)."""
        if frame.ndim == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
        if self.blur_sigma > 0:
            # a light blur removes aliased texel detail that biases sub-pixel LK
            frame = cv2.GaussianBlur(frame, (0, 0), self.blur_sigma)
        prev, self._prev = self._prev, frame
        if prev is None:
            return FlowSample(raw=np.zeros(2), flow=np.zeros(2), valid=False, quality=0.0, dt=dt,
                              reason="first frame")
        raw_disp, derot_disp, quality = self.track(prev, frame, gyro_meas, dt)
        if raw_disp is None:
            return FlowSample(raw=np.zeros(2), flow=np.zeros(2), valid=False, quality=quality, dt=dt,
                              reason="low texture")
        raw = self._disp_to_flow(raw_disp, dt)
        rotation = raw - self._disp_to_flow(derot_disp, dt)
        return self.model.apply(raw, rotation, dt, distance, quality)
