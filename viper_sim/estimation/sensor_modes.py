"""The allowed values of the sensing settings, defined once.

``Literal`` types, so a config field annotated with one is checked by ``typed_config`` (a mission's
``sensors`` block, ``SensorSuite``), and the tuples beside them are what the command line offers
as choices. This module imports nothing, so the CLI and the MAVLink layer read it for free.
"""

from __future__ import annotations

from typing import Literal, get_args

# the sensors' noise: the drift model, Gaussian white noise only (what a consistent filter models), none
NoisePreset = Literal["full", "white", "off"]
# flow: the analytic sensor model, or a rendered camera and OpenCV optical flow
FlowMode = Literal["analytic", "rendered"]
# the estimator's attitude: the simulator's, integrated gyro, gyro + accelerometer (attitude_filter.py)
AttitudeMode = Literal["true", "gyro", "complementary"]
# a flown agent's position sigma (odometry.DroneOdometry.horizontal_sigma): the EKF's covariance alone, with the
# flow's scale error x the displacement, or with the scale and the heading error (unobservable z gyro bias)
SigmaMode = Literal["ekf", "ekf+scale", "ekf+drift"]
# an absolute position fix fused beside the flow: none, or UWB two-way ranging to fixed anchors (sim/uwb.py)
PositionFix = Literal["none", "uwb"]

NOISE_PRESETS: tuple[str, ...] = get_args(NoisePreset)
FLOW_MODES: tuple[str, ...] = get_args(FlowMode)
ATTITUDE_MODES: tuple[str, ...] = get_args(AttitudeMode)
SIGMA_MODES: tuple[str, ...] = get_args(SigmaMode)
