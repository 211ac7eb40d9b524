# A second seed for the closest humanoid cell (docs/results.md, "PBT vs random search"): random
# search against ranking by deterministic episodes from half the budget
# (followup_ppo_humanoid_evalfit_late), 2 runs of 8 agents each. Seed 0 of both variants is the
# same config as in comparison_ppo_humanoid and followup_ppo_humanoid_evalfit_late: copy their run
# folders into campaigns/followup_ppo_humanoid_seed1/runs/ to reuse them. About 25 min per run
# alone on this 2-core CPU; 2 runs to train with --workers 2.
#   pbrl campaign protocols/followup_ppo_humanoid_seed1 --workers 2 && pbrl report campaigns/followup_ppo_humanoid_seed1
base: ../ppo/humanoid.yaml
overrides: [population.fitness.source=training, train.total_env_steps=512000, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false]
variants:
  - {name: ppo_random, runs: 2, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p8_evalfit_late, runs: 2, overrides: [population.size=8, population.fitness.source=evaluation, population.n_start=0.5]}
