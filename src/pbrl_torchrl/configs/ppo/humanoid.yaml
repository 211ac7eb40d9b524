# PBRL-PPO on Humanoid (the paper's Table I, "Shadow Hand & Humanoid" column), on the batched
# MuJoCo engine. Paper scale: 4096 envs per member, horizon 16, batch 8192, 4 epochs,
# MLP [512, 256, 128], N_start 1e7, N_evo 2e6 per-member steps. This file is CPU-sized;
# for the paper's scale override: env.envs_per_member=4096 ppo.minibatch_size=8192
# ppo.hidden=[512,256,128] population.n_start=10000000 population.n_evo=2000000
name: humanoid_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: humanoid
  envs_per_member: 64
population:
  size: 4
  n_start: 1000000
  n_evo: 200000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; about 2% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
ppo:
  horizon: 16
  hidden: [256, 128, 64]
  epochs: 4
  minibatch_size: 512
  reward_scale: 0.01
train:
  total_env_steps: 5000000
