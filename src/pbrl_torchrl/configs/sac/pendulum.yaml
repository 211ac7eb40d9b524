# PBRL-SAC on gymnasium's Pendulum-v1, CPU-sized (a few minutes on 2 cores). The paper's Table II
# scale is configs/sac/humanoid.yaml; here: small networks and batch, a 1e5 buffer per member.
name: pendulum_pbrl_sac
seed: 0
algorithm: sac
env:
  name: gym:Pendulum-v1
  envs_per_member: 8
population:
  size: 4
  evolve: true
  n_start: 10000     # per-member env steps before the first evolution
  n_evo: 5000        # per-member env steps between evolutions
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; about 2% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
  hyperparameters:   # Pendulum has 1 action dim: the paper's target entropy (-20..-10) is for 17+
    actor_lr: {low: 0.0003, high: 0.003, default: 0.001}
    critic_lr: {low: 0.0003, high: 0.003, default: 0.001}
    target_entropy: {low: -3.0, high: -0.5, default: -1.0}
sac:
  horizon: 1
  hidden: [64, 64]
  activation: relu
  batch_size: 256
  buffer_size: 100000
  epochs: 2          # gradient steps per env step (8 transitions per member)
  gamma: 0.98         # Pendulum: a shorter credit horizon learns faster (rl-zoo uses 0.98 for TD3); the paper uses 0.99
  n_step: 3
  tau: 0.05
  warmup_steps: 64   # per-env steps of uniform random actions (512 transitions per member)
train:
  total_env_steps: 40000   # per member
  checkpoint_every: 1000
  threads: 1               # small networks: one thread is fastest (and robust to a busy machine)
