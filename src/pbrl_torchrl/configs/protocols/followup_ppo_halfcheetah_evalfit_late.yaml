# Does ranking from half the budget, which kept humanoid's best members
# (followup_ppo_humanoid_evalfit_late), cost anything where the early rankings were right?
# comparison_ppo_halfcheetah's recipe, budget, seed and evaluation; its pbrl_p8_evalfit variant with
# population.n_start=0.5 (5 evolutions instead of 8). One run of 8 members, about 10 min on this
# 2-core CPU. Compare with the comparison's random search:
#   pbrl campaign protocols/followup_ppo_halfcheetah_evalfit_late
#   pbrl report campaigns/comparison_ppo_halfcheetah campaigns/followup_ppo_halfcheetah_evalfit_late --out DIR
base: ../ppo/halfcheetah.yaml
overrides: [population.fitness.source=training, env.name=halfcheetah, train.total_env_steps=300000, population.n_start=0.2, population.n_evo=0.1,
            train.rollout_view=false, train.checkpoint_every=25]
variants:
  - {name: pbrl_p8_evalfit_late, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation, population.n_start=0.5]}
