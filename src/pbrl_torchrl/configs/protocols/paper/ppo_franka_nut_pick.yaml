# The paper's protocol for PBRL-PPO on Franka nut pick: |P| in {1, 4, 8, 16} with
# S = (8, 2, 1, 1) runs (Shahid et al., CASE 2025, Sect. IV; Tables I-III), at GPU scale:
# MuJoCo Warp physics on CUDA (env.physics=warp, env.device=cuda; pip install -e .[warp]).
# |P| = 1 x 8 runs is the baseline: 8 independent seeds with the baseline hyperparameters, trained
# as one vectorized population with evolution off. random_p8 is random search: 8 prior draws, no
# evolution (what `pbrl report` compares PBRL against besides the baseline).
# Fitness as in the paper (Algorithm 1): the mean return of training episodes.
# Table III: Franka Nut Pick evolves from N_start 2e5 every N_evo 1e5 steps.
# Table I: 8 epochs (the recipe trains 4).
#   pbrl campaign protocols/paper/ppo_franka_nut_pick --launcher slurm --dry-run   (docs/cluster.md)
base: ../../ppo/franka_nut_pick.yaml
overrides: [population.fitness.source=training, env.device=cuda, env.physics=warp, population.n_start=200000, population.n_evo=100000, ppo.epochs=8]
launcher: {cpus_per_rank: 8, gpus_per_rank: 1, mem_gb: 64, time_min: 240}
variants:
  - {name: ppo_baseline, runs: 1, overrides: [population.size=8, population.evolve=false]}
  - {name: ppo_random_p8, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: pbrl_p16, runs: 1, overrides: [population.size=16]}
