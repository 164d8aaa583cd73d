# Issue 14, section 3, second try: DAgger from the one-step lookahead teacher with SOFT targets.
#
# Why: the hard labels of both teachers are ambiguous to the student (57-70 % agreement in
# every earlier run, no trend), and the one-step teacher's choice among near-equal moves
# depends on the order in which its coordinate ascent visits the agents. Here the student
# imitates softmax(score / T) over the teacher's per-slot scores (each agent's every slot
# scored with the others held at their chosen moves; learning/expert.py), which says how much
# better the best move is, not only which one it is. T = 0.1: on a training map the median
# gap between the best and second slot was 0.15 (weight ratio 0.22) and to the fifth 0.64.
#
# Student: the recommended policy's own layout, started from its weights (policies/cpu_small).
# Team size 3 only: that is where the student is furthest below the teacher (52 % against
# 82 % on the held-out maps), while at n = 4 and 5 the one-step teacher is no better than the
# student (75 % against 75 % and 95 % on 20 held-out maps). Validation watches n = 3 and 4.
# Maps 1-3880 for training; 3881-3900 choose the checkpoint; 3901-4000 are not used here.
#
# Outcome (2026-12-16, stopped by hand after 60 episodes / 30 rounds, 1,997 s of training on the
# shared 2 cores; runs/ is not in git): not shipped. Hard-label agreement stayed at 0.62-0.70. The
# trainer's own validation (the 20 maps at n = 3 and 4, its own starts) gave 0.70, 0.825 and 0.75 at
# rounds 10 / 20 / 30, where `cpu_small` scores 0.80 on the same episodes. The round-20 best under
# `viper-sim eval --map-range 3881-3900 --seed 0`: 65.0 % (607.1) / 95.0 % (377.0) / 100 % (290.1)
# at n = 3 / 4 / 5, against `cpu_small`'s 70.0 % (636.3) / 95.0 % (409.9) / 100 % (314.2): shorter
# at every n, one map fewer at n = 3. Within the noise of 20 maps, so nothing to ship on.
name: soft_dagger
seed: 3
run_dir: runs/soft_dagger
torch_threads: 1
train_attention: auto
network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: auto}
critic_network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: gather}
world:
  evader_speed: null        # unbounded evader, as in the evaluation
  max_steps: 128
  max_length: 1000.0
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 3]}
imitation:
  expert: "lookahead:0.3"
  soft_target_temperature: 0.1
  episodes: 160
  beta_start: 0.5
  beta_end: 0.2
  dataset_size: 30000
  batch_size: 48
  updates_per_round: 20
  lr: 0.0003
  init_policy: ../../policies/cpu_small
sac:
  episodes: 0               # fine-tuning only if validation shows the distilled student needs it
rollout:
  num_workers: 2
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 10
  maps: ["viper:3881", "viper:3882", "viper:3883", "viper:3884", "viper:3885", "viper:3886", "viper:3887",
         "viper:3888", "viper:3889", "viper:3890", "viper:3891", "viper:3892", "viper:3893", "viper:3894",
         "viper:3895", "viper:3896", "viper:3897", "viper:3898", "viper:3899", "viper:3900"]
  n_agents: [3, 4]
checkpoint:
  every_seconds: 240
  every_rounds: 0
logging:
  tensorboard: true
