# Does ranking from half the budget, which kept humanoid's best members
# (followup_ppo_humanoid_evalfit_late), cost anything where the early rankings were right?
# comparison_sac_halfcheetah's recipe, budget, seed and evaluation; its pbrl_p8_evalfit variant with
# population.n_start=0.5 (5 evolutions instead of 8). One run of 8 members, about 20-30 min on this
# 2-core CPU. Compare with the comparison's random search:
#   pbrl campaign protocols/followup_sac_halfcheetah_evalfit_late
#   pbrl report campaigns/comparison_sac_halfcheetah campaigns/followup_sac_halfcheetah_evalfit_late --out DIR
base: ../sac/halfcheetah_cpu.yaml
overrides: [population.fitness.source=training]
variants:
  - {name: pbrl_p8_evalfit_late, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation, population.n_start=0.5]}
