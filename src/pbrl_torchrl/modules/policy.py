"""Actor and critic building blocks shared by the population algorithms."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import MLP, IndependentNormal, OneHotCategorical, ProbabilisticActor, ValueOperator

from pbrl_torchrl.population.layout import by_member

ACTIVATIONS = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh}


def activation_class(name: str) -> type[nn.Module]:
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choose one of {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]


class FixedVarianceHead(nn.Module):
    """Appends a fixed, non-learned Gaussian scale to a mean.

    The variance is a buffer, not a parameter: it is the member's ``actor_variance`` hyperparameter
    (the paper's "actor variance", a diagonal covariance in its released code), rewritten by PBT.
    """

    def __init__(self, variance: float) -> None:
        super().__init__()
        self.register_buffer("variance", torch.tensor(float(variance)))

    def forward(self, loc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return loc, self.variance.sqrt().expand_as(loc)


class LearnedLogStdHead(nn.Module):
    """Appends a learned, state-independent Gaussian scale to a mean (TorchRL/SB3/CleanRL's
    ``log_std`` parameter), initialised at ``sqrt(variance)`` in every action dimension."""

    def __init__(self, action_dim: int, variance: float) -> None:
        super().__init__()
        self.log_std = nn.Parameter(torch.full((action_dim,), 0.5 * math.log(float(variance))))

    def forward(self, loc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return loc, self.log_std.exp().expand_as(loc)


class PopulationPolicy(TensorDictModuleBase):
    """Base of the collection policies: reads ``observation`` ``[n * k, obs]`` (member blocks) or
    ``[n, k, obs]`` and hands each member's rows, normalized with that member's statistics, to the
    subclass's ``forward``. Holds the population by reference, not as a submodule, so the policy
    always acts with the live stacked weights (an exploit needs no weight sync)."""

    in_keys = ["observation"]

    def __init__(self, algo, deterministic: bool = False) -> None:
        super().__init__()
        self._algo = [algo]  # a list: not registered as a submodule
        self.deterministic = deterministic

    @property
    def algo(self):
        return self._algo[0]

    def member_observations(self, obs: torch.Tensor) -> torch.Tensor:
        """``[n, k * ..., obs]``, normalized with each member's running statistics."""
        return self.algo.normalizer.normalize(by_member(obs, self.algo.num_members))


def finite_actions(action: torch.Tensor) -> torch.Tensor:
    """``action`` with every non-finite entry set to 0 (mid-range of [-1, 1]).

    A member whose weights or observations went NaN would otherwise hand NaN actions to the
    simulator, which refuses them and stops the whole population. Its envs keep stepping with a
    neutral action instead; the fault detector flags the member and the next evolution replaces it."""
    return torch.where(torch.isfinite(action), action, torch.zeros((), dtype=action.dtype, device=action.device))


def gaussian_entropy(variance: torch.Tensor, action_dim: int) -> torch.Tensor:
    """Entropy of a diagonal Gaussian with equal variance in every dimension."""
    return action_dim * 0.5 * (1.0 + torch.log(2 * math.pi * variance))


def log_std_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of a diagonal Gaussian with per-dimension ``log_std`` (last dim): differentiable in it."""
    return (0.5 * (1.0 + math.log(2 * math.pi)) + log_std).sum(-1)


def make_mlp(in_features: int, out_features: int, hidden: Sequence[int], activation: str) -> MLP:
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden),
        activation_class=activation_class(activation),
    )


def copy_member_params_(module: nn.Module, stacked, member: int) -> nn.Module:
    """Copies member ``member`` of a stacked parameter TensorDict (leading dim ``n``, keys in the
    module's ``named_parameters`` layout) into a plain single-member ``module``; returns it."""
    with torch.no_grad():
        for name, p in module.named_parameters():
            p.copy_(stacked.get(tuple(name.split(".")))[member])
    return module


class TanhOfLoc(nn.Module):
    """``[..., 2 * act] -> tanh(loc)``: the deterministic action of a tanh-squashed Gaussian head."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(x.chunk(2, dim=-1)[0])


def make_gaussian_actor(
    obs_dim: int, action_dim: int, hidden: Sequence[int], activation: str, variance: float, learned_std: bool = False
) -> ProbabilisticActor:
    """``observation -> (loc, scale) -> action`` with a diagonal Gaussian whose variance is fixed
    (the paper's, a PBT hyperparameter) or a learned log-std starting at ``variance``."""
    return gaussian_actor(make_mlp(obs_dim, action_dim, hidden, activation), action_dim, variance, learned_std)


def gaussian_actor(mean: nn.Module, action_dim: int, variance: float, learned_std: bool = False) -> ProbabilisticActor:
    """``observation -> mean(observation), scale -> action``: any mean network under the
    population's Gaussian head (the fixed variance PBT rewrites, or a learned log-std)."""
    head = LearnedLogStdHead(action_dim, variance) if learned_std else FixedVarianceHead(variance)
    net = nn.Sequential(mean, head)
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=IndependentNormal,
        return_log_prob=True,
    )


def categorical_actor(logits: nn.Module) -> ProbabilisticActor:
    """``observation -> logits -> one-hot action``: TorchRL's ``OneHotCategorical`` policy over
    any logits network (a discrete-action PPO member)."""
    return ProbabilisticActor(
        TensorDictModule(logits, in_keys=["observation"], out_keys=["logits"]),
        in_keys=["logits"],
        distribution_class=OneHotCategorical,
        return_log_prob=True,
    )


class OneHotArgmax(nn.Module):
    """``logits [..., A] -> one-hot [..., A]`` of the most likely action: a categorical member's
    deterministic action, as its evaluation and export play it."""

    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        return nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)


def make_value_critic(obs_dim: int, hidden: Sequence[int], activation: str) -> ValueOperator:
    return ValueOperator(make_mlp(obs_dim, 1, hidden, activation), in_keys=["observation"])
