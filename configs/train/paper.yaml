# The ViPER paper's network and SAC recipe (Appendix B): d = 128, 6 encoder layers,
# 4 heads, feed-forward 512 (about 1.45 M parameters), discrete SAC with gamma 1,
# batch 256, replay 10,000, learning after 5,000 transitions, Adam 2e-5, 128-step
# episodes, n = 4, target entropy 0.01 log k. It needs a GPU-class budget (40 h on a
# workstation in the paper); on 2 CPU cores one forward + backward at batch 64 takes
# seconds. No imitation warm start: pure SAC, as in the paper.
name: paper
seed: 0
run_dir: runs/paper
torch_threads: 2
network: {embed_dim: 128, n_layers: 6, n_heads: 4, ff_dim: 512}
critic_network: {embed_dim: 128, n_layers: 6, n_heads: 4, ff_dim: 512}
world: {evader_speed: 20.0, max_steps: 128, max_length: 1000.0}
maps:
  viper_dir: ../shared/maps/viper_train
curriculum:
  - {until_episode: 1000000000, maps: viper, ids: [1, 3880], n_agents: [4, 4]}  # 3881..3900 validate
imitation: {episodes: 0}
sac:
  episodes: 40000
  gamma: 1.0
  lr_actor: 0.00002
  lr_critic: 0.00002
  lr_alpha: 0.00002
  target_entropy_scale: 0.01
  batch_size: 256
  replay_size: 10000
  learning_starts: 5000
  updates_per_round: 12
rollout: {num_workers: 12, episodes_per_round: 12}
validation: {every_rounds: 50, maps: ["viper:3881", "viper:3887", "viper:3893"], n_agents: [4]}
checkpoint: {every_seconds: 600}
logging: {tensorboard: true}
