# PBRL-PPO vs its baselines on the engine's halfcheetah, CPU scale: 300k env steps per member,
# every PBRL variant sees 8 evolutions (n_start 20%, n_evo 10% of the budget). 8 agents per variant.
# Two baselines without PBT: the paper's (default hyperparameters) and "random" (the same prior
# draws and seeds as pbrl_p8, evolution off: what PBT adds over random search). The three mutation
# schemes at |P| = 8. About 45 min with --workers 2 on a 2-core CPU (docs/results.md).
#   pbrl campaign protocols/campaign_ppo_halfcheetah --workers 2 && pbrl report campaigns/campaign_ppo_halfcheetah
# Fitness from training episodes (population.fitness.source=training), as the results in docs/results.md were
# measured; drop that override for the package's default, ranking by deterministic episodes.
base: ../ppo/halfcheetah.yaml
overrides: [population.fitness.source=training, env.name=halfcheetah, train.total_env_steps=300000, population.n_start=0.2, population.n_evo=0.1,
            train.rollout_view=false, train.checkpoint_every=25]
variants:
  - {name: ppo_baseline, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=default]}
  - {name: ppo_random, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: pbrl_p8_resample, runs: 1, overrides: [population.size=8, population.mutation=resample]}
  - {name: pbrl_p8_dexpbt, runs: 1, overrides: [population.size=8, population.mutation=dexpbt]}
