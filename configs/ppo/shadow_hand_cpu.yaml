# CPU-sized PBRL-PPO on Shadow Hand (2 members x 32 envs).
name: shadow_hand_cpu_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: shadow_hand
  envs_per_member: 32
population:
  size: 2
  n_start: 50000
  n_evo: 20000
ppo:
  horizon: 16
  hidden: [256, 128, 64]
  epochs: 4
  minibatch_size: 256
  reward_scale: 0.01
train:
  total_env_steps: 200000
  threads: 1
