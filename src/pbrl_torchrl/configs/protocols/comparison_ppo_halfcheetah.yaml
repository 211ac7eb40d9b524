# PBT vs random search on PPO halfcheetah (docs/results.md, "PBT vs random search: PB2, evaluation
# fitness and schedule replay"): campaign_ppo_halfcheetah's recipe, budget, seeds and evaluation; 8
# agents per variant.
#   ppo_random        random search: pbrl_p8's prior draws and initial weights, evolution off
#   pbrl_p8           perturb, ranked by training episodes (the paper's fitness)
#   pbrl_p8_evalfit   perturb, ranked by deterministic episodes (the package's default fitness)
#   pbrl_p8_pb2       PB2 (GP bandit explore), ranked by deterministic episodes
#   pbrl_p8_replay    8 fresh agents on pbrl_p8's best member's hyperparameter schedule, evolution off:
#                     "PBT found a good schedule" apart from "PBT kept lucky weights"
# ppo_random-s0 and pbrl_p8-s0 are the same configs as campaign_ppo_halfcheetah's (same code path):
# copy their run folders into campaigns/comparison_ppo_halfcheetah/runs/ to reuse them (a run with
# evaluation.json is skipped). The replay starts once pbrl_p8 is done.
# About 17 min per 8-member run on this 2-core CPU: about 51 min with --workers 2 from scratch
# (3 rounds: random + p8, evalfit + pb2, replay), about 34 min reusing the two runs.
#   pbrl campaign protocols/comparison_ppo_halfcheetah --workers 2 && pbrl report campaigns/comparison_ppo_halfcheetah
base: ../ppo/halfcheetah.yaml
overrides: [population.fitness.source=training, env.name=halfcheetah, train.total_env_steps=300000, population.n_start=0.2, population.n_evo=0.1,
            train.rollout_view=false, train.checkpoint_every=25]
variants:
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: ppo_random, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p8_evalfit, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation]}
  - {name: pbrl_p8_pb2, runs: 1, overrides: [population.size=8, population.fitness.source=evaluation, population.mutation=pb2]}
  - {name: pbrl_p8_replay, runs: 1, replay_of: pbrl_p8}
