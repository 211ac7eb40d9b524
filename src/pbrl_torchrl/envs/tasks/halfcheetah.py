"""HalfCheetah, numerically identical to gymnasium's HalfCheetah-v5 (same XML, defaults, terms, noise).

Reward terms are named functions (:mod:`~pbrl_torchrl.envs.tasks.reward_terms`) whose weights are
gymnasium's own keyword arguments (``forward_reward_weight``, ``ctrl_cost_weight``; 0 = off).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from pbrl_torchrl.envs.engine import State, Task, task_env_factory
from pbrl_torchrl.envs.engine.task import ActionMode
from pbrl_torchrl.envs.registry import register_env
from pbrl_torchrl.envs.tasks.assets import gymnasium_asset
from pbrl_torchrl.envs.tasks.reward_terms import RewardTerms


@dataclass(frozen=True)
class CheetahStep:
    x_velocity: torch.Tensor
    action: torch.Tensor


def forward(c: CheetahStep) -> torch.Tensor:
    return c.x_velocity


def ctrl(c: CheetahStep) -> torch.Tensor:
    return c.action.square().sum(1)


CHEETAH_TERMS = {"forward": forward, "ctrl": ctrl}


@dataclass
class HalfCheetahTask(Task):
    """Fields mirror gymnasium's ``HalfCheetahEnv`` v5 keyword arguments and defaults (never terminates)."""

    xml_file: str = field(default_factory=lambda: gymnasium_asset("half_cheetah.xml"))
    frame_skip: int = 5
    max_episode_steps: int = 1000
    action_mode: ActionMode = "ctrlrange"
    forward_reward_weight: float = 1.0
    ctrl_cost_weight: float = 0.1
    reset_noise_scale: float = 0.1
    exclude_current_positions_from_observation: bool = True

    reward_terms = tuple(CHEETAH_TERMS)

    def __post_init__(self) -> None:
        weights = {"forward": self.forward_reward_weight, "ctrl": -self.ctrl_cost_weight}
        self.rewards = RewardTerms(CHEETAH_TERMS, weights, split_costs=True)  # gymnasium: rewards - costs

    def model_source(self) -> str:
        return self.xml_file

    def pre_step(self, s: State) -> torch.Tensor:
        return s["qpos"][:, 0].clone()

    def observation(self, s: State) -> torch.Tensor:
        qpos = s["qpos"][:, 1:] if self.exclude_current_positions_from_observation else s["qpos"]
        return torch.cat([qpos, s["qvel"]], dim=1)

    def reward(self, s: State, pre: torch.Tensor, action: torch.Tensor, dt: float):
        step = CheetahStep(x_velocity=(s["qpos"][:, 0] - pre) / dt, action=action)
        return self.rewards(step, like=step.x_velocity)

    def reset_state(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        dev, scale = self.init_qpos.device, self.reset_noise_scale
        u = torch.rand(n, self.init_qpos.numel(), generator=generator, dtype=torch.float64, device=dev)
        g = torch.randn(n, self.init_qvel.numel(), generator=generator, dtype=torch.float64, device=dev)
        return self.init_qpos + (2 * u - 1) * scale, self.init_qvel + scale * g


make_halfcheetah = register_env("halfcheetah")(task_env_factory(HalfCheetahTask))
