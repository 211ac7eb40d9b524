"""PBT over your own actor-critic and your own search space: clip_epsilon and gamma tuned per
member beside PPO's KL threshold (which sets each member's learning rate), ranked by
deterministic evaluation episodes, on a gymnasium task.

python examples/own_networks.py --steps 60000
"""

import argparse

import torch
from torch import nn
from torchrl.collectors import Collector

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.modules.member_policy import member_policy
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import PerturbMutation, PopulationTrainer
from pbrl_torchrl.population.hyperparameters import Hyperparameter, HyperparameterSpace
from pbrl_torchrl.recipes.evaluation import EpisodeFitness

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=60_000, help="env steps per member")
args = parser.parse_args()
torch.set_num_threads(1)


def layer_norm_mlp(inputs: int, outputs: int, width: int = 64) -> nn.Module:
    """Any torch module works; this one is not an MLP the fused loss knows (LayerNorm)."""
    return nn.Sequential(
        nn.Linear(inputs, width),
        nn.LayerNorm(width),
        nn.Tanh(),
        nn.Linear(width, width),
        nn.Tanh(),
        nn.Linear(width, outputs),
    )


n, envs, horizon, episodes = 4, 16, 64, 2
env = make_env("gym:Pendulum-v1", num_envs=n * envs, seed=0)  # member i owns envs [16 i, 16 i + 16)
eval_env = make_env("gym:Pendulum-v1", num_envs=n * episodes, seed=1)
obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.full_action_spec["action"].shape[-1]

# the paper's PPO space plus two settings tuned per member (any of PPOSettings.TUNABLE_SETTINGS)
space = HyperparameterSpace(
    [
        *ppo_hyperparameter_space(),
        Hyperparameter("clip_epsilon", 0.1, 0.3, 0.2),
        Hyperparameter("gamma", 0.85, 0.97, 0.9),
    ]
)
ppo = PopulationPPO(
    AlgorithmSpec.from_env(
        env,
        n,
        PPOSettings(reward_scale=0.1),
        hyperparameters=space.sample(n, torch.Generator().manual_seed(0)),
        space=space,
        actor_network=lambda: layer_norm_mlp(obs_dim, act_dim),  # built once per member, under its seed
        critic_network=lambda: layer_norm_mlp(obs_dim, 1),
    )
)
print(f"update path: {ppo.update_path}; tuned settings: {ppo.tuned}")
pbt = PopulationTrainer(
    ppo,
    space,
    PerturbMutation(0.8, 1.2),
    n_start=args.steps // 3,
    n_evo=args.steps // 6,
    seed=0,
    total_env_steps=args.steps,  # so no exploit puts untrained copies into the final population
    evaluator=EpisodeFitness(ppo, eval_env, episodes),  # rank by deterministic episodes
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
    ppo.update(batch)
    pbt.step(batch)
collector.shutdown()

fitness = pbt.fitness.fitness()
best = int(torch.nan_to_num(fitness, nan=-float("inf")).argmax())
values = {name: round(float(ppo.hyperparameters[name][best]), 4) for name in space.names}
print(f"best member {best}: fitness {fitness[best].item():.1f}; {values}")
episode = make_env("gym:Pendulum-v1", num_envs=1, seed=2).rollout(200, member_policy(ppo, best))
print(f"one more episode of member {best}: return {episode['next', 'reward'].sum().item():.1f}")
