# PBRL-PPO on the DeepMind Control Suite's cheetah-run (dm_control through TorchRL's DMControlEnv,
# see docs/dmc.md), laptop-CPU-sized: 4 members x 4 envs, small networks, one torch thread.
# Episodes are 1000 steps (dm_control's time limit, a truncation); rewards are in [0, 1] per step.
name: dmc_cheetah_run_pbrl_ppo
seed: 0
algorithm: ppo
env:
  name: dmc:cheetah-run
  envs_per_member: 4
population:
  size: 4
  evolve: true
  n_start: 100000    # per-member env steps before the first evolution (100 episodes per member)
  n_evo: 50000       # per-member env steps between evolutions
  fitness: {source: evaluation, episodes: 4}  # deterministic episodes per member per evolution; about 3.5% of the training between evolutions (docs/benchmarks.md, 'Fitness from deterministic episodes: the cost per recipe')
  mutation: perturb
ppo:
  horizon: 256       # 4 envs x 256 steps = 1024 frames per member per iteration
  hidden: [128, 128]
  epochs: 5
  minibatch_size: 256
train:
  total_env_steps: 250000   # per member
  threads: 1                # small networks: one thread is fastest (and robust to a busy machine)
