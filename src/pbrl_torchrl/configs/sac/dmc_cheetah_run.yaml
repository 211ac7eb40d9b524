# PBRL-SAC on the DeepMind Control Suite's cheetah-run (dm_control through TorchRL's DMControlEnv,
# see docs/dmc.md), laptop-CPU-sized: 4 members x 4 envs, small networks and batch, a 1e5 buffer
# per member, one torch thread. Episodes are 1000 steps (dm_control's time limit, a truncation).
name: dmc_cheetah_run_pbrl_sac
seed: 0
algorithm: sac
env:
  name: dmc:cheetah-run
  envs_per_member: 4
population:
  size: 4
  evolve: true
  n_start: 40000     # per-member env steps before the first evolution (40 episodes per member)
  n_evo: 20000       # per-member env steps between evolutions
  fitness: {source: evaluation, episodes: 1}  # deterministic episodes per member per evolution; about 5% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
  hyperparameters:   # cheetah has 6 action dims: the paper's target entropy (-20..-10) is for 17+
    actor_lr: {low: 0.0001, high: 0.001, default: 0.0003}
    critic_lr: {low: 0.0001, high: 0.001, default: 0.0003}
    target_entropy: {low: -9.0, high: -3.0, default: -6.0}
sac:
  horizon: 1
  hidden: [128, 128]  # small: on a CPU the gradient steps take most of the time
  activation: relu
  batch_size: 256
  buffer_size: 100000  # the whole run's transitions per member
  epochs: 2          # gradient steps per env step (4 transitions per member)
  n_step: 3
  tau: 0.01
  warmup_steps: 1000 # per-env steps of uniform random actions (one episode per env)
train:
  total_env_steps: 100000   # per member
  checkpoint_every: 5000
  threads: 1                # small networks: one thread is fastest (and robust to a busy machine)
