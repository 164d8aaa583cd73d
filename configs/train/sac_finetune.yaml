# Issue 14, section 3, the recipe's last phase: discrete SAC fine-tuning with the privileged
# attentive critic, started from the recommended policy's weights (policies/cpu_small).
#
# Why: five distillation recipes plateaued at cpu_small's level (configs/train/*.yaml headers),
# and the SAC phase, which learns from the team's own reward (cells cleared, 1/30 per metre of
# the longest step: the length pressure, +30 on success), had never been run. The critics see the
# true graph and the other agents' moves (learning/critic.py); the actor sees only its own belief.
#
# - No imitation episodes: the actor starts from cpu_small (imitation.init_policy).
# - Critic warm-up: the first 120 SAC updates train only the critics (sac.actor_starts), so
#   random Q values do not push a good starting policy around.
# - A behaviour-cloning term (bc_weight 0.5) to the one-step lookahead teacher's labels keeps
#   the actor near what it was distilled from; lr_actor is small for the same reason.
# - Sized for the 2 cores: one SAC update on a batch of 64 agent-states from ~420-node graphs
#   took 9.7 s here (six graph-encoder passes: policy on o and o', two critics, two targets),
#   so batches of 32 and 8 updates per round of 2 episodes.
# - Team sizes 3-5 (the held-out evaluation's), maps 1-3880; validation on 3881-3900 at n = 3
#   and 4 (40 episodes); 3901-4000 are not used here.
#
# Outcome (2026-12-16, stopped by hand after 62 rounds / 124 episodes / 480 SAC updates, 120 of them
# the critic warm-up; 3,331 s of training on the shared 2 cores, round 24 onwards on 2 update threads;
# runs/ is not in git): not shipped, SAC made the policy worse. The trainer's validation (40 episodes,
# the planner's rule): 0.825 at round 40 (cpu_small: 0.825 on the same episodes), 0.775 at round 60.
# Under `viper-sim eval` on 3881-3900 with 3 starts per map (results/validation_3881-3900_x3/):
# cpu_small 73.3 % / 98.3 % at n = 3 / 4; round 39 65.0 % / 95.0 %; round 57 61.7 % / 91.7 %, which
# lost 16 paired runs and gained 5. The critics' loss stayed at 6-40 (reward: +30 on success, -1/30 per m), so
# their Q differences between moves are mostly noise to an actor that already plays near its teacher.
name: sac_finetune
seed: 4
run_dir: runs/sac_finetune
torch_threads: 2            # updates only (the rollout workers use 1 each); 1 for the first 24 rounds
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
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 5]}
imitation:
  expert: "lookahead:0.3"   # labels for the SAC phase's behaviour-cloning term only
  episodes: 0
  lr: 0.0003
  init_policy: ../../policies/cpu_small
sac:
  episodes: 400
  gamma: 0.99
  tau: 0.005
  lr_actor: 0.00003
  lr_critic: 0.0003
  lr_alpha: 0.0001
  init_alpha: 0.01
  target_entropy_scale: 0.01
  bc_weight: 0.5
  actor_starts: 120
  grad_clip: 10.0
  batch_size: 32
  replay_size: 8000
  learning_starts: 1200
  updates_per_round: 8
rollout:
  num_workers: 2
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 20
  maps: ["viper:3881", "viper:3882", "viper:3883", "viper:3884", "viper:3885", "viper:3886", "viper:3887",
         "viper:3888", "viper:3889", "viper:3890", "viper:3891", "viper:3892", "viper:3893", "viper:3894",
         "viper:3895", "viper:3896", "viper:3897", "viper:3898", "viper:3899", "viper:3900"]
  n_agents: [3, 4]
checkpoint:
  every_seconds: 600
  every_rounds: 0
logging:
  tensorboard: true
