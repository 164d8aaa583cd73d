# The demo (`viper-sim demo`): from a generated dungeon through the recommended planner's decisions
# to three Crazyflies flying the plan in MuJoCo on their own optical-flow odometry, and a report.
name: demo
description: >
  Generated 100 m x 100 m dungeon (ViPER family, one loop), unknown map, arbitrarily fast evader,
  3 Crazyflies in a 10 m x 10 m arena (4 m of map = 0.4 m of arena) flying on their own
  flow/IMU/range EKF estimates (the full drift model) with the Loco deck's UWB position fix, and
  conservative clearing (a cell counts as cleared only where the 3-sigma bound of each drone's own
  estimate vouches for it); a worst-case and two random-walk simulated evaders. On flow alone the
  drift defeats clearing at this scale (README, "demo": 3.3 % truly cleared over 30 seeds):
  --set sensors.position_fix=none to see it. The paper's 4 m x 4 m hardware arena is
  missions/hardware_arena.yaml.
seed: 0
map:
  seed: 9
  tiles: 20
  known: false
team:
  size: 3
  airframe: crazyflie2
planner: recommended           # the recommended planner (viper_sim/planners/registry.py); policy:recommended is the network
evader:
  speed_m_per_step: null        # unbounded
  simulated:
    - {kind: worst_case, count: 1}
    - {kind: random_walk, count: 2, speed_m_per_step: 8.0}
flight:
  fidelity: mujoco+flow
  arena_scale: 0.1              # 100 m map -> 10 m arena
  altitude_m: 0.3
  altitude_step_m: 0.15         # drones at 0.3, 0.45, 0.6 m: they may cross without touching
  wall_height_m: 0.1            # mock-up walls the drones fly over (they still block sight in the 2D world)
  speed_mps: 1.0
  accel_mps2: 2.0
  acceptance_radius_m: 0.03
  controller: pid
sensors:
  noise: full
  drift: true
  flow: analytic
  position_fix: uwb             # two-way ranging to the 8 corners of the arena's box (sim/uwb.py)
sensing:
  clearing: conservative        # footprints shrunk by k_sigma x each drone's EKF sigma
  k_sigma: 3.0
limits:
  max_steps: 128
outputs:
  dir: out/demo
  video_frames: 40
