# PBRL-PPO on quadruped rough terrain with a terrain curriculum: the paper's "Anymal Terrain"
# (Isaac Gym AnymalTerrain) on MuJoCo with a Unitree Go1 (no ANYmal model offline; docs/quadruped.md).
# Paper scale (Table I, Anymal Terrain column): 1024 envs per member, horizon 32, minibatch 8192,
# 8 epochs, MLP [512, 256, 128]. Terrain: 10 levels x 6 types of 8 m tiles; 20 s episodes.
name: quadruped_terrain_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: quadruped_terrain
  envs_per_member: 1024
  kwargs:
    curriculum: true
    max_init_level: 4
    push_interval_s: 15.0
    added_mass_range: [-1.0, 1.0]
population:
  size: 4
  n_start: 10000000
  n_evo: 2000000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; unmeasured on a GPU (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
ppo:
  horizon: 32
  hidden: [512, 256, 128]
  activation: elu
  epochs: 8
  minibatch_size: 8192
  gamma: 0.99
  gae_lambda: 0.95
  clip_epsilon: 0.2
  initial_lr: 0.0003
  max_grad_norm: 1.0
train:
  total_env_steps: 100000000
