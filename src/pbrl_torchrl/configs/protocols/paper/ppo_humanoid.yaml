# The paper's protocol for PBRL-PPO on Humanoid: |P| in {1, 4, 8, 16} with
# S = (8, 2, 1, 1) runs (Shahid et al., CASE 2025, Sect. IV; Tables I-III), at GPU scale:
# MuJoCo Warp physics on CUDA (env.physics=warp, env.device=cuda; pip install -e .[warp]).
# |P| = 1 x 8 runs is the baseline: 8 independent seeds with the baseline hyperparameters, trained
# as one vectorized population with evolution off. random_p8 is random search: 8 prior draws, no
# evolution (what `pbrl report` compares PBRL against besides the baseline).
# Fitness as in the paper (Algorithm 1): the mean return of training episodes.
# configs/ppo/humanoid.yaml is CPU-sized: the overrides set Table I's PBRL column (4096 envs, minibatch
# 8192, MLP [512, 256, 128]), Table III's N_start/N_evo, and 1e8 env steps per member (the budget of the
# SAC/DDPG Humanoid recipes).
#   pbrl campaign protocols/paper/ppo_humanoid --launcher slurm --dry-run   (docs/cluster.md)
base: ../../ppo/humanoid.yaml
overrides: [population.fitness.source=training, env.device=cuda, env.physics=warp, env.envs_per_member=4096, ppo.minibatch_size=8192, 'ppo.hidden=[512,256,128]', population.n_start=10000000, population.n_evo=2000000, train.total_env_steps=100000000]
launcher: {cpus_per_rank: 8, gpus_per_rank: 1, mem_gb: 64, time_min: 240}
variants:
  - {name: ppo_baseline, runs: 1, overrides: [population.size=8, population.evolve=false, env.envs_per_member=16384, ppo.minibatch_size=32768]}  # Table I's PPO column: 16384 envs, batch 32768
  - {name: ppo_random_p8, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: pbrl_p16, runs: 1, overrides: [population.size=16]}
