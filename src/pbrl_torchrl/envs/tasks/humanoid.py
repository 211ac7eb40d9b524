"""Humanoid, numerically identical to gymnasium's Humanoid-v5 (same XML, defaults, terms, noise).

Reward terms are named functions (:mod:`~pbrl_torchrl.envs.tasks.reward_terms`) whose weights are
gymnasium's own keyword arguments (``forward_reward_weight``, ``ctrl_cost_weight``, ...; 0 = off).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import torch

from pbrl_torchrl.envs.engine import State, Task, task_env_factory
from pbrl_torchrl.envs.engine.task import ActionMode
from pbrl_torchrl.envs.registry import register_env
from pbrl_torchrl.envs.tasks.assets import gymnasium_asset
from pbrl_torchrl.envs.tasks.reward_terms import RewardTerms


@dataclass(frozen=True)
class HumanoidStep:
    x_velocity: torch.Tensor  # of the centre of mass
    healthy: torch.Tensor
    ctrl: torch.Tensor  # gymnasium's control cost reads data.ctrl, not the action
    cfrc_ext: torch.Tensor


def forward(c: HumanoidStep) -> torch.Tensor:
    return c.x_velocity


def survive(c: HumanoidStep) -> torch.Tensor:
    return c.healthy.to(torch.float64)


def ctrl(c: HumanoidStep) -> torch.Tensor:
    return c.ctrl.square().sum(1)


def contact(c: HumanoidStep) -> torch.Tensor:
    return c.cfrc_ext.square().sum((1, 2))


HUMANOID_TERMS = {"forward": forward, "survive": survive, "ctrl": ctrl, "contact": contact}


@dataclass
class HumanoidTask(Task):
    """Fields mirror gymnasium's ``HumanoidEnv`` v5 keyword arguments and defaults."""

    xml_file: str = field(default_factory=lambda: gymnasium_asset("humanoid.xml"))
    frame_skip: int = 5
    max_episode_steps: int = 1000
    action_mode: ActionMode = "ctrlrange"
    forward_reward_weight: float = 1.25
    ctrl_cost_weight: float = 0.1
    contact_cost_weight: float = 5e-7
    contact_cost_range: tuple[float, float] = (-math.inf, 10.0)
    healthy_reward: float = 5.0
    terminate_when_unhealthy: bool = True
    healthy_z_range: tuple[float, float] = (1.0, 2.0)
    reset_noise_scale: float = 1e-2
    exclude_current_positions_from_observation: bool = True
    include_cinert_in_observation: bool = True
    include_cvel_in_observation: bool = True
    include_qfrc_actuator_in_observation: bool = True
    include_cfrc_ext_in_observation: bool = True

    data_fields = ("xipos", "cinert", "cvel", "qfrc_actuator", "cfrc_ext")
    reward_terms = tuple(HUMANOID_TERMS)

    def __post_init__(self) -> None:
        weights = {
            "forward": self.forward_reward_weight,
            "survive": self.healthy_reward,
            "ctrl": -self.ctrl_cost_weight,
            "contact": -self.contact_cost_weight,
        }
        lo, hi = self.contact_cost_range  # gymnasium clips the weighted contact cost; the term is its negative
        self.rewards = RewardTerms(HUMANOID_TERMS, weights, split_costs=True, clip={"contact": (-hi, -lo)})

    def model_source(self) -> str:
        return self.xml_file

    def setup(self, model: mujoco.MjModel, device: torch.device) -> None:
        super().setup(model, device)
        self._mass = torch.as_tensor(model.body_mass.copy(), dtype=torch.float64, device=device)
        self._mass_total = self._mass.sum()

    def _mass_center_xy(self, s: State) -> torch.Tensor:
        # gymnasium: (body_mass . xipos) / sum(body_mass), from data "before"/"after" the step
        return (torch.matmul(self._mass, s["xipos"]) / self._mass_total)[:, :2]

    def _healthy(self, s: State) -> torch.Tensor:
        z, (lo, hi) = s["qpos"][:, 2], self.healthy_z_range
        return (lo < z) & (z < hi)

    def pre_step(self, s: State) -> torch.Tensor:
        return self._mass_center_xy(s)

    def observation(self, s: State) -> torch.Tensor:
        parts = [s["qpos"][:, 2:] if self.exclude_current_positions_from_observation else s["qpos"], s["qvel"]]
        if self.include_cinert_in_observation:
            parts.append(s["cinert"][:, 1:].flatten(1))
        if self.include_cvel_in_observation:
            parts.append(s["cvel"][:, 1:].flatten(1))
        if self.include_qfrc_actuator_in_observation:
            parts.append(s["qfrc_actuator"][:, 6:])
        if self.include_cfrc_ext_in_observation:
            parts.append(s["cfrc_ext"][:, 1:].flatten(1))
        return torch.cat(parts, dim=1)

    def reward(self, s: State, pre: torch.Tensor, action: torch.Tensor, dt: float):
        step = HumanoidStep(
            x_velocity=((self._mass_center_xy(s) - pre) / dt)[:, 0],
            healthy=self._healthy(s),
            ctrl=s["ctrl"],
            cfrc_ext=s["cfrc_ext"],
        )
        return self.rewards(step, like=step.x_velocity)

    def terminated(self, s: State) -> torch.Tensor:
        if not self.terminate_when_unhealthy:
            return super().terminated(s)
        return ~self._healthy(s)

    def reset_state(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        def uniform(size: int) -> torch.Tensor:
            u = torch.rand(n, size, generator=generator, dtype=torch.float64, device=self.init_qpos.device)
            return (2 * u - 1) * self.reset_noise_scale

        return self.init_qpos + uniform(self.init_qpos.numel()), self.init_qvel + uniform(self.init_qvel.numel())


make_humanoid = register_env("humanoid")(task_env_factory(HumanoidTask))
