# The demo mission flown on the drones' flow/IMU/range EKF with a UWB position fix (the Crazyflie Loco deck's
# two-way ranging to 8 anchors at the corners of the arena: sensors.position_fix uwb, sim/uwb.py), nominal
# against conservative clearing (each footprint shrunk by 3 sigma of the drone's own EKF). The question it
# answers: does a fix of the Loco deck's accuracy (about 10 cm) make clearing trustworthy at the demo's scale
# (1 arena cm = 10 map cm)? Results: results/campaign_demo_uwb/ (README there: when, how long, what it found).
campaign:
  mission: demo.yaml
  seeds: "0:12"
  workers: 1
  combinations:
    - {flight.fidelity: mujoco+flow, sensors.position_fix: uwb, sensing.clearing: nominal}
    - {flight.fidelity: mujoco+flow, sensors.position_fix: uwb, sensing.clearing: conservative}
  set:
    sensing.k_sigma: 3.0
