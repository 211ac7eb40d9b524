# Follow-up to comparison_ppo_humanoid (docs/results.md, "PBT vs random search"): with evaluation
# fitness, the members whose low actor variance makes them the best agents at the end (random
# search's 5667 and 3672) were ranked in the bottom quarter and replaced at 205k-256k steps. This
# variant starts ranking at 50% of the budget instead of 20% (5 evolutions instead of 8): does a
# later first ranking keep them? One run of 8 members, about 30 min on this 2-core CPU, idle.
#   pbrl campaign protocols/followup_ppo_humanoid_evalfit_late && pbrl report campaigns/followup_ppo_humanoid_evalfit_late
base: ../ppo/humanoid.yaml
overrides: [population.fitness.source=training, train.total_env_steps=512000, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false]
variants:
  - {name: pbrl_p8_evalfit_late, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation, population.n_start=0.5]}
