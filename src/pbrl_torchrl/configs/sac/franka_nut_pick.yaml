# PBRL-SAC on Franka nut pick (the paper's Table II footnote: 128 envs per member,
# MLP [256, 128, 64], batch 512). GPU-sized; see franka_nut_pick_cpu.yaml.
name: franka_nut_pick_pbrl_sac
seed: 0
algorithm: sac
env:
  name: franka_nut_pick
  envs_per_member: 128
population:
  size: 8
  evolve: true
  n_start: 10000000
  n_evo: 2000000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; unmeasured on a GPU (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
  hyperparameters:   # 7 action dims: the paper's target-entropy range (-20..-10) is for 17+ dims
    target_entropy: {low: -14.0, high: -3.5, default: -7.0}
sac:
  horizon: 1
  hidden: [256, 128, 64]
  activation: elu
  batch_size: 512
  buffer_size: 1000000
  epochs: 4
  gamma: 0.99
  n_step: 3
  tau: 0.05
  warmup_steps: 32
train:
  total_env_steps: 50000000
  checkpoint_every: 2000
