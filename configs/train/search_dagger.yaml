# Issue 14, section 3: distil the privileged beam-search teacher (viper_sim/learning/search_teacher.py,
# measured as a planner in results/teacher_search: 96.0 % at n = 3 on the held-out maps) into the
# fast team-shared graph-attention network (the cpu_team layout, 6.9 ms per team decision), by DAgger.
#
# The actor starts from policies/cpu_team (imitation.init_policy): its 80 DAgger episodes with the
# one-step teacher are not thrown away, and the search teacher's labels (39-77 s per n = 3 episode
# when it was measured as a planner) are spent on correcting it. beta starts at 0.5 for the same reason.
# Maps: training 1..3880 only; checkpoints are chosen on 3881..3900 (validation below);
# 3901..4000 are evaluated once, with the shipped file.
# Run: viper-sim train --config configs/train/search_dagger.yaml   (add --resume to continue)
#
# Run once (2026-12-16), stopped after 24 rounds (48 episodes, 2,299 s, 9,942 labelled agent-states):
# the student agreed with the teacher on 57-65 % of the labels in every round, without a trend (bc loss
# 1.1-1.2 throughout), and its in-run validation (the 20 episodes below) fell from 0.85 for the
# starting cpu_team weights to 0.75, 0.70 and 0.65 at rounds 8, 16 and 24. Nothing was shipped from it.
name: search_dagger
seed: 2
run_dir: runs/search_dagger
torch_threads: 1
train_attention: auto
network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: auto, agent_features: decoder}
critic_network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: gather}
world:
  evader_speed: null        # unbounded evader, as in the evaluation
  max_steps: 128
  max_length: 1000.0
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 4]}
imitation:
  expert: "search:depth=3,beam=3,branch=3,pull=0.3"   # the teacher measured in results/teacher_search
  episodes: 120
  beta_start: 0.5
  beta_end: 0.1
  dataset_size: 45000
  batch_size: 48
  updates_per_round: 24
  lr: 0.0003
  init_policy: ../../policies/cpu_team
sac:
  episodes: 0               # fine-tuning only if validation shows the distilled student needs it
rollout:
  num_workers: 2
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 8
  maps: ["viper:3881", "viper:3883", "viper:3885", "viper:3887", "viper:3889", "viper:3891", "viper:3893",
         "viper:3895", "viper:3897", "viper:3899"]
  n_agents: [3, 4]
checkpoint:
  every_seconds: 240
  every_rounds: 0
logging:
  tensorboard: true
