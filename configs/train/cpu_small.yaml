# The shipped policy's recipe, sized for 2 shared CPU cores and about an hour of training.
#
# Why (see policies/README card): the paper's network and SAC recipe (1.45 M parameters,
# 40 GPU hours) is out of reach here, so the policy is first distilled by DAgger from a
# privileged lookahead expert (it simulates the clearing rule on the TRUE map; it solved
# 12/12 training-map episodes at n = 3, 4 in a quick check), then fine-tuned by discrete
# SAC with the privileged critic, keeping a behaviour-cloning term so it does not forget.
# A curriculum starts on small generated maps (short, cheap expert episodes) and moves
# to the shared ViPER training maps 1..3880 (3881..3900 are validation; 3901..4000 are
# the held-out test set and are never used).
name: cpu_small
seed: 0
run_dir: runs/cpu_small
torch_threads: 1
train_attention: auto      # dense masked attention for updates on graphs <= 512 nodes: same outputs, ~2x faster backward on CPU
network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: gather}
critic_network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: gather}
world:
  evader_speed: null        # unbounded evader, as in the evaluation
  max_steps: 128
  max_length: 1000.0
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
  - {until_episode: 30, maps: generated, tiles: [12, 14, 16], n_agents: [3, 4]}
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 4]}
imitation:
  expert: "lookahead:0.3"   # privileged one-step lookahead (viper_sim/learning/expert.py)
  episodes: 160
  beta_start: 1.0           # DAgger: share of steps the expert drives, falling linearly
  beta_end: 0.2
  dataset_size: 30000
  batch_size: 48
  updates_per_round: 20
  lr: 0.0003                # was 0.001 for the first 62 episodes (resumed with this; see the card)
sac:
  episodes: 1000            # after imitation; time usually runs out first (see the card)
  gamma: 0.99
  tau: 0.005
  lr_actor: 0.00002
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
  num_workers: 2            # Ray workers on a local cluster; --ray-address joins another
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 10
  maps: ["viper:3881", "viper:3887", "viper:3893"]
  n_agents: [3, 4]
checkpoint:
  every_seconds: 240
  every_rounds: 0
logging:
  tensorboard: true
