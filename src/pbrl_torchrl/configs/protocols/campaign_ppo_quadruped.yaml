# PBRL-PPO vs its baselines on the robot task quadruped_terrain (the paper's ANYmal rough-terrain
# task, CPU-sized: configs/ppo/quadruped_terrain_cpu.yaml), 655,360 env steps per member (160
# iterations of 128 envs x 32 steps), 8 evolutions for every PBRL variant (n_start 20%, n_evo 10%).
# 8 agents per variant: the paper's baseline (8 seeds at the defaults, no PBT), random search
# (pbrl_p8's prior draws and initial weights, no PBT), |P| = 4 (x2) and |P| = 8. pbrl_p8 is listed
# second so that the two long runs start first. About 35 min with --workers 2 on a 2-core CPU.
#   pbrl campaign protocols/campaign_ppo_quadruped --workers 2 && pbrl report campaigns/campaign_ppo_quadruped
# Fitness from training episodes (population.fitness.source=training), as the results in docs/results.md were
# measured; drop that override for the package's default, ranking by deterministic episodes.
base: ../ppo/quadruped_terrain_cpu.yaml
overrides: [population.fitness.source=training, train.total_env_steps=655360, population.n_start=0.2, population.n_evo=0.1, train.rollout_view=false]
variants:
  - {name: ppo_baseline, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=default]}
  - {name: pbrl_p8, runs: 1, overrides: [population.size=8]}
  - {name: ppo_random, runs: 1, overrides: [population.size=8, population.evolve=false, population.init=sample]}
  - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
