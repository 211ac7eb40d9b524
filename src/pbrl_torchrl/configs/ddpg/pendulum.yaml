# PBRL-DDPG (mixed exploration, double Q) on gymnasium's Pendulum-v1, CPU-sized. The paper's
# Table II scale is configs/ddpg/humanoid.yaml; here: small networks and batch, a 1e5 buffer.
name: pendulum_pbrl_ddpg
seed: 0
algorithm: ddpg
env:
  name: gym:Pendulum-v1
  envs_per_member: 8
population:
  size: 4
  evolve: true
  n_start: 10000
  n_evo: 5000
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; about 3.5% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
  hyperparameters:
    actor_lr: {low: 0.0003, high: 0.003, default: 0.001}
    critic_lr: {low: 0.0003, high: 0.003, default: 0.001}
    # sigma_min / sigma_max: the paper's ranges (0.01..0.1, 0.5..1)
ddpg:
  horizon: 1
  hidden: [64, 64]
  activation: relu
  batch_size: 256
  buffer_size: 100000
  epochs: 2
  gamma: 0.98         # Pendulum: a shorter credit horizon learns faster (rl-zoo uses 0.98 for TD3); the paper uses 0.99
  n_step: 3
  tau: 0.05
  warmup_steps: 64
  double_q: true
  target_policy_smoothing: false
train:
  total_env_steps: 40000
  checkpoint_every: 1000
  threads: 1               # small networks: one thread is fastest (and robust to a busy machine)
