# Issue 22, item 4: the network learns from the belief search (planner `search-fast`), by DAgger.
#
# Why this teacher: the privileged teachers' labels depend on map the student cannot see (issue 22's
# measurement: the one-step teacher's label stayed the same only 49 % of the time when the unknown space
# 1 m beyond the known boundary was replaced), so a student that sees the belief can only learn their
# average. The belief search decides from the team's belief alone (tests/test_search_belief.py replaces
# every unknown cell of the true map and no decision changes), and its labels are deterministic (fixed
# agent order, the loop breaker off for labelling: rollout.make_expert), so they are learnable.
#
# The actor starts from policies/cpu_small (the recommended network); beta starts at 1 (the teacher
# drives: its states are the ones worth imitating) and falls to 0.2. Training maps 1..3880 only;
# checkpoints are judged on 3881..3900; 3901..4000 are evaluated once, with the shipped file.
# Cost: the teacher decides in about 0.2-0.3 s per team step on this machine, about 20-30 s of labels
# per episode; the issue's budget (about 6 CPU-hours) is about 600-900 episodes.
# Run: viper-sim train --config configs/train/belief_dagger.yaml   (add --resume to continue)
name: belief_dagger
seed: 11
run_dir: runs/belief_dagger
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
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 5]}
imitation:
  expert: "search-fast"     # the belief planner: labels from what the student can see
  episodes: 240
  beta_start: 1.0
  beta_end: 0.2
  dataset_size: 60000
  batch_size: 48
  updates_per_round: 60
  lr: 0.0003
  init_policy: ../../policies/cpu_small
sac:
  episodes: 0
rollout:
  num_workers: 1
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 20
  maps: ["viper:3881", "viper:3885", "viper:3889", "viper:3893", "viper:3897"]
  n_agents: [3]
checkpoint:
  every_seconds: 240
  every_rounds: 0
logging:
  tensorboard: false
