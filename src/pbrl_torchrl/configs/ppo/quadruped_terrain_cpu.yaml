# CPU-sized quadruped_terrain recipe (2-core machine, ~5 min per 700k env steps per member):
# small terrain (5 levels of 2 m tiles), 5 s episodes so the curriculum acts within minutes,
# levels start at 0, no pushes. Two budget choices (the full recipe keeps Isaac's):
# - commands: forward 0.4..1 m/s, no lateral command, yaw rate +-0.5 rad/s (the paper's task
#   samples vx, vy, yaw in [-1, 1]; omnidirectional tracking needs the paper-scale budget);
# - a small fixed actor variance (0.02..0.2 instead of 0.3..1.0: noise of std 0.5 rad per joint
#   target drowns a velocity signal learnt in 1M steps).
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
  n_start: 200000
  n_evo: 100000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; about 4-5% of the training between evolutions, worst case (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  hyperparameters:
    actor_variance: {low: 0.02, high: 0.2, default: 0.1}
ppo:
  horizon: 32
  hidden: [128, 64]
  activation: elu
  epochs: 4
  minibatch_size: 2048
  initial_lr: 0.001
train:
  total_env_steps: 1400000
  threads: 1
  checkpoint_every: 50
