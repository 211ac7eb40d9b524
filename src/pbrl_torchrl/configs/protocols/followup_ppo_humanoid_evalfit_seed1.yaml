# A second seed for the default's humanoid cell (docs/results.md, "PBT vs random search"): the
# comparison's pbrl_p8_evalfit (ranking by deterministic episodes from 20% of the budget) at seeds
# 0 and 1000. Seed 0 is comparison_ppo_humanoid's run: copy its folder into
# campaigns/followup_ppo_humanoid_evalfit_seed1/runs/ to reuse it. Random search at both seeds is in
# followup_ppo_humanoid_seed1. About 25 min for the new run on this 2-core CPU:
#   pbrl campaign protocols/followup_ppo_humanoid_evalfit_seed1
#   pbrl report campaigns/followup_ppo_humanoid_seed1 campaigns/followup_ppo_humanoid_evalfit_seed1 --out DIR
base: ../ppo/humanoid.yaml
overrides: [population.fitness.source=training, train.total_env_steps=512000, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false]
variants:
  - {name: pbrl_p8_evalfit, runs: 2, overrides: [population.size=8, population.fitness.source=evaluation]}
