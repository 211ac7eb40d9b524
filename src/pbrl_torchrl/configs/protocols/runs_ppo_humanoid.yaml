# What a user gets at equal compute, counted in runs (docs/results.md, "PBT against what a user would
# run instead"): comparison_ppo_humanoid's recipe, budget (512k env steps per member) and evaluation,
# the package's defaults, 2 independent seeds. The variants as in runs_ppo_halfcheetah.yaml.
# Measured with --workers 2 on a 2-core x86_64 CPU: 20 min per random-search run, 43 min per PBT run
# (its evaluation fitness), 9 runs in all: about 3 hours.
#   pbrl campaign protocols/runs_ppo_humanoid --workers 2 && pbrl report campaigns/runs_ppo_humanoid
base: ../ppo/humanoid.yaml
overrides: [train.total_env_steps=512000, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false,
            population.size=8]
variants:
  - {name: ppo_random, runs: 2, overrides: [population.evolve=false, population.init=sample]}
  - {name: pbrl_p8, runs: 2}
  - {name: pbrl_p8_selection, runs: 1, overrides: [population.mutation=none]}
  - {name: pbrl_p8_mf, runs: 2, overrides: ["population.subpopulations.frequencies=[1,4]"]}
  - {name: ppo_halving, runs: 2, successive_halving: {eta: 2, rungs: 3}}
