"""The PBT hook on TorchRL's own ``Trainer``: the population stepper does the per-member update,
``PopulationTrainer.register`` adds the exploit-and-explore step.

    python examples/torchrl_trainer.py --steps 20000
"""

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.trainers import Trainer

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.objectives.ppo import PopulationPPO, PopulationPPOStepper, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import DexPBTMutation, PopulationTrainer

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=40_000, help="env steps per member")
args = parser.parse_args()

n, envs, horizon = 4, 8, 64
env = make_env("gym:Pendulum-v1", num_envs=n * envs, seed=1)
space = ppo_hyperparameter_space()
settings = PPOSettings(hidden=[64, 64], gamma=0.9, reward_scale=0.1)
hp = space.sample(n, torch.Generator().manual_seed(1))
ppo = PopulationPPO(AlgorithmSpec.from_env(env, n, settings, hyperparameters=hp))  # sizes from the env
frames = n * envs * horizon
total = frames * max(1, args.steps // (envs * horizon))
collector = Collector(
    env, ppo.policy(), frames_per_batch=frames, total_frames=total, auto_register_policy_transforms=False
)
trainer = Trainer(
    collector=collector,
    total_frames=total,
    frame_skip=1,
    optim_steps_per_batch=1,
    loss_module=ppo.loss,
    optimization_stepper=PopulationPPOStepper(ppo),
    progress_bar=False,
)
pbt = PopulationTrainer(ppo, space, DexPBTMutation(), n_start=10_000, n_evo=5_000, seed=1)
pbt.register(trainer)
trainer.train()
collector.shutdown()
print(f"{pbt.iteration} iterations, {pbt.num_evolutions} evolutions, fitness {pbt.fitness.fitness().tolist()}")
