# The demo mission's campaign (`viper-sim campaign missions/campaign_demo.yaml --out out/campaign_demo`):
# the sim-to-real gap of missions/demo.yaml, ideal -> MuJoCo on the truth -> MuJoCo on each drone's
# flow/IMU/range EKF (the full drift model, attitude from the complementary filter: the default), and on the flow
# fidelity nominal against conservative clearing (each footprint shrunk by 3 sigma of its own EKF).
# 12 seeds x 4 combinations = 48 runs. Run whole on 2026-12-18 10:01-10:51 UTC with --workers 1 on the
# shared, loaded 2-core machine: 17 / 26 / 58 / 95 s of wall a run (ideal / mujoco / mujoco+flow /
# conservative), about 39 minutes of runs on one worker. The README's demo table is this file run to 30
# seeds (--seeds 0:30, 120 runs: 12 / 18 / 39 / 64 s a run on the loaded machine that afternoon, about 67
# minutes on one worker); results/campaign_demo/. The file asks for 2 workers. A killed campaign resumes when
# the same command runs again.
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
    sensors.position_fix: none   # flow alone: the demo's own UWB fix is missions/campaign_demo_uwb.yaml
