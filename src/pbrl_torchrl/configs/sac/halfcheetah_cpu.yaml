# PBRL-SAC on the batched engine's halfcheetah (= gymnasium HalfCheetah-v5), CPU-sized: 4 envs per
# member, one gradient step per env step of the population ([128, 128], batch 256). The paper's
# space (Table II) for the learning rates; its target-entropy range (-20..-10) is for 17+ action
# dims, so it is scaled to HalfCheetah's 6 (-dim is the usual default). About 700 env steps/s for
# n = 8 on 2 cores: 50k steps per member take about 10-15 minutes.
name: halfcheetah_cpu_pbrl_sac
seed: 0
algorithm: sac
env:
  name: halfcheetah
  envs_per_member: 4
population:
  size: 8
  evolve: true
  n_start: 0.2        # fractions of train.total_env_steps: 8 evolutions
  n_evo: 0.1
  fitness: {source: evaluation, episodes: 3}  # deterministic episodes per member per evolution; about 4.5% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
  hyperparameters:
    target_entropy: {low: -9.0, high: -3.0, default: -6.0}
sac:
  horizon: 1
  hidden: [128, 128]
  activation: relu
  batch_size: 256
  buffer_size: 100000
  epochs: 1
  gamma: 0.99
  n_step: 3
  tau: 0.02
  warmup_steps: 250   # per-env steps of uniform random actions (1000 transitions per member)
train:
  total_env_steps: 50000    # per member
  checkpoint_every: 1000
  rollout_view: false
  threads: 1
