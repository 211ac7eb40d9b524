# PBRL-DDPG on Humanoid (the paper's Table II), on the batched MuJoCo engine ("humanoid" task).
# Paper scale: 2048 envs per member with mixed exploration (env i of N: sigma_min + i/(N-1) *
# (sigma_max - sigma_min)), horizon 1, 4 gradient steps per env step, batch 4096, MLP
# [512, 256, 128], tau 0.05, 3-step returns, double Q, 1e6 transitions per member; actor/critic lr
# in [1e-4, 1e-3], sigma_min in [0.01, 0.1], sigma_max in [0.5, 1] are mutated (baseline 1e-4,
# 1e-4, 0.01, 1). GPU-sized: on a 2-core CPU use configs/ddpg/humanoid_cpu.yaml.
name: humanoid_pbrl_ddpg
seed: 0
algorithm: ddpg
env:
  name: humanoid
  envs_per_member: 2048
  device: cuda
population:
  size: 8
  evolve: true
  n_start: 10000000
  n_evo: 2000000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; unmeasured on a GPU (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
ddpg:
  horizon: 1
  hidden: [512, 256, 128]
  activation: elu
  batch_size: 4096
  buffer_size: 1000000
  epochs: 4
  gamma: 0.99
  n_step: 3
  tau: 0.05
  warmup_steps: 32
  final_obs_fraction: 0.005   # side ring for truncated final obs: Humanoid truncates at 1000 steps (0.1%)
  double_q: true
  target_policy_smoothing: false   # true: TD3-style smoothing (policy_noise, noise_clip)
train:
  total_env_steps: 100000000
  checkpoint_every: 2000
