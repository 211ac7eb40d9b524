# Follow-up to campaign_ppo_halfcheetah (docs/results.md): PBT drove every member's actor_variance
# to the prior's lower bound (0.3) within 120k steps. Is PBRL's gain only that choice? This
# baseline trains 8 seeds without PBT at the paper's defaults except actor_variance = 0.3.
# Same budget, seeds and evaluation as the campaign; ppo.fused_update=false reproduces its loss path.
#   pbrl campaign protocols/followup_ppo_halfcheetah_variance --workers 1
# Fitness from training episodes (population.fitness.source=training), as the results in docs/results.md were
# measured; drop that override for the package's default, ranking by deterministic episodes.
base: ../ppo/halfcheetah.yaml
overrides: [population.fitness.source=training, env.name=halfcheetah, train.total_env_steps=300000, population.n_start=0.2, population.n_evo=0.1,
            train.rollout_view=false, train.checkpoint_every=25, ppo.fused_update=false]
variants:
  - {name: ppo_baseline_var0.3, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=default,
      "population.hyperparameters={actor_variance: {low: 0.3, high: 1.0, default: 0.3}}"]}
