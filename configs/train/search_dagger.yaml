# Issue 14, section 3 (first phase only): distil the privileged beam-search teacher
# (viper_sim/learning/search_teacher.py) into the graph-attention network by DAgger.
#
# Written, checked to load (viper_sim.learning.config.load_train_config), NOT run: in the
# session that wrote it the 2 shared cores were needed for measuring the teachers
# (results/teacher_*/). The search teacher took 39-77 s per n = 3 episode on the shared,
# loaded machine, against about 33 s for the one-step teacher in the same hours, so its
# labels are the expensive part: more updates per round than cpu_small.yaml.
#
# Maps: training 1..3880 only; checkpoints are chosen on 3881..3900 (validation below);
# 3901..4000 are evaluated once, with the shipped file.
name: search_dagger
seed: 0
run_dir: runs/search_dagger
torch_threads: 1
train_attention: auto
network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: gather}
critic_network: {embed_dim: 64, n_layers: 3, n_heads: 4, ff_dim: 256, attention: gather}
world:
  evader_speed: null        # unbounded evader, as in the evaluation
  max_steps: 128
  max_length: 1000.0
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
  - {until_episode: 20, maps: generated, tiles: [12, 14, 16], n_agents: [3, 4]}
  - {until_episode: 1000000, maps: viper, ids: [1, 3880], n_agents: [3, 4]}
imitation:
  expert: "search:depth=3,beam=3,branch=3,pull=0.3"   # the teacher measured in results/teacher_search
  episodes: 160
  beta_start: 1.0
  beta_end: 0.2
  dataset_size: 30000
  batch_size: 48
  updates_per_round: 40
  lr: 0.0003
sac:
  episodes: 0               # fine-tuning only if validation shows the distilled student needs it
rollout:
  num_workers: 2
  episodes_per_round: 2
  ray_address: null
validation:
  every_rounds: 10
  maps: ["viper:3881", "viper:3885", "viper:3889", "viper:3893", "viper:3897"]
  n_agents: [3, 4]
checkpoint:
  every_seconds: 240
  every_rounds: 0
logging:
  tensorboard: true
