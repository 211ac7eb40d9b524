# PBRL-PPO on gymnasium's Pendulum-v1: the default recipe, about 3 minutes on a 2-core laptop CPU.
name: pendulum_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: gym:Pendulum-v1
  envs_per_member: 16
population:
  size: 4
  evolve: true
  n_start: 40000     # per-member env steps before the first evolution
  n_evo: 20000       # per-member env steps between evolutions
  fitness: {source: evaluation, episodes: 2}  # deterministic episodes per member per evolution; 5.3% of the quick start's run time, measured (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
ppo:
  horizon: 64
  gamma: 0.9         # Pendulum needs a short horizon of credit (as in SB3 zoo); the paper uses 0.99 for its tasks
  hidden: [64, 64]
  epochs: 4
  minibatch_size: 256
  reward_scale: 0.1
train:
  total_env_steps: 150000   # per member
