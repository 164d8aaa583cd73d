name: cpu_small
seed: 0
run_dir: runs/cpu_small
torch_threads: 1
train_attention: auto
network:
  embed_dim: 64
  n_layers: 3
  n_heads: 4
  ff_dim: 256
  attention: gather
critic_network:
  embed_dim: 64
  n_layers: 3
  n_heads: 4
  ff_dim: 256
  attention: gather
world:
  evader_speed: null
  max_steps: 128
  max_length: 1000.0
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
- until_episode: 30
  maps: generated
  tiles:
  - 12
  - 14
  - 16
  n_agents:
  - 3
  - 4
- until_episode: 1000000
  maps: viper
  ids:
  - 1
  - 3880
  n_agents:
  - 3
  - 4
imitation:
  expert: lookahead:0.3
  episodes: 160
  beta_start: 1.0
  beta_end: 0.2
  dataset_size: 30000
  batch_size: 48
  updates_per_round: 20
  lr: 0.0003
sac:
  episodes: 1000
  gamma: 0.99
  tau: 0.005
  lr_actor: 2.0e-05
  lr_critic: 0.0002
  lr_alpha: 0.0001
  init_alpha: 0.01
  target_entropy_scale: 0.01
  bc_weight: 1.0
  grad_clip: 10.0
  batch_size: 64
  replay_size: 10000
  learning_starts: 2000
  updates_per_round: 8
rollout:
  num_workers: 2
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 10
  maps:
  - viper:3881
  - viper:3887
  - viper:3893
  n_agents:
  - 3
  - 4
checkpoint:
  every_seconds: 240
  every_rounds: 0
logging:
  tensorboard: true
