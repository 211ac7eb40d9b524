# PBRL-TD3 on Pendulum-v1 with the algorithm of td3.py (a plugin: no change to the package).
name: pendulum_pbrl_td3
algorithm: td3
plugins: [td3.py]
env: {name: gym:Pendulum-v1, envs_per_member: 4}
population: {size: 4, n_start: 4000, n_evo: 2000}
td3: {hidden: [64, 64], batch_size: 128, buffer_size: 20000, warmup_steps: 100, epochs: 1}
train: {total_env_steps: 20000}
