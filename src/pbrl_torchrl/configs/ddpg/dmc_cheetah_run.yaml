# PBRL-DDPG (mixed exploration, double Q) on the DeepMind Control Suite's cheetah-run (dm_control
# through TorchRL's DMControlEnv, see docs/dmc.md), laptop-CPU-sized: 4 members x 4 envs, small
# networks and batch, a 1e5 buffer per member, one torch thread. Episodes are 1000 steps.
name: dmc_cheetah_run_pbrl_ddpg
seed: 0
algorithm: ddpg
env:
  name: dmc:cheetah-run
  envs_per_member: 4
population:
  size: 4
  evolve: true
  n_start: 40000     # per-member env steps before the first evolution (40 episodes per member)
  n_evo: 20000       # per-member env steps between evolutions
  fitness: {source: evaluation, episodes: 1}  # deterministic episodes per member per evolution; about 4% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
  hyperparameters:
    actor_lr: {low: 0.0001, high: 0.001, default: 0.0003}
    critic_lr: {low: 0.0001, high: 0.001, default: 0.0003}
    # sigma_min / sigma_max: the paper's ranges (0.01..0.1, 0.5..1)
ddpg:
  horizon: 1
  hidden: [128, 128]  # small: on a CPU the gradient steps take most of the time
  activation: relu
  batch_size: 256
  buffer_size: 100000  # the whole run's transitions per member
  epochs: 2          # gradient steps per env step (4 transitions per member)
  n_step: 3
  tau: 0.01
  warmup_steps: 1000 # per-env steps of uniform random actions (one episode per env)
  double_q: true
  target_policy_smoothing: false
train:
  total_env_steps: 100000   # per member
  checkpoint_every: 5000
  threads: 1                # small networks: one thread is fastest (and robust to a busy machine)
