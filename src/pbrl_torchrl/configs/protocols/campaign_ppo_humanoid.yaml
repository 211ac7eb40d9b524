# PBRL-PPO vs its baselines on the batched engine's humanoid (configs/ppo/humanoid.yaml: 64 envs
# per member, horizon 16, [256, 128, 64] ELU, the paper's fixed-variance Gaussian), CPU scale:
# 512,000 env steps per member (500 iterations), 9 evolutions for every PBRL variant (n_start
# 20%, n_evo 10%). The paper trains 1e8+ steps on a GPU; this is the start of its learning curve.
# 8 agents per variant: the paper's baseline (8 seeds at the defaults, no PBT), random search
# (pbrl_p8's prior draws and initial weights, no PBT), |P| = 4 (x2) and |P| = 8. About 100 min of
# one core per variant set (2 x 50 min with --workers 2) on a 2-core CPU.
#   pbrl campaign protocols/campaign_ppo_humanoid --workers 2 && pbrl report campaigns/campaign_ppo_humanoid
# Fitness from training episodes (population.fitness.source=training), as the results in docs/results.md were
# measured; drop that override for the package's default, ranking by deterministic episodes.
base: ../ppo/humanoid.yaml
overrides: [population.fitness.source=training, train.total_env_steps=512000, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false]
variants:
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: ppo_baseline, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=default]}
  - {name: ppo_random, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
