# PBRL-PPO on Franka nut pick (the paper's Table I, "Franka Nut Pick" column): 128 envs per member,
# horizon 120 (one episode), minibatch 512, MLP [256, 128, 64], population 8 (the best sim-to-real
# population). PLAI is on in the env (make_env's default). GPU-sized; see franka_nut_pick_cpu.yaml.
name: franka_nut_pick_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: franka_nut_pick
  envs_per_member: 128
population:
  size: 8
  n_start: 10000000
  n_evo: 2000000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; unmeasured on a GPU (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
ppo:
  horizon: 120
  hidden: [256, 128, 64]
  epochs: 4
  minibatch_size: 512
train:
  total_env_steps: 50000000
