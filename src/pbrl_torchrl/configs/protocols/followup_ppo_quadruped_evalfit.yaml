# Follow-up to campaign_ppo_quadruped (docs/results.md): there PBT drove actor_variance to the floor
# of its range in every member, which doubled the *training* return (played with that noise) but
# left the deterministic score where the baselines were (P = 0.42-0.53). Here fitness comes from
# 4 deterministic episodes per member at each evolution (population.fitness.source=evaluation);
# everything else is the campaign's pbrl_p4 and pbrl_p8 (same recipe, budget, seeds, schedule and
# final evaluation), so the two campaigns compare variant by variant.
#   pbrl campaign protocols/followup_ppo_quadruped_evalfit --workers 2
base: ../ppo/quadruped_terrain_cpu.yaml
overrides: [train.total_env_steps=655360, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false,
            population.fitness.source=evaluation, population.fitness.episodes=4]
variants:
  - {name: pbrl_p8_evalfit, runs: 1, overrides: [population.size=8]}
  - {name: pbrl_p4_evalfit, runs: 2, overrides: [population.size=4]}
