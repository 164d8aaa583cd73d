# Issue 14, section 3: a second DAgger iteration, on the student's OWN play at n = 3-5.
#
# Why: relabel_dagger (configs/train/relabel_dagger.yaml), one iteration on states that an
# earlier student had visited at n = 3, was the one lead (paired validation: 81 m shorter at
# n = 4, fewer successes at n = 3, not significant). DAgger proper labels the states the
# current student reaches itself: here relabel_dagger's student drives every step (beta 0),
# at team sizes 3-5, and the one-step teacher labels every agent-state it visits. Its dataset
# (13,923 agent-states) is copied in first and the new states are added to it, so the student
# trains on the aggregate. Hard labels, small learning rate, from the iteration-1 weights.
# Maps 1-3880 only; checkpoints are judged afterwards on 3881-3900 with 3 starts per map
# (results/validation_3881-3900_x3/), never on 3901-4000.
#
# Outcome (2026-12-16): 30 rounds, 60 episodes, 620 updates in 1,599 s (about 50 s a round on the
# shared 2 cores); the dataset grew from 13,923 to 26,285 agent-states. Label agreement stayed
# at 0.64-0.70. The six snapshots swung between 58 and 77 % at n = 3 on validation (60 runs each),
# with no trend. The round-6 one (140 updates) was level with or above cpu_small on two sets of
# validation starts and was shipped as policies/cpu_small_dagger2. On the held-out maps it cleared
# 49 / 91 / 99 % against cpu_small's 57 / 89 / 100 %, so cpu_small stays recommended (the card).
name: dagger_iter2
seed: 7
run_dir: runs/dagger_iter2
torch_threads: 1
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
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 5]}
imitation:
  expert: "lookahead:0.3"
  episodes: 60
  beta_start: 0.0           # the student drives; the teacher only labels
  beta_end: 0.0
  dataset_size: 40000
  batch_size: 48
  updates_per_round: 20
  lr: 0.0001
  init_policy: ../../runs/relabel_dagger/policy_latest.pt
  warm_start_from: runs/relabel_dagger/checkpoint.pt
  warm_start_updates: 20    # a few updates on the copied set; the aggregate is trained on in the rounds
sac:
  episodes: 0
rollout:
  num_workers: 2
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 0
checkpoint:
  every_seconds: 300
  every_rounds: 0
logging:
  tensorboard: false
