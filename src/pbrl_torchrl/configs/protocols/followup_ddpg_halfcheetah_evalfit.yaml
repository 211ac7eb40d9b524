# Follow-up to campaign_ddpg_halfcheetah and followup_ddpg_halfcheetah_p8 (docs/results.md): at
# seed 0 the |P| = 8 population replaced random search's best member, the one with the largest
# exploration floor (sigma_min), because fitness was the return of noisy *training* episodes.
# Here fitness comes from 4 deterministic episodes per member at each evolution
# (population.fitness.source=evaluation); everything else is the campaign's pbrl_p4 and pbrl_p8
# (same recipe, budget, seeds, schedule and final evaluation), so the two campaigns compare
# variant by variant.
#   pbrl campaign protocols/followup_ddpg_halfcheetah_evalfit --workers 2
base: ../ddpg/halfcheetah_cpu.yaml
overrides: [population.fitness.source=evaluation, population.fitness.episodes=4]
variants:
  - {name: pbrl_p4_evalfit, runs: 2, overrides: [population.size=4]}
  - {name: pbrl_p8_evalfit, runs: 1, overrides: [population.size=8]}
  - {name: pbrl_p8_evalfit_rerun, runs: 1, overrides: [population.size=8, seed=1000]}
