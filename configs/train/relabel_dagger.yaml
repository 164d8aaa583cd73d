# Issue 14, section 3: one more DAgger iteration for cpu_small on fresh labels, no new episodes.
#
# Why: the issue asks whether a much larger label set helps. cpu_small was distilled from 14,932
# labelled agent-states. The soft_dagger run (configs/train/soft_dagger.yaml) collected a new set of
# states, visited by cpu_small's own weights (beta 0.5 -> 0.2) on training maps at n = 3 and
# labelled by the one-step lookahead teacher. Here cpu_small behaviour-clones on that set with the
# teacher's hard labels (no soft targets), from its own weights, at a small learning rate.
# Maps 1-3880 only (those episodes); checkpoints are judged on 3881-3900 afterwards.
#
# Outcome (2026-12-16): 1,200 updates in 1,716 s (1.15-1.5 s each on 2 threads; 0 episodes), BC loss
# 1.05 -> 0.96, label agreement 0.64 -> 0.68. Not shipped: under `viper-sim eval` on 3881-3900 with 3
# starts per map (results/validation_3881-3900_x3/) it cleared 66.7 / 98.3 / 100 % at n = 3 / 4 / 5
# against cpu_small's 73.3 / 98.3 / 100 %, with mean lengths 643.9 / 344.4 / 306.3 m against
# 591.4 / 425.8 / 325.8: shorter at n = 4 (by 81 m, 3.3 standard errors, paired) and 5, fewer
# successes at n = 3 (not significant). Checkpoints rank by success first, so cpu_small stays.
# After 240 updates it had been worse at both n (63.3 % / 95.0 %).
name: relabel_dagger
seed: 5
run_dir: runs/relabel_dagger
torch_threads: 2
train_attention: auto
network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: auto}
critic_network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: gather}
world:
  evader_speed: null
  max_steps: 128
  max_length: 1000.0
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 3]}
imitation:
  expert: "lookahead:0.3"
  episodes: 0
  dataset_size: 30000
  batch_size: 48
  lr: 0.0001
  init_policy: ../../policies/cpu_small
  warm_start_from: runs/soft_dagger/checkpoint.pt
  warm_start_updates: 1200
sac:
  episodes: 0
rollout:
  num_workers: 0
validation:
  every_rounds: 0
checkpoint:
  every_seconds: 300
logging:
  tensorboard: false
