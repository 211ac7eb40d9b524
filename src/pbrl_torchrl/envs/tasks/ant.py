"""Ant, numerically identical to gymnasium's Ant-v5 (same XML, defaults, terms, noise).

Reward terms are named functions (:mod:`~pbrl_torchrl.envs.tasks.reward_terms`) whose weights are
gymnasium's own keyword arguments (``forward_reward_weight``, ``ctrl_cost_weight``, ...; 0 = off).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import torch

from pbrl_torchrl.envs.engine import State, Task, task_env_factory
from pbrl_torchrl.envs.engine.task import ActionMode
from pbrl_torchrl.envs.registry import register_env
from pbrl_torchrl.envs.tasks.assets import gymnasium_asset
from pbrl_torchrl.envs.tasks.reward_terms import RewardTerms


@dataclass(frozen=True)
class AntStep:
    x_velocity: torch.Tensor  # of the main body
    healthy: torch.Tensor
    action: torch.Tensor
    contact_forces: torch.Tensor  # clipped cfrc_ext


def forward(c: AntStep) -> torch.Tensor:
    return c.x_velocity


def ctrl(c: AntStep) -> torch.Tensor:
    return c.action.square().sum(1)


def contact(c: AntStep) -> torch.Tensor:
    return c.contact_forces.square().sum((1, 2))


def survive(c: AntStep) -> torch.Tensor:
    return c.healthy.to(torch.float64)


ANT_TERMS = {"forward": forward, "ctrl": ctrl, "contact": contact, "survive": survive}


@dataclass
class AntTask(Task):
    """Fields mirror gymnasium's ``AntEnv`` v5 keyword arguments and defaults."""

    xml_file: str = field(default_factory=lambda: gymnasium_asset("ant.xml"))
    frame_skip: int = 5
    max_episode_steps: int = 1000
    action_mode: ActionMode = "ctrlrange"
    forward_reward_weight: float = 1.0
    ctrl_cost_weight: float = 0.5
    contact_cost_weight: float = 5e-4
    healthy_reward: float = 1.0
    main_body: int | str = 1
    terminate_when_unhealthy: bool = True
    healthy_z_range: tuple[float, float] = (0.2, 1.0)
    contact_force_range: tuple[float, float] = (-1.0, 1.0)
    reset_noise_scale: float = 0.1
    exclude_current_positions_from_observation: bool = True
    include_cfrc_ext_in_observation: bool = True

    data_fields = ("xpos", "cfrc_ext")
    reward_terms = tuple(ANT_TERMS)

    def __post_init__(self) -> None:
        weights = {
            "forward": self.forward_reward_weight,
            "ctrl": -self.ctrl_cost_weight,
            "contact": -self.contact_cost_weight,
            "survive": self.healthy_reward,
        }
        self.rewards = RewardTerms(ANT_TERMS, weights, split_costs=True)  # gymnasium: rewards - costs

    def model_source(self) -> str:
        return self.xml_file

    def setup(self, model: mujoco.MjModel, device: torch.device) -> None:
        super().setup(model, device)
        self._body = model.body(self.main_body).id

    def _healthy(self, s: State) -> torch.Tensor:
        finite = torch.isfinite(s["qpos"]).all(1) & torch.isfinite(s["qvel"]).all(1)
        z, (lo, hi) = s["qpos"][:, 2], self.healthy_z_range
        return finite & (lo <= z) & (z <= hi)

    def _contact_forces(self, s: State) -> torch.Tensor:
        return s["cfrc_ext"].clamp(*self.contact_force_range)

    def pre_step(self, s: State) -> torch.Tensor:
        return s["xpos"][:, self._body, :2].clone()

    def observation(self, s: State) -> torch.Tensor:
        parts = [s["qpos"][:, 2:] if self.exclude_current_positions_from_observation else s["qpos"], s["qvel"]]
        if self.include_cfrc_ext_in_observation:
            parts.append(self._contact_forces(s)[:, 1:].flatten(1))
        return torch.cat(parts, dim=1)

    def reward(self, s: State, pre: torch.Tensor, action: torch.Tensor, dt: float):
        step = AntStep(
            x_velocity=(s["xpos"][:, self._body, 0] - pre[:, 0]) / dt,
            healthy=self._healthy(s),
            action=action,
            contact_forces=self._contact_forces(s),
        )
        return self.rewards(step, like=step.x_velocity)

    def terminated(self, s: State) -> torch.Tensor:
        if not self.terminate_when_unhealthy:
            return super().terminated(s)
        return ~self._healthy(s)

    def reset_state(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        dev, scale = self.init_qpos.device, self.reset_noise_scale
        u = torch.rand(n, self.init_qpos.numel(), generator=generator, dtype=torch.float64, device=dev)
        g = torch.randn(n, self.init_qvel.numel(), generator=generator, dtype=torch.float64, device=dev)
        return self.init_qpos + (2 * u - 1) * scale, self.init_qvel + scale * g


make_ant = register_env("ant")(task_env_factory(AntTask))
