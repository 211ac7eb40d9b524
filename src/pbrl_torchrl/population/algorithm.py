"""The contract every population algorithm (PPO, SAC, DDPG) implements for the training loop."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pbrl_torchrl.population.hyperparameters import HyperparameterSpace
from pbrl_torchrl.population.members import PopulationMembers


@runtime_checkable
class PopulationAlgorithm(PopulationMembers, Protocol):
    """A population the generic loop can train: collect with :meth:`policy`, learn with :meth:`update`.

    ``update`` receives every collected batch (flat ``[n * k, T]`` or member-major ``[n, k, T]``)
    and returns per-member metrics (batch ``[n]``) for logging. ``state_dict`` holds plain tensors
    only, so checkpoints load with ``torch.load(weights_only=True)``.
    """

    space: HyperparameterSpace
    #: ``[n]`` bool: members whose loss, gradients or parameters went non-finite (they stop
    #: updating; the next evolution replaces them)
    failed: torch.Tensor

    def policy(self, deterministic: bool = False) -> TensorDictModuleBase: ...

    def update(self, batch: TensorDictBase) -> TensorDict: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
