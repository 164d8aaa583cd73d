# Issue 14, section 4 (the 10 ms decision): distil the recommended network into the fast layout.
#
# Why: `cpu_team`'s team-shared encoder meets 10 ms (one encoder pass for the team) but, trained on
# the lookahead expert's hard labels, it plays worse than `cpu_small` (34 / 80 / 93 % against
# 52 / 88 / 97 % held out). Here its teacher is `cpu_small` itself: a teacher that sees exactly what
# the student sees, so nothing it does is out of the student's reach, and whose whole distribution
# is the target (soft targets from its log-probabilities at T = 1, the network's own
# probabilities). DAgger: the teacher drives a share beta of the steps (0.3 falling to 0), so the
# student learns on the states it reaches itself. Team sizes 3-5, the sizes it is judged at.
# Maps 1-3880 train; 3881-3900 choose the checkpoint; 3901-4000 are not used here.
#
# Outcome (2026-12-16, stopped by hand after 80 episodes / 40 rounds, 1,657 s on the shared 2 cores;
# runs/ is not in git): not shipped. Agreement with the teacher's move rose from 0.75 to 0.84, but the
# trainer's validation (20 maps, n = 3 and 4, its own starts) fell: 0.675 at round 15 and 0.60 at
# round 30, where the starting `cpu_team` scores 0.85 and `cpu_small` 0.80 on the same episodes.
# Closer copying did not carry over to play. The teacher's distribution is not sharp (its most
# likely move had a median probability of 0.65 over 1,215 agent-states of 4 validation episodes,
# a quarter of them under 0.48), so small errors flip the student's most likely move.
# The run can be resumed (--resume) from its checkpoint where it is kept.
name: distill_team
seed: 4
run_dir: runs/distill_team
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
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 5]}
imitation:
  expert: "policy:policies/cpu_small"   # taken from the current directory: run from the repository root
  soft_target_temperature: 1.0
  episodes: 400
  beta_start: 0.3
  beta_end: 0.0
  dataset_size: 40000
  batch_size: 48
  updates_per_round: 24
  lr: 0.0003
  init_policy: ../../policies/cpu_team
sac:
  episodes: 0
rollout:
  num_workers: 2
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 15
  maps: ["viper:3881", "viper:3882", "viper:3883", "viper:3884", "viper:3885", "viper:3886", "viper:3887",
         "viper:3888", "viper:3889", "viper:3890", "viper:3891", "viper:3892", "viper:3893", "viper:3894",
         "viper:3895", "viper:3896", "viper:3897", "viper:3898", "viper:3899", "viper:3900"]
  n_agents: [3, 4]
checkpoint:
  every_seconds: 300
  every_rounds: 0
logging:
  tensorboard: true
