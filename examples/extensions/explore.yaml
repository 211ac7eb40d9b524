# PBRL-PPO on Pendulum-v1 with the mutation scheme of explore.py (Ray Tune's explore step).
name: pendulum_pbrl_ppo_tune
plugins: [explore.py]
env: {name: gym:Pendulum-v1, envs_per_member: 8}
population: {size: 4, n_start: 2048, n_evo: 1024, mutation: tune}
ppo: {horizon: 64, gamma: 0.9, hidden: [64, 64], minibatch_size: 256, reward_scale: 0.1}
train: {total_env_steps: 20480}
