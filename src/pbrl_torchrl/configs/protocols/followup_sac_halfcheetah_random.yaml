# Follow-up to campaign_sac_halfcheetah (docs/results.md): the paper's baseline (default learning
# rates 1e-4) scored far below every PBRL variant. Is the gain PBT, or only that PBRL starts from
# prior draws (learning rates up to 1e-3)? This variant is random search: the same prior draws and
# initial weights as pbrl_p8 (seed 0), evolution off. Same budget, seeds and evaluation.
#   pbrl campaign protocols/followup_sac_halfcheetah_random --workers 1
base: ../sac/halfcheetah_cpu.yaml
overrides: []
variants:
  - {name: sac_random, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
