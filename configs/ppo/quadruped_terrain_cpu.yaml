# CPU-sized quadruped_terrain recipe (2-core machine): small terrain (5 levels of 2 m tiles),
# 5 s episodes so the curriculum acts within minutes, levels start at 0, no pushes.
# Full-size: configs/ppo/quadruped_terrain.yaml.
name: quadruped_terrain_cpu
seed: 0
algorithm: ppo
env:
  name: quadruped_terrain
  envs_per_member: 128
  kwargs:
    nthread: 1
    episode_length_s: 5.0
    max_init_level: 0
    reward_scales:
      joint_acc: -2.5e-7  # legged_gym's weight; Isaac's -5e-4 zeroes the (clipped) reward of an untrained Go1
    terrain:
      num_levels: 5
      tile_size: 2.0
      border: 1.0
population:
  size: 2
  n_start: 200000
  n_evo: 100000
ppo:
  horizon: 32
  hidden: [128, 64]
  activation: elu
  epochs: 4
  minibatch_size: 2048
  initial_lr: 0.001
train:
  total_env_steps: 500000
  threads: 1
  checkpoint_every: 0
