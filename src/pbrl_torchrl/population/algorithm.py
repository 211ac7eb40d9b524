"""The contract every population algorithm (PPO, SAC, DDPG) implements for the training loop.

Everything the loop, the run state and the loop hooks (the rollout view, an export) touch on an
algorithm is declared here, so none of them needs ``getattr`` to find out what an algorithm has.
The package's own algorithms get most of it from ``objectives/base.py::StackedPopulation``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from pbrl_torchrl.population.hyperparameters import HyperparameterSpace
from pbrl_torchrl.population.members import PopulationMembers


class ObservationStatistics(Protocol):
    """Each member's observation normalizer (``modules/normalizer.py``): ``state`` holds ``mean``
    and ``var`` ``[n, obs]``; an observation is ``clamp((obs - mean) / sqrt(var + eps), -clip, clip)``."""

    enabled: bool
    state: TensorDict
    eps: float
    clip: float

    def normalize(self, obs: torch.Tensor) -> torch.Tensor: ...


@runtime_checkable
class PopulationAlgorithm(PopulationMembers, Protocol):
    """A population the generic loop can train: collect with :meth:`policy`, learn with :meth:`update`.

    ``update`` receives every collected batch (flat ``[n * k, T]`` or member-major ``[n, k, T]``)
    and returns per-member metrics (batch ``[n]``) for logging. ``state_dict`` holds plain tensors
    only, so checkpoints load with ``torch.load(weights_only=True)``; ``STATE_MEMBER_AXES`` names
    the member axis of each of its entries that is not on axis 0 (``None``: population-level, e.g.
    the sampling generator), so a checkpoint can be re-sliced over another number of processes.
    """

    space: HyperparameterSpace
    #: ``[n]`` bool: members whose loss, gradients or parameters went non-finite (they stop
    #: updating; the next evolution replaces them)
    failed: torch.Tensor
    obs_dim: int
    action_dim: int
    normalizer: ObservationStatistics
    STATE_MEMBER_AXES: dict[str, int | None]

    def policy(self, deterministic: bool = False) -> TensorDictModuleBase: ...

    def update(self, batch: TensorDictBase) -> TensorDict: ...

    def member_actor(self, member: int) -> nn.Module:
        """Member ``member``'s deterministic actor as a plain module on *normalized* observations
        (weights copied): the rollout view and ``pbrl export`` run it."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
