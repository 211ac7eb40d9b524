# Follow-up to runs_sac_halfcheetah (docs/results.md, "Why PBT loses on SAC halfcheetah"): random
# search's best draw died out in the default PBT run at 4 of 5 seeds, between 25k and 35k of 50k
# steps, after ranking from 20% of the budget. This variant ranks from 50% instead: does the later
# first ranking keep that draw, counted in runs? The default PBT's recipe and budget otherwise, seeds
# 0-4000 (the same draws as runs_sac_halfcheetah's five seeds). 15-20 min per run on a 2-core x86_64
# CPU: about 45 min with --workers 2.
#   pbrl campaign protocols/runs_sac_halfcheetah_late --workers 2
#   pbrl report campaigns/runs_sac_halfcheetah campaigns/runs_sac_halfcheetah_late --out reports/sac_late
base: ../sac/halfcheetah_cpu.yaml
overrides: [population.size=8]
variants:
  - {name: pbrl_p8_late, runs: 5, overrides: [population.n_start=0.5]}
