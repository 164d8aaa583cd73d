# A known map: the team starts with the full map (the belief is the ground truth), the greedy planner,
# four Crazyflies flying the plan in MuJoCo on their true state.
name: known_map
seed: 1
map: {seed: 7, tiles: 20, known: true}
team: {size: 4, airframe: crazyflie2}
planner: greedy
flight:
  fidelity: mujoco
  arena_scale: 0.1
  altitude_m: 0.3
  altitude_step_m: 0.15
  wall_height_m: 0.1
  speed_mps: 1.0
  accel_mps2: 2.0
  acceptance_radius_m: 0.03
limits: {max_steps: 128}
outputs: {dir: out/known_map}
