# PBRL-DDPG on the batched engine's halfcheetah (= gymnasium HalfCheetah-v5), CPU-sized, the same
# shape as configs/sac/halfcheetah_cpu.yaml so the two off-policy campaigns compare: 4 envs per
# member, one gradient step per env step of the population ([128, 128], batch 256), n-step 3,
# 50k env steps per member. The paper's space (Table II): learning rates 1e-4..1e-3 (default 1e-4)
# and the mixed-exploration noise range sigma_min 0.01..0.1, sigma_max 0.5..1. The fused TD3 step
# (objectives/fused_td3.py) is on: double Q, no target smoothing (the paper's PBRL-DDPG).
name: halfcheetah_cpu_pbrl_ddpg
seed: 0
algorithm: ddpg
env:
  name: halfcheetah
  envs_per_member: 4
population:
  size: 8
  evolve: true
  n_start: 0.2        # fractions of train.total_env_steps: 8 evolutions
  n_evo: 0.1
  fitness: {source: evaluation, episodes: 2}  # deterministic episodes per member per evolution; about 3.5% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
ddpg:
  horizon: 1
  hidden: [128, 128]
  activation: relu
  batch_size: 256
  buffer_size: 100000
  epochs: 1
  gamma: 0.99
  n_step: 3
  tau: 0.02
  warmup_steps: 250   # per-env steps of uniform random actions (1000 transitions per member)
  double_q: true
train:
  total_env_steps: 50000    # per member
  checkpoint_every: 1000
  rollout_view: false
  threads: 1
