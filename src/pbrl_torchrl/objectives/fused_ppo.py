"""The PPO population loss as batched matmuls over the member-stacked weights.

The same arithmetic as TorchRL's ``ClipPPOLoss`` run under ``torch.vmap`` (clipped surrogate with
per-member advantage standardization, value loss, the Gaussian's closed-form entropy, the
diagnostics), written as ``baddbmm`` over ``[n, out, in]`` weights: no LossModule, TensorDict or
functional-call machinery per step, which is where the vmapped step spent most of its time
(docs/benchmarks.md "Fused PPO step"). It reads and differentiates the very parameter tensors of
:class:`~pbrl_torchrl.objectives.stacked.StackedLoss`, so the optimizer, clipping, exploit and
checkpoints are the same on both paths, and ``StackedLoss`` stays the reference
(``tests/objectives/test_fused_ppo.py`` checks the two agree). It applies only to the package's own
MLP actor-critic (``ppo.fused_update: true``, the default, picks it; ``false`` runs the reference).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase

from pbrl_torchrl.objectives.fused_mlp import (
    ACTIVATIONS,
    DISTANCES,
    LOG_SQRT_2PI,
    Layers,
    layer_keys,
    layers_of,
    stacked_layers,
    stacked_mlp,
)

__all__ = ["LOSS_KEYS", "MINIBATCH_KEYS", "FusedPPOLoss"]

#: what the loss reads from a minibatch, in the order :meth:`FusedPPOLoss.losses` takes them
MINIBATCH_KEYS = ("observation", "action", "action_log_prob", "advantage", "value_target")
#: what it returns, in order
LOSS_KEYS = ("loss_objective", "loss_critic", "loss_entropy", "entropy", "kl_approx", "clip_fraction")


class FusedPPOLoss:
    """``loss(minibatch) -> TensorDict [n]`` with the keys of the vmapped path (``loss_objective``,
    ``loss_critic``, ``loss_entropy``, ``entropy``, ``kl_approx``, ``clip_fraction``).

    ``minibatch`` is member-major ``[n, mb]`` with ``observation`` (normalized), ``action``,
    ``action_log_prob``, ``advantage`` and ``value_target``."""

    ACTOR = ("actor_network_params", "module", "0", "module", "0")
    CRITIC = ("critic_network_params", "module")

    def __init__(
        self,
        params: TensorDictBase,
        settings,
        scale_key: tuple[str, ...],
        learned_std: bool,
        tuned: tuple[str, ...] = (),
    ) -> None:
        self.params = params
        self.actor = stacked_layers(params, self.ACTOR)
        self.critic = stacked_layers(params, self.CRITIC)
        self.actor_keys, self.critic_keys = layer_keys(params, self.ACTOR), layer_keys(params, self.CRITIC)
        # the untrained tensors step_loss reads (the update step passes only these)
        # the loss coefficients tuned per member are read from the loss's own stacked buffers
        self.tuned_keys = tuple(name for name in ("clip_epsilon", "critic_coeff") if name in tuned)
        self.buffer_keys = ("entropy_coeff",) + (() if learned_std else (tuple(scale_key),)) + self.tuned_keys
        self.activation = ACTIVATIONS[settings.activation]
        self.scale_key = scale_key
        self.learned_std = learned_std
        self.clip_low, self.clip_high = math.log1p(-settings.clip_epsilon), math.log1p(settings.clip_epsilon)
        self.critic_coeff = settings.critic_coeff
        self.normalize_advantage = settings.normalize_advantage
        self.distance = DISTANCES[settings.loss_critic_type]

    def draws(self, minibatch: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """The loss draws no random numbers (the interface of the other fused losses)."""
        return ()

    def inputs(self, minibatch: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """What the update step hands :meth:`step_loss`: the minibatch's :data:`MINIBATCH_KEYS`."""
        return tuple(minibatch.get(key) for key in MINIBATCH_KEYS)

    def step_loss(self, p, inputs: tuple[torch.Tensor, ...], draws: tuple = ()) -> dict[str, torch.Tensor]:
        """The losses as the update step takes them (:data:`~pbrl_torchrl.objectives.update_step.LossFn`):
        ``p`` maps the stacked-parameter keys to the tensors to differentiate."""
        losses = self.losses(
            layers_of(p, self.actor_keys),
            layers_of(p, self.critic_keys),
            p[self.scale_key],
            p["entropy_coeff"],
            *inputs,
            **{name: p[name] for name in self.tuned_keys},
        )
        return dict(zip(LOSS_KEYS, losses))

    def __call__(self, minibatch: TensorDictBase) -> TensorDict:
        return self.compute(minibatch)

    def compute(self, minibatch: TensorDictBase) -> TensorDict:
        """The losses of one minibatch (what ``train.compile`` compiles)."""
        n = minibatch.batch_size[0]
        losses = self.losses(
            self.actor,
            self.critic,
            self.params.get(self.scale_key),
            self.params.get("entropy_coeff"),
            *(minibatch.get(key) for key in MINIBATCH_KEYS),
            **{name: self.params.get(name) for name in self.tuned_keys},
        )
        return TensorDict(dict(zip(LOSS_KEYS, losses)), batch_size=[n])

    def losses(
        self,
        actor: Layers,
        critic: Layers,
        scale_param: torch.Tensor,
        entropy_coeff: torch.Tensor,
        obs: torch.Tensor,
        action: torch.Tensor,
        prev: torch.Tensor,
        advantage: torch.Tensor,
        value_target: torch.Tensor,
        clip_epsilon: torch.Tensor | None = None,
        critic_coeff: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, ...]:
        """The same losses as a function of plain tensors (the :data:`LOSS_KEYS`, each ``[n]``): the
        layers' ``(weight, bias)``, the log-std ``[n, act]`` or fixed variance ``[n]``, the entropy
        coefficient ``[n]`` and the minibatch's :data:`MINIBATCH_KEYS`; ``clip_epsilon`` and
        ``critic_coeff`` ``[n]`` where they are tuned per member (else the settings' numbers)."""
        loc = stacked_mlp(actor, obs, self.activation)
        act = loc.shape[-1]
        if self.learned_std:  # [n, act]
            log_scale = scale_param.unsqueeze(1)
            entropy = (0.5 + LOG_SQRT_2PI + scale_param).sum(-1)
            var = torch.exp(2 * log_scale)
        else:  # the fixed variance [n]
            var = scale_param.view(-1, 1, 1)
            log_scale = 0.5 * torch.log(var)
            entropy = act * 0.5 * (1.0 + torch.log(2 * math.pi * scale_param))
        # torch.distributions.Normal.log_prob, summed over the action dims (IndependentNormal)
        log_prob = (-((action - loc) ** 2) / (2 * var) - log_scale - LOG_SQRT_2PI).sum(-1)
        log_weight = (log_prob - prev).unsqueeze(-1)
        if self.normalize_advantage and advantage.shape[1] > 1:  # per member, as the vmapped loss sees it
            mean = advantage.mean(dim=(1, 2), keepdim=True)
            std = advantage.std(dim=(1, 2), keepdim=True)
            advantage = (advantage - mean) / std.clamp_min(torch.finfo(torch.float).resolution)
        if clip_epsilon is None:
            clipped = log_weight.clamp(self.clip_low, self.clip_high)
        else:  # ClipPPOLoss's bounds, from each member's buffer
            eps = clip_epsilon.view(-1, 1, 1)
            clipped = log_weight.clamp((-eps).log1p(), eps.log1p())
        gain = torch.minimum(log_weight.exp() * advantage, clipped.exp() * advantage)
        value = stacked_mlp(critic, obs, self.activation)
        coeff = self.critic_coeff if critic_coeff is None else critic_coeff.view(-1, 1, 1)
        loss_critic = coeff * self.distance(value_target, value, reduction="none")
        n = obs.shape[0]
        return (
            -gain.reshape(n, -1).mean(1),
            loss_critic.reshape(n, -1).mean(1),
            -entropy_coeff * entropy,
            entropy.detach(),
            (prev - log_prob).detach().mean(1),
            (clipped != log_weight).to(log_weight.dtype).reshape(n, -1).mean(1).detach(),
        )
