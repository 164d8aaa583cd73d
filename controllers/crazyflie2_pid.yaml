# Crazyflie 2.1, cascaded PID with the firmware's structure and gains.
# Gains as printed in crazyflie-firmware (position_controller_pid.c and
# attitude_pid_controller.c platform defaults, quoted in DESIGN.md); the `units`
# block says how the firmware's output units map onto SI in viper_sim.control.pid.
airframe: crazyflie2
controller: pid
source: crazyflie-firmware PID defaults (DESIGN.md reference facts); units block converts to SI
rates_hz:
  position: 100        # position and velocity loops
  attitude: 500        # attitude and rate loops
position:              # m -> m/s
  kp: [2.0, 2.0, 2.0]
  ki: [0.0, 0.0, 0.5]
  i_limit: [5000, 5000, 5000]   # firmware DEFAULT_PID_INTEGRATION_LIMIT
  vel_max: [1.0, 1.0, 1.0]      # firmware xVelMax, yVelMax, zVelMax
velocity:              # m/s -> tilt (deg, xy) and thrust units (z)
  kp: [25.0, 25.0, 25.0]
  ki: [1.0, 1.0, 15.0]
  i_limit: [5000, 5000, 5000]
  tilt_limit_deg: 20.0          # firmware rpLimit
attitude:              # deg -> deg/s (quaternion error, see pid.py)
  # firmware: 6, 6, 6. Roll/pitch raised to 10: with 6 a 0.5 m x step overshoots 11.7 % and
  # settles (5 %) in 1.99 s in this model; 10 gives 4.4 % and 0.89 s. Measured with
  # viper-sim tune sweep --grid "attitude.kp.xy=6,8,10" --out DIR
  kp: [10.0, 10.0, 6.0]
  ki: [3.0, 3.0, 1.0]
  kd: [0.0, 0.0, 0.35]
  i_limit: [20.0, 20.0, 360.0]
rate:                  # deg/s -> motor-mix PWM units
  kp: [250.0, 250.0, 120.0]
  ki: [500.0, 500.0, 16.7]
  kd: [2.5, 2.5, 0.0]
  i_limit: [33.3, 33.3, 166.7]
units:
  tilt_unit: deg                # firmware: velocity PID output is roll/pitch in degrees
  angle_unit: deg               # firmware: attitude/rate PIDs run in degrees
  # firmware: thrust = thrustBase + out * 1000 PWM; 1 PWM = 0.15 N / 65535 per motor (linearised),
  # all four motors -> 4 * 1000 * 0.15 / 65535 N per unit
  thrust_per_unit: 0.0091554
  # firmware mix: m_i = thrust -+ roll/2 +- pitch/2 +- yaw (PWM); 1 PWM = 2.2888e-6 N;
  # roll/pitch: 4 motors * 1/2 * 0.0325 m arm projection * 2.2888e-6 = 1.4877e-7 N m per unit;
  # yaw: 4 * 0.00699 m * 2.2888e-6 = 6.400e-8 N m per unit
  torque_per_unit: [1.4877e-7, 1.4877e-7, 6.400e-8]
