# Follow-up to campaign_sac_halfcheetah (docs/results.md): the paper's baseline (default learning
# rates 1e-4) scored far below every PBRL variant. Is the gain PBT, or only that PBRL starts from
# prior draws (learning rates up to 1e-3)? This variant is random search: the same prior draws and
# initial weights as pbrl_p8 (seed 0), evolution off. Same budget, seeds and evaluation.
#   pbrl campaign protocols/followup_sac_halfcheetah_random --workers 1
# Fitness from training episodes (population.fitness.source=training), as the results in docs/results.md were
# measured; drop that override for the package's default, ranking by deterministic episodes.
base: ../sac/halfcheetah_cpu.yaml
overrides: [population.fitness.source=training]
variants:
  - {name: sac_random, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
