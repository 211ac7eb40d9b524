# PBRL-SAC vs its baseline on the engine's halfcheetah, CPU scale: 50k env steps per member,
# 8 evolutions for every PBRL variant (n_start 20%, n_evo 10% of the budget). 8 agents per
# variant: the paper's baseline (8 seeds at the default hyperparameters, no PBT), |P| = 4 (x2)
# and |P| = 8. About 30 min with --workers 2 on a 2-core CPU (docs/results.md).
#   pbrl campaign protocols/campaign_sac_halfcheetah --workers 2 && pbrl report campaigns/campaign_sac_halfcheetah
# Fitness from training episodes (population.fitness.source=training), as the results in docs/results.md were
# measured; drop that override for the package's default, ranking by deterministic episodes.
base: ../sac/halfcheetah_cpu.yaml
overrides: [population.fitness.source=training]
variants:
  - {name: sac_baseline, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=default]}
  - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
