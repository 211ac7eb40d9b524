"""The building blocks the fused population losses share: the package's MLPs evaluated as batched
matmuls over member-stacked weights (``[n, out, in]``), and a member's twin critics as one batch.

The fused losses (:mod:`fused_ppo`, :mod:`fused_td3`, :mod:`fused_sac`) read the parameter tensors
of a :class:`~pbrl_torchrl.objectives.stacked.StackedLoss` through :func:`stacked_layers` and
differentiate them directly, so optimizers, exploit and checkpoints are the same on every path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase

__all__ = [
    "ACTIVATIONS",
    "DISTANCES",
    "LOG_SQRT_2PI",
    "layer_keys",
    "layers_of",
    "stacked_layers",
    "stacked_mlp",
    "td0_target",
    "twin_critic_loss",
    "twin_q",
]

ACTIVATIONS = {"elu": F.elu, "relu": F.relu, "tanh": torch.tanh}
DISTANCES = {"l2": F.mse_loss, "l1": F.l1_loss, "smooth_l1": F.smooth_l1_loss}  # TorchRL's distance_loss names

LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # torch.distributions.Normal.log_prob's constant

Layers = Sequence[tuple[torch.Tensor, torch.Tensor]]


def layer_keys(params: TensorDictBase, prefix: tuple[str, ...]) -> list[tuple[tuple[str, ...], tuple[str, ...]]]:
    """The ``(weight key, bias key)`` of each Linear layer of a torchrl ``MLP`` (at even indices)
    under ``prefix`` of the stacked parameters, in order."""
    indices = sorted(int(k) for k in params.get(prefix).keys())
    return [((*prefix, str(i), "weight"), (*prefix, str(i), "bias")) for i in indices]


def stacked_layers(params: TensorDictBase, prefix: tuple[str, ...]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``[(weight [n, ..., out, in], bias [n, ..., out]), ...]`` of a torchrl ``MLP`` (Linear layers
    at even indices) under ``prefix`` of the stacked parameters."""
    return [(params.get(w), params.get(b)) for w, b in layer_keys(params, prefix)]


def layers_of(p, keys) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The layers of :func:`layer_keys` from ``p`` (a mapping of stacked-parameter keys to tensors)."""
    return [(p[w], p[b]) for w, b in keys]


def stacked_mlp(layers: Layers, x: torch.Tensor, activation) -> torch.Tensor:
    """Every member's MLP on its own inputs: ``x [n, B, in] -> [n, B, out]``."""
    for j, (weight, bias) in enumerate(layers):
        x = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
        if j < len(layers) - 1:
            x = activation(x)
    return x


def twin_q(layers: Layers, obs: torch.Tensor, action: torch.Tensor, activation, detach: bool = False) -> torch.Tensor:
    """Both critics of every member at once (weights ``[n, 2, out, in]``): ``[n, B] -> [n, 2, B]``.
    ``detach`` holds the critics' weights fixed (the actor losses), gradients still reach ``action``."""
    n, b = obs.shape[:2]
    x = torch.cat([obs, action], -1).unsqueeze(1).expand(n, 2, b, -1).reshape(n * 2, b, -1)
    flat = [
        (
            (w.detach() if detach else w).reshape(n * 2, *w.shape[2:]),
            (c.detach() if detach else c).reshape(n * 2, *c.shape[2:]),
        )
        for w, c in layers
    ]
    return stacked_mlp(flat, x, activation).reshape(n, 2, b)


def td0_target(
    gamma: torch.Tensor,
    reward: torch.Tensor,
    terminated: torch.Tensor,
    steps_to_next_obs: torch.Tensor,
    next_value: torch.Tensor,
) -> torch.Tensor:
    """TorchRL's TD(0) target on an n-step sample, per member: ``r + gamma ** steps_to_next_obs *
    (1 - terminated) * next_value`` (``[n, B]``), with each member's ``gamma [n]`` (the stacked
    value-estimator buffer)."""
    n = next_value.shape[0]
    gamma = gamma.view(n, 1)
    steps = steps_to_next_obs.reshape(n, -1).to(gamma.dtype)
    not_terminated = (~terminated.reshape(n, -1).bool()).to(next_value.dtype)
    return reward.reshape(n, -1) + gamma**steps * not_terminated * next_value


def twin_critic_loss(distance, current: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``[n]``: the distance of both critics ``current [n, 2, B]`` to ``target [n, B]``, summed over
    the critics and averaged over the sample (TorchRL's twin-critic losses with reduction mean)."""
    return distance(current, target.unsqueeze(1).expand_as(current), reduction="none").sum(1).mean(1)
