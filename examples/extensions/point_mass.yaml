# PBRL-PPO on the point-mass task of point_mass.py (a task plugin on the batched engine).
name: point_mass_pbrl_ppo
plugins: [point_mass.py]
env: {name: point_mass, envs_per_member: 16}
population: {size: 4, n_start: 4000, n_evo: 2000}
ppo: {horizon: 50, gamma: 0.95, hidden: [32, 32], minibatch_size: 200}
train: {total_env_steps: 20000}
