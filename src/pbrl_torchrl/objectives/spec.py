"""What every population algorithm is built from, in one value.

``PopulationPPO(spec)``, ``PopulationSAC(spec)``, ``PopulationDDPG(spec)`` and a plugin's algorithm
take an :class:`AlgorithmSpec`: the population's size, the env's observation and action sizes, the
algorithm's settings, its hyperparameter space and initial values, the replay's layout, the seed
and the device. The recipes build it from a config (``recipes.builders.algorithm_spec``); a script
builds it from its env with :meth:`AlgorithmSpec.from_env`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict

from pbrl_torchrl.population.hyperparameters import HyperparameterSpace

__all__ = ["AlgorithmSpec"]


@dataclass
class AlgorithmSpec:
    """A population algorithm's construction arguments.

    Args:
        num_members: population size ``n``.
        obs_dim: flat observation size.
        action_dim: flat action size (the policy acts in [-1, 1]).
        settings: the algorithm's non-mutated settings (``PPOSettings``, ``SACSettings``, ...).
        hyperparameters: ``TensorDict [n]`` with the keys of ``space``; None: the space's defaults.
        space: the hyperparameter space; None: the algorithm's default space for ``settings``.
        envs_per_member: ``k`` envs per member (the off-policy replay's layout; PPO reads the batch).
        seed: member ``i``'s weights are initialised under ``torch.manual_seed(seed + i)``; the
            algorithm's own generator (minibatches, replay draws) is seeded from it.
        device: the training device (weights, optimizer state, fault flags).
        actor_network: the user's own network where the algorithm takes one (PPO: normalized
            observation ``[B, obs]`` -> the Gaussian's mean ``[B, act]``): a module, re-initialised
            per member, or a function building one, called per member. None: the package's MLP.
        critic_network: likewise (PPO: observation -> state value ``[B, 1]``).
        discrete_actions: the env's action is one of ``action_dim`` choices, one-hot (TorchRL's
            ``OneHot`` spec): PPO then acts with a categorical policy over logits.
    """

    num_members: int
    obs_dim: int
    action_dim: int
    settings: Any
    hyperparameters: TensorDict | None = None
    space: HyperparameterSpace | None = None
    envs_per_member: int = 1
    seed: int = 0
    device: str | torch.device = "cpu"
    actor_network: Any = None
    critic_network: Any = None
    discrete_actions: bool = False

    def __post_init__(self) -> None:
        for name in ("num_members", "obs_dim", "action_dim", "envs_per_member"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"AlgorithmSpec.{name} must be a positive integer, got {value!r}")

    @property
    def user_networks(self) -> bool:
        """Whether the spec brings the user's own actor or critic."""
        return self.actor_network is not None or self.critic_network is not None

    @classmethod
    def from_env(cls, env, num_members: int, settings: Any, **kwargs: Any) -> AlgorithmSpec:
        """The spec of a population acting in ``env`` (a TorchRL env of ``num_members * k`` flat
        envs with an ``observation`` vector and a continuous ``action``): sizes from its specs,
        ``envs_per_member`` from its batch; ``kwargs`` are the other fields (``actor_network=``...)."""
        obs_spec = env.observation_spec.get("observation", None)
        if obs_spec is None:
            raise ValueError(
                f"env has no 'observation' entry; its observation keys are {list(env.observation_spec.keys())}"
            )
        batch = len(env.batch_size)
        if obs_spec.shape[batch:].numel() != obs_spec.shape[-1] or len(obs_spec.shape) == batch:
            raise ValueError(
                f"env's 'observation' is shaped {tuple(obs_spec.shape[batch:])} per env: the population's "
                "networks take a flat vector (flatten it with torchrl.envs.FlattenObservation)"
            )
        action_spec = env.full_action_spec["action"]
        discrete = is_one_hot(action_spec)
        if not discrete and not action_spec.dtype.is_floating_point:
            raise ValueError(
                f"env's actions are {type(action_spec).__name__} ({action_spec.dtype}): the population's "
                "policies act in a continuous [-1, 1]^d or choose one of a one-hot OneHot spec's actions "
                "(GymEnv's default categorical_action_encoding=False)"
            )
        kwargs.setdefault("discrete_actions", discrete)
        envs = int(env.batch_size.numel())  # 1 for an unbatched env
        if envs % num_members:
            raise ValueError(f"env has {envs} envs, not a multiple of num_members={num_members}")
        kwargs.setdefault("envs_per_member", envs // num_members)
        if not discrete:
            _warn_unless_unit_actions(action_spec)
        return cls(num_members, int(obs_spec.shape[-1]), int(action_spec.shape[-1]), settings, **kwargs)

    def resolved(self, default_space: HyperparameterSpace) -> tuple[HyperparameterSpace, TensorDict]:
        """The space (``default_space`` where none was given) and the initial hyperparameters
        (the space's defaults where none were given)."""
        space = self.space if self.space is not None else default_space
        hp = self.hyperparameters if self.hyperparameters is not None else space.defaults(self.num_members)
        return space, hp


def is_one_hot(action_spec) -> bool:
    """Whether ``action_spec`` is TorchRL's one-hot discrete spec (``OneHot``)."""
    from torchrl.data import OneHot

    return isinstance(action_spec, OneHot)


def _warn_unless_unit_actions(spec) -> None:
    """The population's policies act in [-1, 1]; an env whose action bounds are others would
    clip or under-use its range, so say so (the package's own envs rescale to [-1, 1])."""
    low, high = getattr(spec, "low", None), getattr(spec, "high", None)
    if low is None or high is None:
        return
    if not (torch.all(low == -1) and torch.all(high == 1)):
        warnings.warn(
            f"the env's action bounds are [{low.min().item():g}, {high.max().item():g}], not [-1, 1]: the "
            "population's policies act in [-1, 1]; add torchrl.envs.ActionScaling() to the env (as the "
            "package's make_env does) or the policies reach only part of the range",
            UserWarning,
            stacklevel=3,
        )
