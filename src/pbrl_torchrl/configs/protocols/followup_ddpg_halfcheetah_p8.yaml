# Follow-up to campaign_ddpg_halfcheetah (docs/results.md): there |P| = 8 scored far below
# |P| = 4 x 2 (1232 against 4060) and no better than random search, and by 30k steps every member
# of the |P| = 8 population descended from two early leaders. Two runs to tell the causes apart:
# - pbrl_p8_rerun: pbrl_p8 again at seed 1000 (is one run's outcome just run-to-run spread?);
# - pbrl_p8_late: seed 0, evolution from 40% of the budget instead of 20% (the first at 25k
#   steps instead of 15k, 6 evolutions instead of 8): did early exploitation on noisy training
#   returns collapse the population?
# Same recipe, budget, evaluation and seeds otherwise.
#   pbrl campaign protocols/followup_ddpg_halfcheetah_p8 --workers 2
# Fitness from training episodes (population.fitness.source=training), as the results in docs/results.md were
# measured; drop that override for the package's default, ranking by deterministic episodes.
base: ../ddpg/halfcheetah_cpu.yaml
overrides: [population.fitness.source=training]
variants:
  - {name: pbrl_p8_rerun, runs: 1, overrides: [population.size=8, seed=1000]}
  - {name: pbrl_p8_late, runs: 1, overrides: [population.size=8, population.n_start=0.4]}
