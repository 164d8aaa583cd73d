# A team-shared encoder (network.agent_features: decoder), warm-started on the expert labels
# of the cpu_small run, then DAgger on ViPER training maps. Sized for 2 shared CPU cores.
#
# Why (see policies/cpu_team/README.md): with the paper's layout every agent embeds its own
# relative coordinates, so a team of 4 runs the encoder 4 times per decision (22 ms here,
# over the 10 ms target). Here the encoder sees only the features the whole team shares and
# learns a bias per lattice direction; each agent's own features (dx, dy, guidepost, other
# agents) join after it. A team decision runs the encoder once.
# Maps: training 1..3860, validation 3881..3900 (3861..3880 are left out: the warm-start
# dataset holds an episode on 3878), held-out test 3901..4000 never used here.
# Reproduce: train configs/train/cpu_small.yaml first (its checkpoint holds the dataset).
name: cpu_team
seed: 1
run_dir: runs/cpu_team
torch_threads: 1
train_attention: auto
network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: auto, agent_features: decoder}
critic_network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: gather}
world:
  evader_speed: null
  max_steps: 128
  max_length: 1000.0
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
  - {until_episode: 1000000, maps: viper, ids: [1, 3860], n_agents: [3, 4]}
imitation:
  expert: "lookahead:0.3"
  episodes: 360
  beta_start: 0.5           # the warm start already imitated the expert's own trajectories
  beta_end: 0.1
  dataset_size: 45000
  batch_size: 48            # rows; drawn as whole team steps (about 14 of them)
  updates_per_round: 20
  lr: 0.0005
  warm_start_from: runs/cpu_small/checkpoint.pt
  warm_start_updates: 1500
sac:
  episodes: 1000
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
  num_workers: 2
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 10
  maps: ["viper:3881", "viper:3887", "viper:3893"]
  n_agents: [3, 4]
checkpoint:
  every_seconds: 300
  every_rounds: 0
logging:
  tensorboard: true
