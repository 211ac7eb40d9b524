# PBT over a long run, where greediness has time to show (docs/results.md, "PBT against what a user
# would run instead"): runs_ppo_halfcheetah at 4x the budget, 1.2M env steps per member, seed 0.
# Random search, the default and pbrl_p8_mf (as in runs_ppo_halfcheetah.yaml). About 22 min per 8-member
# run with one worker beside another job on a 2-core x86_64 CPU: about an hour in all.
#   pbrl campaign protocols/runs_ppo_halfcheetah_long --workers 2 && pbrl report campaigns/runs_ppo_halfcheetah_long
base: ../ppo/halfcheetah.yaml
overrides: [env.name=halfcheetah, train.total_env_steps=1200000, population.n_start=0.2, population.n_evo=0.1,
            train.rollout_view=false, train.checkpoint_every=25, population.size=8]
variants:
  - {name: ppo_random, runs: 1, overrides: [population.evolve=false, population.init=sample]}
  - {name: pbrl_p8, runs: 1}
  - {name: pbrl_p8_mf, runs: 1, overrides: ["population.subpopulations.frequencies=[1,4]"]}
