# A second seed for SAC halfcheetah's late-ranking cell (docs/results.md, "PBT vs random search"):
# random search and ranking from half the budget at seeds 0 and 1000. Seed 0 of both is in
# comparison_sac_halfcheetah and followup_sac_halfcheetah_evalfit_late: copy their run folders into
# campaigns/followup_sac_halfcheetah_seed1/runs/ to reuse them. About 15-20 min per new run on this
# 2-core CPU, 2 to train:
#   pbrl campaign protocols/followup_sac_halfcheetah_seed1 --workers 2 && pbrl report campaigns/followup_sac_halfcheetah_seed1
base: ../sac/halfcheetah_cpu.yaml
overrides: [population.fitness.source=training]
variants:
  - {name: sac_random, runs: 2, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p8_evalfit_late, runs: 2, overrides: [population.size=8, population.fitness.source=evaluation, population.n_start=0.5]}
