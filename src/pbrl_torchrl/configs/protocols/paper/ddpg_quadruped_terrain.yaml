# The paper's protocol for PBRL-DDPG on quadruped rough terrain (the paper's Anymal Terrain, on a Go1): |P| in {1, 4, 8} with
# S = (8, 2, 1) runs (Shahid et al., CASE 2025, Sect. IV; Tables I-III), at GPU scale:
# MuJoCo Warp physics on CUDA (env.physics=warp, env.device=cuda; pip install -e .[warp]).
# |P| = 1 x 8 runs is the baseline: 8 independent seeds with the baseline hyperparameters, trained
# as one vectorized population with evolution off. random_p8 is random search: 8 prior draws, no
# evolution (what `pbrl report` compares PBRL against besides the baseline).
# Fitness as in the paper (Algorithm 1): the mean return of training episodes.
# |P| = 16 is not in the paper for SAC and DDPG (replay memory; Sect. IV-B).
#   pbrl campaign protocols/paper/ddpg_quadruped_terrain --launcher slurm --dry-run   (docs/cluster.md)
base: ../../ddpg/quadruped_terrain.yaml
overrides: [population.fitness.source=training, env.device=cuda, env.physics=warp]
launcher: {cpus_per_rank: 8, gpus_per_rank: 1, mem_gb: 64, time_min: 240}
variants:
  - {name: ddpg_baseline, runs: 1, overrides: [population.size=8, population.evolve=false]}
  - {name: ddpg_random_p8, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
