"""What every population algorithm of the package shares (PPO, SAC, DDPG): the construction of
the stacked members and the lists of what is per member (exploit), and what a checkpoint holds.

:class:`StackedPopulation` builds ``n`` TorchRL loss modules (member ``i`` initialised under
``torch.manual_seed(seed + i)``), stacks them into one :class:`~pbrl_torchrl.objectives.stacked.StackedLoss`,
and adds the observation statistics, the fault flags and the sampling generator. A subclass adds
its optimizers and whatever else is its own, and names them in the three hooks below; the update
itself is each algorithm's own.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDictBase

from pbrl_torchrl.checkpoint import load_plain_into_, to_plain
from pbrl_torchrl.errors import ConfigError
from pbrl_torchrl.modules.normalizer import PopulationObservationNorm
from pbrl_torchrl.objectives.faults import MemberFaults
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.objectives.stacked import StackedLoss
from pbrl_torchrl.population.hyperparameters import HyperparameterSpace

__all__ = ["StackedPopulation"]


class StackedPopulation(MemberFaults):
    """The shared core of the package's population algorithms; implements
    :class:`~pbrl_torchrl.population.algorithm.PopulationAlgorithm` with a subclass's
    ``policy``, ``update``, ``member_actor`` and ``apply_hyperparameters``."""

    #: member axis of each :meth:`state_dict` entry not on axis 0 (None: population-level), for
    #: re-slicing a checkpoint over another number of processes (recipes/distributed.py)
    STATE_MEMBER_AXES: dict[str, int | None] = {"generator": None}

    def _build_members(self, spec: AlgorithmSpec, default_space: HyperparameterSpace) -> None:
        """Sets the population's sizes, settings and hyperparameters from ``spec`` (its space, or
        ``default_space``); builds the stacked member losses (``self._make_member_loss(i)``, reduced
        by ``self._reduce_member_loss``), the observation statistics, the fault flags and the
        generator (``seed + 10_007``)."""
        space, hyperparameters = spec.resolved(default_space)
        self.spec = spec
        self.num_members = num_members = spec.num_members
        self.obs_dim = obs_dim = spec.obs_dim
        self.action_dim = spec.action_dim
        self.settings = settings = spec.settings
        self.space = space
        self.space.check(hyperparameters)
        self.tuned = _tuned_settings(space, default_space, type(settings), type(self))
        self.hyperparameters = hyperparameters.clone()
        self.device = torch.device(spec.device)
        seed = spec.seed
        losses = []
        for i in range(num_members):
            torch.manual_seed(seed + i)
            losses.append(self._make_member_loss(i))
        self.loss = StackedLoss(losses, self._reduce_member_loss).to(self.device)
        self.params = self.loss.params
        self.normalizer = PopulationObservationNorm(num_members, obs_dim, enabled=settings.normalize_observations)
        self.generator = torch.Generator().manual_seed(seed + 10_007)
        self._init_faults(num_members, self.device)  # objectives/faults.py

    def tuned_values(self, name: str, shape: tuple[int, ...] = ()) -> torch.Tensor:
        """Each member's value of the tuned setting ``name`` as the update reads it: float32 on the
        training device, shaped ``[n, *shape]`` (ones to broadcast over a member's data)."""
        values = self.hyperparameters[name].to(device=self.device, dtype=torch.float32)
        return values.reshape(self.num_members, *shape)

    # -- what a subclass adds -----------------------------------------------------------------------
    def _make_member_loss(self, member: int) -> Any:
        """Member ``member``'s TorchRL loss module (called under its own seed)."""
        raise NotImplementedError

    def _reduce_member_loss(self, out: TensorDictBase, data: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError

    def _optimizer_member_states(self) -> dict[str, TensorDictBase]:
        """``member_state`` names of the optimizers' per-member states."""
        raise NotImplementedError

    def _optimizer_state_dict(self) -> dict[str, Any]:
        """The optimizers' entries of :meth:`state_dict` (plain tensors)."""
        raise NotImplementedError

    def _load_optimizer_state_dict(self, state: dict) -> None:
        raise NotImplementedError

    def _extra_member_state(self) -> dict[str, TensorDictBase | torch.Tensor]:
        """Further per-member state an exploit copies (e.g. the replay)."""
        return {}

    def _extra_state_dict(self) -> dict[str, Any]:
        return {}

    def _load_extra_state_dict(self, state: dict) -> None:
        pass

    # -- the per-member state, and a checkpoint's ---------------------------------------------------
    def member_state(self) -> Mapping[str, TensorDictBase | torch.Tensor]:
        """Every per-member tensor collection an exploit copies: weights (and targets, loss
        buffers), optimizer moments, steps and lr, observation statistics, fault flags, and a
        subclass's own (the replay)."""
        return {
            "params": self.params,
            **self._optimizer_member_states(),
            "normalizer": self.normalizer.state,
            "faults": self.faults,
            **self._extra_member_state(),
        }

    def state_dict(self) -> dict:
        """Plain-tensor state (``weights_only``-loadable): everything needed to continue training."""
        return {
            "params": to_plain(self.params),
            **self._optimizer_state_dict(),
            "normalizer": to_plain(self.normalizer.state),
            "faults": to_plain(self.faults),
            "hyperparameters": to_plain(self.hyperparameters),
            "generator": self.generator.get_state(),
            **self._extra_state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`, then writes the hyperparameters where they take effect."""
        load_plain_into_(self.params, state["params"])
        self._load_optimizer_state_dict(state)
        load_plain_into_(self.normalizer.state, state["normalizer"])
        load_plain_into_(self.faults, state["faults"])
        load_plain_into_(self.hyperparameters, state["hyperparameters"])
        self.generator.set_state(state["generator"])
        self._load_extra_state_dict(state)
        self.apply_hyperparameters()

    def apply_hyperparameters(self) -> None:
        raise NotImplementedError


def _tuned_settings(
    space: HyperparameterSpace, default_space: HyperparameterSpace, settings_type, algorithm_type
) -> tuple[str, ...]:
    """The settings ``space`` tunes per member; refuses a space without the algorithm's own keys
    or with a key that is neither one of them nor one of its ``TUNABLE_SETTINGS`` that the
    algorithm applies (``APPLIES_TUNED_SETTINGS``: a plugin's algorithm that does not apply a
    setting its settings class lists refuses it rather than ignore it), in one line."""
    applied = getattr(algorithm_type, "APPLIES_TUNED_SETTINGS", ())
    tunable = [name for name in getattr(settings_type, "TUNABLE_SETTINGS", ()) if name in applied]
    missing = [name for name in default_space.names if name not in space.names]
    unknown = [name for name in space.names if name not in default_space.names and name not in tunable]
    if missing or unknown:
        raise ConfigError(
            f"hyperparameter space: missing {missing}, unknown {unknown}; the algorithm reads {default_space.names} "
            f"and tunes any of the settings {list(tunable)} added to them"
        )
    mutated_starts = [n for n in space.mutable_names if n in getattr(settings_type, "START_SETTINGS", ())]
    if mutated_starts:
        raise ConfigError(
            f"hyperparameter space: {mutated_starts} only start a trained value (drawn per member, inherited, "
            "never mutated): declare them with mutable=False"
        )
    return tuple(name for name in space.names if name in tunable)
