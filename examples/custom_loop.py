"""A hand-written PBRL-PPO loop from the package's building blocks (the README example).

python examples/custom_loop.py --steps 20000
"""

import argparse

import torch
from torchrl.collectors import Collector

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import PerturbMutation, PopulationTrainer

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=60_000, help="env steps per member")
args = parser.parse_args()

n, envs, horizon = 4, 16, 64
env = make_env("gym:Pendulum-v1", num_envs=n * envs, seed=0)  # member i owns envs [16 i, 16 i + 16)
space = ppo_hyperparameter_space()  # KL threshold, entropy coefficient, actor variance
settings = PPOSettings(hidden=[64, 64], gamma=0.9, reward_scale=0.1)
hp = space.sample(n, torch.Generator().manual_seed(0))
ppo = PopulationPPO(AlgorithmSpec.from_env(env, n, settings, hyperparameters=hp))  # sizes from the env
pbt = PopulationTrainer(
    ppo,
    space,
    PerturbMutation(0.8, 1.2),
    n_start=20_000,
    n_evo=10_000,
    total_env_steps=args.steps,  # no exploit whose children could not train before the end
    seed=0,
    on_event=lambda it, steps, text: print(f"[{steps}] {text}"),
)
collector = Collector(
    env,
    ppo.policy(),
    frames_per_batch=n * envs * horizon,
    total_frames=n * args.steps,
    auto_register_policy_transforms=False,
)
for batch in collector:  # batch: [n * envs, horizon]
    metrics = ppo.update(batch)  # one PPO iteration for every member, each on its own data
    pbt.step(batch)  # count steps, score episodes, exploit + explore when due
    print(
        f"steps/member {pbt.env_steps:6d}  fitness {[round(f, 1) for f in pbt.fitness.fitness().tolist()]}  lr {metrics['lr'].tolist()}"
    )
collector.shutdown()
print(pbt.lineage.to_dataframe())
