# PBRL-PPO on gymnasium's HalfCheetah-v5 (through TorchRL's GymWrapper; the batched engine's
# "halfcheetah" task is numerically identical and faster: env.name=halfcheetah).
name: halfcheetah_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: gym:HalfCheetah-v5
  envs_per_member: 16
population:
  size: 4
  n_start: 200000
  n_evo: 100000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; about 2% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
ppo:
  horizon: 64
  hidden: [256, 128, 64]
  epochs: 5
  minibatch_size: 512
  reward_scale: 0.1
train:
  total_env_steps: 1000000
