# PBRL-SAC on Shadow Hand (the paper's Table II: 16384 envs per member, MLP [512, 256, 128]).
name: shadow_hand_pbrl_sac
seed: 0
algorithm: sac
env:
  name: shadow_hand
  envs_per_member: 16384
  device: cuda
population:
  size: 8
  evolve: true
  n_start: 10000000
  n_evo: 2000000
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
  warmup_steps: 32
train:
  total_env_steps: 1000000000
  checkpoint_every: 2000
