name: belief_dagger
seed: 11
run_dir: runs/belief_dagger
torch_threads: 1
train_attention: auto
network:
  embed_dim: 64
  n_layers: 3
  n_heads: 4
  ff_dim: 256
  n_features: 8
  attention: auto
  agent_features: encoder
critic_network:
  embed_dim: 64
  n_layers: 3
  n_heads: 4
  ff_dim: 256
  n_features: 8
  attention: gather
  agent_features: encoder
world:
  n_agents: 4
  sensor_range: 20.0
  utility_range: 16.0
  node_spacing: 4.0
  evader_speed: null
  known_map: false
  max_steps: 128
  max_length: 1000.0
  reward_per_cell: 0.001
  reward_per_metre: 0.03333333333333333
  reward_success: 30.0
  position_scale: 40.0
  utility_scale: 30.0
  failures: []
  sense_spacing: 2.0
  frontier_block: 3
  footprint_cache: 4096
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
- until_episode: 1000000
  maps: viper
  tiles:
  - 20
  ids:
  - 1
  - 3880
  n_agents:
  - 3
  - 5
imitation:
  expert: search-fast
  episodes: 240
  beta_start: 1.0
  beta_end: 0.2
  dataset_size: 60000
  batch_size: 48
  updates_per_round: 60
  lr: 0.0003
  warm_start_from: null
  warm_start_updates: 0
  init_policy: configs/train/../../policies/cpu_small
  soft_target_temperature: 0.0
sac:
  gamma: 1.0
  tau: 0.005
  lr_actor: 2.0e-05
  lr_critic: 2.0e-05
  lr_alpha: 2.0e-05
  init_alpha: 0.1
  target_entropy_scale: 0.01
  bc_weight: 0.0
  actor_starts: 0
  grad_clip: 10.0
  episodes: 0
  batch_size: 64
  replay_size: 10000
  learning_starts: 5000
  updates_per_round: 8
rollout:
  num_workers: 1
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 20
  maps:
  - viper:3881
  - viper:3885
  - viper:3889
  - viper:3893
  - viper:3897
  n_agents:
  - 3
  runs_per_map: 1
checkpoint:
  every_seconds: 240.0
  every_rounds: 0
logging:
  tensorboard: false
