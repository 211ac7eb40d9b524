"""PBRL-PPO with discrete actions: a population on gymnasium's CartPole-v1. The env's Discrete
action space comes through make_env as TorchRL's one-hot spec, and AlgorithmSpec.from_env gives
PPO a categorical policy over logits (kl_threshold and entropy_coeff searched).

python examples/cartpole.py --steps 25000
"""

import argparse

import torch
from torchrl.collectors import Collector

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import PerturbMutation, PopulationTrainer
from pbrl_torchrl.recipes.evaluation import EpisodeFitness

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=25_000, help="env steps per member")
args = parser.parse_args()
torch.set_num_threads(1)

n, envs, horizon, episodes = 4, 8, 64, 2
env = make_env("gym:CartPole-v1", num_envs=n * envs, seed=0)
space = ppo_hyperparameter_space(discrete=True)  # kl_threshold, entropy_coeff: both mutated
hp = space.sample(n, torch.Generator().manual_seed(0))
spec = AlgorithmSpec.from_env(env, n, PPOSettings(hidden=[64, 64], minibatch_size=128), hyperparameters=hp, space=space)
ppo = PopulationPPO(spec)  # spec.discrete_actions is True: one-hot actions, a categorical policy
pbt = PopulationTrainer(
    ppo,
    space,
    PerturbMutation(0.8, 1.2),
    n_start=int(args.steps * 0.3),
    n_evo=int(args.steps * 0.2),
    total_env_steps=args.steps,
    seed=0,
    evaluator=EpisodeFitness(ppo, make_env("gym:CartPole-v1", num_envs=n * episodes, seed=1), episodes),
    on_event=lambda it, steps, text: print(f"[{steps}] {text}"),
)
collector = Collector(
    env,
    ppo.policy(),
    frames_per_batch=n * envs * horizon,
    total_frames=n * args.steps,
    auto_register_policy_transforms=False,
)
for batch in collector:
    metrics = ppo.update(batch)
    pbt.step(batch)
    ended = batch["next", "done"]
    if ended.any():
        print(
            f"steps/member {pbt.env_steps:6d}  training episodes' mean return {batch['next', 'episode_reward'][ended].mean():6.1f}"
        )
collector.shutdown()
print("each member's last evaluation:", [round(f, 1) for f in pbt.fitness.fitness().tolist()])
