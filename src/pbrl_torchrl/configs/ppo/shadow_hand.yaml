# PBRL-PPO on Shadow Hand cube reorientation (the paper's Table I, "Shadow Hand & Humanoid" column):
# 4096 envs per member, horizon 16, minibatch 8192, MLP [512, 256, 128]. GPU-sized; see shadow_hand_cpu.yaml.
name: shadow_hand_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: shadow_hand
  envs_per_member: 4096
population:
  size: 8
  n_start: 10000000
  n_evo: 2000000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; unmeasured on a GPU (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
ppo:
  horizon: 16
  hidden: [512, 256, 128]
  epochs: 4
  minibatch_size: 8192
  reward_scale: 0.01
train:
  total_env_steps: 1000000000
