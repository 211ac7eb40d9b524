# PBRL-SAC on Humanoid (the paper's Table II), on the batched MuJoCo engine ("humanoid" task,
# obs 348, act 17). Paper scale: 2048 envs per member, horizon 1, 4 gradient steps per env step,
# batch 4096, MLP [512, 256, 128], tau 0.05, 3-step returns, 1e6 transitions per member; actor and
# critic lr in [1e-4, 1e-3] and target entropy in [-20, -10] are mutated (baseline 1e-4, 1e-4, -20).
# Memory: the replay stores each observation once, ~1.5 kB per transition, ~1.4 GiB per member for
# 1e6 (benchmarks/bench_replay_memory.py); 8 members need ~11 GiB. GPU-sized: on a 2-core CPU use
# configs/sac/humanoid_cpu.yaml.
name: humanoid_pbrl_sac
seed: 0
algorithm: sac
env:
  name: humanoid
  envs_per_member: 2048
  device: cuda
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
  final_obs_fraction: 0.005   # side ring for truncated final obs: Humanoid truncates at 1000 steps (0.1%)
train:
  total_env_steps: 100000000   # per member
  checkpoint_every: 2000       # iterations (each is one env step of every env)
