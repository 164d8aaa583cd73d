# The demo mission's campaign (`viper-sim campaign missions/campaign_demo.yaml --out out/campaign_demo`):
# the sim-to-real gap of missions/demo.yaml, ideal -> MuJoCo on the truth -> MuJoCo on each drone's
# flow/IMU/range EKF (the full drift model, attitude from the complementary filter: the default), and on the flow
# fidelity nominal against conservative clearing (each footprint shrunk by 3 sigma of its own EKF).
# 12 seeds x 4 combinations = 48 runs on 2 workers: about 29 minutes at the 100.1 runs/h that
# `python benchmarks/campaign_speed.py --repeats 1` measured for this mission (ideal and mujoco+flow runs,
# 2 workers, 03:51 on 2026-12-18 with the 2 cores shared: load average 5-6, our runs got 100 s of CPU in
# 144 s); on an idle machine about a third of that. Not run as a whole. A killed campaign resumes when the
# same command runs again; --seeds 0:30 extends it to 30 seeds.
campaign:
  mission: demo.yaml
  seeds: "0:12"
  workers: 2
  combinations:
    - {flight.fidelity: ideal, sensing.clearing: nominal}
    - {flight.fidelity: mujoco, sensing.clearing: nominal}
    - {flight.fidelity: mujoco+flow, sensing.clearing: nominal}
    - {flight.fidelity: mujoco+flow, sensing.clearing: conservative}
  set:
    sensing.k_sigma: 3.0
