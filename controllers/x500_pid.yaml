# PX4-class x500 (1.3 kg), the same cascaded PID structure in SI units.
# Position/velocity gains from PX4 multicopter defaults (v1.12+ parameter reference: MPC_XY_P 0.95, MPC_Z_P 1.0,
# MPC_XY_VEL_P_ACC 1.8, MPC_XY_VEL_I_ACC 0.4, MPC_Z_VEL_P_ACC 4.0, MPC_Z_VEL_I_ACC 2.0,
# MC_ROLL_P / MC_PITCH_P 6.5, MC_YAW_P 2.8); the xy velocity output is tilt in rad,
# so PX4's acceleration gains are divided by g. Rate gains are per rad/s in angular
# acceleration (torque_per_unit = inertia), chosen for this model, not PX4's
# normalised-torque values.
airframe: x500
controller: pid
source: PX4 MPC_*/MC_* defaults for the outer and attitude loops; rate loop chosen for this model
rates_hz:
  position: 100
  attitude: 500
position:
  kp: [0.95, 0.95, 1.0]
  ki: [0.0, 0.0, 0.0]
  i_limit: [1.0, 1.0, 1.0]
  vel_max: [2.0, 2.0, 1.0]
velocity:
  kp: [0.1835, 0.1835, 4.0]     # xy: 1.8 / 9.81 rad per m/s; z: m/s^2 per m/s
  ki: [0.0408, 0.0408, 2.0]
  i_limit: [5.0, 5.0, 5.0]
  tilt_limit_deg: 35.0
attitude:
  kp: [6.5, 6.5, 2.8]
  ki: [0.0, 0.0, 0.0]
  kd: [0.0, 0.0, 0.0]
  i_limit: [0.3, 0.3, 0.3]
rate:
  kp: [30.0, 30.0, 12.0]
  ki: [20.0, 20.0, 6.0]
  kd: [0.4, 0.4, 0.0]
  i_limit: [0.3, 0.3, 0.3]
units:
  tilt_unit: rad
  angle_unit: rad
  thrust_per_unit: 1.3                          # z output is m/s^2: times the mass
  torque_per_unit: [0.01408, 0.01408, 0.026]    # rate output is rad/s^2: times the inertia
