# PBT vs random search on PPO humanoid (docs/results.md, "PBT vs random search: PB2, evaluation
# fitness and schedule replay"): campaign_ppo_humanoid's recipe, budget (512k env steps per
# member), seeds and evaluation; 8 agents per variant. The variants as in comparison_ppo_halfcheetah.yaml.
# ppo_random-s0 and pbrl_p8-s0 are the same configs as campaign_ppo_humanoid's: copy their run
# folders into campaigns/comparison_ppo_humanoid/runs/ to reuse them.
# 29-34 min per 8-member run on this 2-core CPU: about 65 min with --workers 2 reusing the two runs
# (evalfit + pb2, then the replay beside nothing), about 100 min from scratch: reuse them.
#   pbrl campaign protocols/comparison_ppo_humanoid --workers 2 && pbrl report campaigns/comparison_ppo_humanoid
base: ../ppo/humanoid.yaml
overrides: [population.fitness.source=training, train.total_env_steps=512000, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false]
variants:
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: ppo_random, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p8_evalfit, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation]}
  - {name: pbrl_p8_pb2, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation, population.mutation=pb2]}
  - {name: pbrl_p8_replay, runs: 1, replay_of: pbrl_p8}
