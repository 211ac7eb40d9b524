# Follow-up to runs_ppo_humanoid (docs/results.md, "Counted in runs: PPO on humanoid"): at seed 0 the
# default PBT run let random search's best draw (5667 alone) die out at 205k of 512k steps and
# delivered 2629. This variant ranks from 50% of the budget instead of 20%: does the later first
# ranking keep that draw, counted in runs? The default PBT's recipe and budget otherwise, seeds 0
# and 1000 (the same draws as runs_ppo_humanoid's). About 45 min per run on a 2-core x86_64 CPU.
#   pbrl campaign protocols/runs_ppo_humanoid_late --workers 2
#   pbrl report campaigns/runs_ppo_humanoid campaigns/runs_ppo_humanoid_late --out reports/humanoid_late
base: ../ppo/humanoid.yaml
overrides: [train.total_env_steps=512000, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false,
            population.size=8]
variants:
  - {name: pbrl_p8_late, runs: 2, overrides: [population.n_start=0.5]}
