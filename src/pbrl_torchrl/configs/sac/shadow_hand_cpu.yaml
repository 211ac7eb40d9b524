# CPU-sized PBRL-SAC on Shadow Hand (2 members x 16 envs).
# env options as the PPO CPU recipe (configs/ppo/shadow_hand_cpu.yaml): a task variant for small budgets
name: shadow_hand_cpu_pbrl_sac
seed: 0
algorithm: sac
env:
  name: shadow_hand
  envs_per_member: 16
  kwargs:
    nthread: 1
    goal_angle_range: [0.1, 0.3]
    goal_axis: z
population:
  size: 2
  evolve: true
  n_start: 20000
  n_evo: 10000
  fitness: {source: evaluation, episodes: 2}  # deterministic episodes per member per evolution; about 5% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
sac:
  horizon: 1
  hidden: [256, 128, 64]
  activation: elu
  batch_size: 256
  buffer_size: 100000
  epochs: 1
  gamma: 0.99
  n_step: 3
  tau: 0.05
  warmup_steps: 32
train:
  total_env_steps: 100000
  checkpoint_every: 1000
  threads: 1
