# A CPU-sized version of the paper's protocol on Pendulum-v1 (minutes, not hours).
base: ../ppo/pendulum.yaml
overrides: [train.total_env_steps=60000, population.n_start=20000, population.n_evo=10000]
variants:
  - {name: ppo_baseline, runs: 1, overrides: [population.size=4, population.evolve=false]}
  - {name: pbrl_p2, runs: 2, overrides: [population.size=2]}
  - {name: pbrl_p4, runs: 1, overrides: [population.size=4]}
