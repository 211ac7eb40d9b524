# CPU-sized PBRL-PPO on Franka nut pick (2 members x 64 envs, one 120-step episode per update).
# Budget choices (the paper recipe, franka_nut_pick.yaml, keeps the paper's task): the gripper
# starts 8 cm above the nut (the paper samples it 0.3-0.5 m away), the last 45 steps of an
# episode close the gripper and lift (Factory's pick task scripts its grasp the same way), the
# nut's position relative to the gripper is also observed, finer action scales (2 cm / 0.05 rad
# per unit) and a small fixed actor variance (0.01-0.1).
name: franka_nut_pick_cpu_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: franka_nut_pick
  envs_per_member: 64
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
  n_start: 100000
  n_evo: 50000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; about 3.5% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  hyperparameters:
    actor_variance: {low: 0.01, high: 0.1, default: 0.03}
ppo:
  horizon: 120
  hidden: [256, 128, 64]
  epochs: 5
  minibatch_size: 1920
train:
  total_env_steps: 1200000
  threads: 1
  log_flush_every: 5
