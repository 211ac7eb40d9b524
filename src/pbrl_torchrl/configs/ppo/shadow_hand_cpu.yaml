# CPU-sized PBRL-PPO on Shadow Hand (2 members x 64 envs). Budget choice (the paper recipe,
# shadow_hand.yaml, keeps Isaac's uniformly random goals): each goal is the cube's current
# orientation turned by 0.1-0.3 rad about the vertical (success still means < 0.1 rad), the
# relative goals of gymnasium-robotics' HandManipulateBlockRotateZ; fixed actor variance 0.2-0.4.
name: shadow_hand_cpu_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: shadow_hand
  envs_per_member: 64
  kwargs:
    nthread: 1
    goal_angle_range: [0.1, 0.3]
    goal_axis: z
population:
  size: 2
  n_start: 100000
  n_evo: 50000
  fitness: {source: evaluation, episodes: 3}  # deterministic episodes per member per evolution; about 5% of the training between evolutions, worst case (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  hyperparameters:
    actor_variance: {low: 0.2, high: 0.4, default: 0.3}
ppo:
  horizon: 16
  hidden: [256, 128, 64]
  epochs: 8
  minibatch_size: 256
  reward_scale: 0.01
train:
  total_env_steps: 1500000
  threads: 1
  log_flush_every: 10
