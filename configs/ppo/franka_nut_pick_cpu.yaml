# CPU-sized PBRL-PPO on Franka nut pick (2 members x 16 envs, one 120-step episode per update).
name: franka_nut_pick_cpu_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: franka_nut_pick
  envs_per_member: 16
population:
  size: 2
  n_start: 20000
  n_evo: 10000
ppo:
  horizon: 120
  hidden: [256, 128, 64]
  epochs: 4
  minibatch_size: 480
train:
  total_env_steps: 100000
  threads: 1
