# CPU-sized PBRL-DDPG on Franka nut pick (2 members x 16 envs).
# env options as the PPO CPU recipe (configs/ppo/franka_nut_pick_cpu.yaml): a task variant for small budgets
name: franka_nut_pick_cpu_pbrl_ddpg
seed: 0
algorithm: ddpg
env:
  name: franka_nut_pick
  envs_per_member: 16
  kwargs:
    nthread: 1
    ee_pos_relative_to_nut: true
    ee_pos_mean: [0.0, 0.0, 0.08]
    ee_pos_std: [0.01, 0.01, 0.01]
    ee_rot_std: [0.1, 0.1, 0.3]
    scripted_grasp_steps: 45
    observe_nut_offset: true
    pos_action_scale: 0.02
    rot_action_scale: 0.05
population:
  size: 2
  evolve: true
  n_start: 20000
  n_evo: 10000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; about 3.5% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
ddpg:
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
  double_q: true
train:
  total_env_steps: 100000
  checkpoint_every: 1000
  threads: 1
