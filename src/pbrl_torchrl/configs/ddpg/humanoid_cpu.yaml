# PBRL-DDPG on Humanoid, CPU-sized (2 cores): configs/ddpg/humanoid.yaml with 64 envs per member,
# smaller networks and batch, a 2e5 buffer, and N_start/N_evo scaled down. Measured ~125 env steps/s
# for the whole population on 2 busy cores: a smoke-scale run, not a paper reproduction.
name: humanoid_cpu_pbrl_ddpg
seed: 0
algorithm: ddpg
env:
  name: humanoid
  envs_per_member: 64
population:
  size: 4
  evolve: true
  n_start: 1000000
  n_evo: 200000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; estimated under 2% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
ddpg:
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
  final_obs_fraction: 0.005   # side ring for truncated final obs: Humanoid truncates at 1000 steps (0.1%)
  double_q: true
train:
  total_env_steps: 5000000
  checkpoint_every: 2000
  threads: 2
