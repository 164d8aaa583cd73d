# PX4 SITL flies the MuJoCo x500 through the HIL bridge; the planner's viewpoints reach PX4 through the
# MAVLink hand-off (offboard), as they would reach a real vehicle. Three terminals, on a machine with PX4:
#   1. viper-sim hil --autopilot px4 --airframe x500 --seed 2 --tiles 8 --arena-scale 0.25 \
#        --wall-height 0.3 --starts "21.8,13.8"                 # the same map, scale and start as below
#   2. cd PX4-Autopilot && make px4_sitl none_iris               # connects to the bridge on TCP 4560
#   3. viper-sim run missions/hil_px4_sim.yaml                   # the hand-off on PX4's offboard port 14540
# The start (21.8, 13.8) is a viewpoint node of this map, so PX4's local origin (where its EKF starts)
# is the mission's start exactly. Walls are 0.3 m mock-ups under a 1 m flight (an x500 spans 3 m of map
# at this scale). See viper_sim/mavlink/HIL.md.
name: hil_px4_sim
seed: 0
map: {seed: 2, tiles: 8, sensor_range_m: 8.0}
team: {size: 1, airframe: x500, starts: [[21.8, 13.8]]}
planner: greedy
flight:
  fidelity: mavlink
  arena_scale: 0.25            # a 40 m map in a 10 m arena
  altitude_m: 1.0
  wall_height_m: 0.3
  acceptance_radius_m: 0.15
  step_timeout_s: 60
vehicles:
  kind: real                   # PX4 SITL is a real MAVLink vehicle to the hand-off
  endpoints: ["udpin:127.0.0.1:14540"]
  mode: offboard
  safety_margin_m: 0.0
  alt_min_m: 0.5
  alt_max_m: 2.0
limits: {max_steps: 40}
outputs: {dir: out/hil_px4_sim}
