# PBRL-PPO on gymnasium's CartPole-v1: discrete actions through a one-hot categorical policy
# (objectives/ppo_categorical.py), kl_threshold and entropy_coeff searched; about a minute on a
# 2-core laptop CPU. A random policy scores about 22; the task's maximum is 500.
name: cartpole_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: gym:CartPole-v1
  envs_per_member: 8
population:
  size: 4
  evolve: true
  n_start: 0.3       # fractions of the budget: first evolution after 30%, then every 20%
  n_evo: 0.2
  fitness: {source: evaluation, episodes: 2}
  mutation: perturb
ppo:
  horizon: 64
  hidden: [64, 64]
  epochs: 4
  minibatch_size: 128
train:
  total_env_steps: 25000   # per member
