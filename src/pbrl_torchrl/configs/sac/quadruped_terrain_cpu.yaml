# CPU-sized PBRL-SAC on quadruped_terrain (2-core machine): the task of
# configs/ppo/quadruped_terrain_cpu.yaml (5 levels of 2 m tiles, 5 s episodes, forward commands
# 0.4..1 m/s, no pushes) with configs/sac/humanoid_cpu.yaml's off-policy scale (64 envs per member,
# MLP [256, 128, 64], batch 1024, 2e5 transitions per member, 2 gradient steps per env step) and
# N_start/N_evo scaled down. A smoke-scale run, not a paper reproduction; unmeasured for learning.
# Full-size: configs/sac/quadruped_terrain.yaml.
name: quadruped_terrain_cpu_pbrl_sac
seed: 0
algorithm: sac
env:
  name: quadruped_terrain
  envs_per_member: 64
  kwargs:
    nthread: 1
    episode_length_s: 5.0
    max_init_level: 0
    lin_vel_x_range: [0.4, 1.0]
    lin_vel_y_range: [0.0, 0.0]
    yaw_rate_range: [-0.5, 0.5]
    reward_scales:
      joint_acc: -2.5e-7  # legged_gym's weight; Isaac's -5e-4 zeroes the (clipped) reward of an untrained Go1
    terrain:
      num_levels: 5
      tile_size: 2.0
      border: 1.0
population:
  size: 2
  evolve: true
  n_start: 200000
  n_evo: 100000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; unmeasured for this recipe (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
sac:
  horizon: 1
  hidden: [256, 128, 64]
  activation: elu
  batch_size: 1024
  buffer_size: 200000
  epochs: 2
  gamma: 0.99
  n_step: 3
  tau: 0.05
  warmup_steps: 32
  final_obs_fraction: 0.01   # side ring for truncated final obs: 5 s episodes truncate at 250 steps (0.4%)
train:
  total_env_steps: 1400000
  checkpoint_every: 2000
  threads: 1
