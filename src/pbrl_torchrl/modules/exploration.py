"""Exploration for off-policy populations: mixed Gaussian noise and uniform warm-up actions.

Mixed exploration (Li et al., ICML 2023, as used by PBRL-DDPG): within member ``m``'s ``N`` envs,
env ``i`` (0-based) adds ``N(0, sigma_i^2)`` noise with

    sigma_i = sigma_min[m] + i / (N - 1) * (sigma_max[m] - sigma_min[m])

(``torch.linspace(sigma_min, sigma_max, N)``, as in the paper's released code; ``N = 1`` gives
``sigma_min``). The bounds are read from the population's hyperparameter TensorDict at every call,
so a mutation (or an exploit) takes effect on the very next env step.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pbrl_torchrl.population.layout import by_member


def mixed_sigmas(sigma_min: torch.Tensor, sigma_max: torch.Tensor, envs_per_member: int) -> torch.Tensor:
    """Per-env noise scales ``[n, N]`` from per-member bounds ``[n]`` (linspace per member)."""
    sigma_min = torch.as_tensor(sigma_min).reshape(-1, 1)
    sigma_max = torch.as_tensor(sigma_max).reshape(-1, 1)
    if envs_per_member == 1:
        return sigma_min.clone()
    frac = torch.arange(envs_per_member, dtype=sigma_min.dtype, device=sigma_min.device) / (envs_per_member - 1)
    return sigma_min + frac * (sigma_max - sigma_min)


def uniform_actions(
    shape: tuple[int, ...],
    low: float = -1.0,
    high: float = 1.0,
    *,
    generator: torch.Generator | None = None,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Uniform random actions in ``[low, high]`` (the warm-up policy)."""
    u = torch.rand(shape, generator=generator, dtype=dtype)
    return (low + (high - low) * u).to(device)


class MixedGaussianNoise(TensorDictModuleBase):
    """Adds mixed-exploration noise to ``action`` in place and clamps it to ``[low, high]``.

    Works on flat ``[n * N, act]`` actions (member ``m`` owns rows ``[m * N, (m + 1) * N)``) or
    member-major ``[n, N, act]``.

    Args:
        hyperparameters: the population's ``[n]`` hyperparameter TensorDict, or any object with a
            ``hyperparameters`` attribute (e.g. the algorithm); read at every call.
        num_members: ``n``.
        sigma_min_key: hyperparameter name of the lower noise bound.
        sigma_max_key: hyperparameter name of the upper noise bound.
        low: lower action bound for the clamp.
        high: upper action bound for the clamp.
        generator: optional generator for the noise (reproducible collection).
    """

    def __init__(
        self,
        hyperparameters: TensorDictBase | Any,
        num_members: int,
        *,
        action_key: str = "action",
        sigma_min_key: str = "sigma_min",
        sigma_max_key: str = "sigma_max",
        low: float = -1.0,
        high: float = 1.0,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self._source = [hyperparameters]  # a list: never registered or copied as a submodule
        self.num_members = num_members
        self.action_key = action_key
        self.sigma_min_key = sigma_min_key
        self.sigma_max_key = sigma_max_key
        self.low = low
        self.high = high
        self.generator = generator
        self.in_keys = [action_key]
        self.out_keys = [action_key]

    @property
    def hyperparameters(self) -> TensorDictBase:
        source = self._source[0]
        return source if isinstance(source, TensorDictBase) else source.hyperparameters

    def sigmas(self, envs_per_member: int) -> torch.Tensor:
        """Current ``[n, N]`` noise scales."""
        hp = self.hyperparameters
        return mixed_sigmas(hp.get(self.sigma_min_key), hp.get(self.sigma_max_key), envs_per_member)

    def add_noise(self, action: torch.Tensor) -> torch.Tensor:
        """``action`` ``[n * N, act]`` or ``[n, N, act]`` plus noise, clamped; same shape."""
        shape = action.shape
        member_actions = by_member(action, self.num_members)
        sigma = self.sigmas(member_actions.shape[1]).to(action.device, action.dtype).unsqueeze(-1)
        noise = torch.randn(member_actions.shape, generator=self.generator, dtype=action.dtype).to(action.device)
        return (member_actions + sigma * noise).clamp(self.low, self.high).reshape(shape)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.action_key, self.add_noise(tensordict.get(self.action_key)))
        return tensordict
