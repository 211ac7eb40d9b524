# PBRL-SAC on quadruped rough terrain with a terrain curriculum: the paper's "Anymal Terrain"
# (Isaac Gym AnymalTerrain) on MuJoCo with a Unitree Go1 (docs/quadruped.md), with the paper's
# off-policy settings (Table II): 2048 envs per member, horizon 1, 4 gradient steps per env step,
# batch 4096, MLP [512, 256, 128], tau 0.05, 3-step returns, 1e6 transitions per member; actor and
# critic lr in [1e-4, 1e-3] and target entropy in [-20, -10] are mutated (baseline 1e-4, 1e-4, -20).
# Task settings as configs/ppo/quadruped_terrain.yaml (20 s episodes: 1000 steps at 50 Hz).
# GPU-sized: on a 2-core CPU use configs/sac/quadruped_terrain_cpu.yaml.
name: quadruped_terrain_pbrl_sac
seed: 0
algorithm: sac
env:
  name: quadruped_terrain
  envs_per_member: 2048
  device: cuda
  kwargs:
    curriculum: true
    max_init_level: 4
    push_interval_s: 15.0
    added_mass_range: [-1.0, 1.0]
population:
  size: 8
  evolve: true
  n_start: 10000000   # per-member env steps (paper: 1e7)
  n_evo: 2000000      # per-member env steps (paper: 2e6)
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; unmeasured on a GPU (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
sac:
  horizon: 1
  hidden: [512, 256, 128]
  activation: elu
  batch_size: 4096
  buffer_size: 1000000
  epochs: 4
  gamma: 0.99
  n_step: 3
  tau: 0.05
  initial_alpha: 1.0
  alpha_lr: 0.005
  warmup_steps: 32
  final_obs_fraction: 0.005   # side ring for truncated final obs: 20 s episodes truncate at 1000 steps (0.1%)
train:
  total_env_steps: 100000000   # per member
  checkpoint_every: 2000       # iterations (each is one env step of every env)
