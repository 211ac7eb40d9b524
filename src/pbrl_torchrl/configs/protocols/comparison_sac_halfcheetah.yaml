# PBT vs random search on SAC halfcheetah (docs/results.md, "PBT vs random search: PB2, evaluation
# fitness and schedule replay"): campaign_sac_halfcheetah's recipe, budget (50k env steps per
# member), seeds and evaluation; 8 agents per variant. The variants as in comparison_ppo_halfcheetah.yaml.
# sac_random-s0 (followup_sac_halfcheetah_random) and pbrl_p8-s0 (campaign_sac_halfcheetah) are the
# same configs: copy their run folders into campaigns/comparison_sac_halfcheetah/runs/ to reuse them.
# 15-20 min per 8-member run on this 2-core CPU: about 55-60 min with --workers 2 from scratch
# (3 rounds), about 40 min reusing the two runs.
#   pbrl campaign protocols/comparison_sac_halfcheetah --workers 2 && pbrl report campaigns/comparison_sac_halfcheetah
base: ../sac/halfcheetah_cpu.yaml
overrides: [population.fitness.source=training]
variants:
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: sac_random, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p8_evalfit, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation]}
  - {name: pbrl_p8_pb2, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation, population.mutation=pb2]}
  - {name: pbrl_p8_replay, runs: 1, replay_of: pbrl_p8}
