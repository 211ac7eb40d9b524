# The paper's protocol for PBRL-PPO on Humanoid: |P| in {1, 4, 8, 16} with S = (8, 2, 1, 1) runs.
# |P| = 1 x 8 runs is the baseline: 8 independent seeds, trained as one vectorized population.
#   pbrl protocol configs/protocols/paper_ppo_humanoid.yaml
# Fitness as in the paper (Algorithm 1): the mean return of training episodes. The package's default,
# deterministic episodes at each evolution (population.fitness.source=evaluation), is a departure from it.
base: ../ppo/humanoid.yaml
overrides: [population.fitness.source=training]
variants:
  - {name: ppo_baseline, runs: 1, overrides: [population.size=8, population.evolve=false]}
  - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: pbrl_p16, runs: 1, overrides: [population.size=16]}
