"""The PBRL-SAC population loss (TorchRL's ``SACLoss`` v2: twin critics, the min in the target, a
learned temperature per member) as batched matmuls over the member-stacked weights.

The same arithmetic as ``SACLoss`` under ``torch.vmap`` (:mod:`~pbrl_torchrl.objectives.sac`), in
the same order of random draws:

- critics: ``y = r + gamma ** steps_to_next_obs * (1 - terminated) * min_i (Q'_i(s', a') - alpha log pi(a'|s'))``
  with ``a'`` drawn from the *online* actor (no target actor in SAC v2), and
  ``sum over the 2 critics of distance(Q_i(s, a), y)``, averaged over the sample;
- actor: ``alpha log pi(a~|s) - min_i Q_i(s, a~)``, ``a~`` reparameterized, the critics' weights
  detached, ``alpha = exp(log_alpha)`` held fixed;
- temperature: ``-log_alpha * (log pi(a~|s) + target_entropy)``, ``log pi`` detached.

A draw is TorchRL's ``TanhNormal.rsample_and_log_prob``: ``u = loc + eps * scale``, the action is
TorchRL's own ``safetanh_noeps(u)`` (tanh clamped just inside (-1, 1), with its gradient rule), and
the log-probability scores ``u`` itself (the Normal's density minus ``log(1 - tanh(u)^2)`` written as
``2 (log 2 - u - softplus(-2u))``). Each ``eps`` is one ``[B, act]`` standard-normal draw from
torch's global RNG shared by the members, exactly as ``vmap(randomness="same")`` draws it: first
the next-state action (``SACLoss.forward`` computes the critic loss first), then the actor's.

It reads and differentiates the parameters of the population's ``StackedLoss``, so optimizers,
exploit and checkpoints are unchanged. ``tests/offpolicy/test_fused_sac.py`` checks it against the
vmapped ``SACLoss``. Used when ``sac.fused_update`` is true (the default).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torchrl.modules.distributions.utils import safetanh_noeps

from pbrl_torchrl.objectives.fused_mlp import (
    ACTIVATIONS,
    DISTANCES,
    LOG_SQRT_2PI,
    layer_keys,
    layers_of,
    stacked_layers,
    stacked_mlp,
    td0_target,
    twin_critic_loss,
    twin_q,
)

__all__ = ["INPUT_KEYS", "FusedSACLoss"]

#: what the off-policy fused losses read from a prepared replay sample, in order
INPUT_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "terminated"),
    "steps_to_next_obs",
)

_LOG_2 = math.log(2.0)


class FusedSACLoss:
    """``loss(sample) -> TensorDict [n]``: ``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``alpha``
    (the keys of ``PopulationSAC``'s vmapped path). ``sample`` is member-major ``[n, B]``, prepared
    (normalized observations, scaled rewards) with ``steps_to_next_obs`` from the n-step replay."""

    ACTOR = ("actor_network_params", "module", "0", "module", "0")  # the MLP before BoundedLogStdHead
    CRITICS = ("qvalue_network_params", "module")
    TARGET_CRITICS = ("target_qvalue_network_params", "module")

    def __init__(self, params: TensorDictBase, settings) -> None:
        self.params = params
        self.actor = stacked_layers(params, self.ACTOR)  # the live layers (the policy forward reads them)
        self.actor_keys = layer_keys(params, self.ACTOR)
        self.critic_keys = layer_keys(params, self.CRITICS)
        self.target_critic_keys = layer_keys(params, self.TARGET_CRITICS)
        # the untrained tensors step_loss reads (the update step passes only these)
        self.buffer_keys = ("_target_entropy", ("_value_estimator", "gamma")) + tuple(
            k for pair in self.target_critic_keys for k in pair
        )
        self.activation = ACTIVATIONS[settings.activation]
        self.distance = DISTANCES[settings.loss_function]
        self.log_std_min, self.log_std_max = float(settings.log_std_min), float(settings.log_std_max)

    def loc_and_scale(self, actor, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every member's Gaussian ``loc`` and ``scale`` ``[n, B, act]`` (the MLP, then
        ``BoundedLogStdHead``: log_std squashed into [log_std_min, log_std_max]); also the
        collection policy's forward under ``train.compile=all``."""
        loc, raw = stacked_mlp(actor, obs, self.activation).chunk(2, dim=-1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(raw) + 1)
        return loc, log_std.exp()

    def _draw(self, actor, obs: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterized TanhNormal action ``[n, B, act]`` and its log-probability ``[n, B]``."""
        loc, scale = self.loc_and_scale(actor, obs)
        u = loc + eps * scale  # Normal.rsample
        normal_lp = -((u - loc) ** 2) / (2 * scale**2) - scale.log() - LOG_SQRT_2PI  # Normal.log_prob
        log_det = 2.0 * (_LOG_2 - u - F.softplus(-2.0 * u))  # TanhTransform.log_abs_det_jacobian
        return safetanh_noeps(u), (normal_lp - log_det).sum(-1)

    def _eps(self, like: torch.Tensor) -> torch.Tensor:
        """One standard-normal draw of a member's shape ``[B, act]``, shared by the members (as
        ``_standard_normal`` draws it under ``vmap(randomness="same")``)."""
        return torch.empty(like.shape[1:], dtype=like.dtype, device=like.device).normal_()

    def draws(self, sample: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The step's two standard-normal draws, in ``SACLoss``'s order (the next-state action's,
        then the actor's): drawn here, outside the update step, so a compiled step (which would draw from its own
        generator) consumes torch's global RNG exactly as eager does."""
        action = sample.get("action")
        return self._eps(action), self._eps(action)

    def inputs(self, sample: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """What the update step hands :meth:`step_loss`: the sample's :data:`INPUT_KEYS`."""
        return tuple(sample.get(key) for key in INPUT_KEYS)

    def __call__(self, sample: TensorDictBase) -> TensorDict:
        return self.compute(sample, *self.draws(sample))

    def compute(self, sample: TensorDictBase, next_eps: torch.Tensor, eps: torch.Tensor) -> TensorDict:
        """The losses on the live parameters given the draws of :meth:`draws`."""
        out = self.step_loss(dict(self.params.items(True, True)), self.inputs(sample), (next_eps, eps))
        return TensorDict(out, batch_size=[sample.batch_size[0]])

    def step_loss(self, p, inputs: tuple[torch.Tensor, ...], draws: tuple[torch.Tensor, torch.Tensor]) -> dict:
        """The losses as the update step takes them (:data:`~pbrl_torchrl.objectives.update_step.LossFn`):
        ``p`` maps the stacked-parameter keys to the tensors to differentiate; no RNG inside."""
        obs, action, next_obs, reward, terminated, steps_to_next_obs = inputs
        next_eps, eps = draws
        actor = layers_of(p, self.actor_keys)
        critics = layers_of(p, self.critic_keys)
        n = obs.shape[0]
        log_alpha = p["log_alpha"]
        alpha = log_alpha.detach().exp().view(n, 1)
        # critics first, as SACLoss.forward: the next-state action comes from the first draw
        with torch.no_grad():
            next_action, next_log_prob = self._draw(actor, next_obs, next_eps)
            target_critics = layers_of(p, self.target_critic_keys)
            next_q = twin_q(target_critics, next_obs, next_action, self.activation)  # [n, 2, B]
            next_value = (next_q - alpha.unsqueeze(1) * next_log_prob.unsqueeze(1)).min(1).values
            gamma = p[("_value_estimator", "gamma")]
            target = td0_target(gamma, reward, terminated, steps_to_next_obs, next_value)
        current = twin_q(critics, obs, action, self.activation)
        loss_qvalue = twin_critic_loss(self.distance, current, target)
        # actor: the second draw, critics held fixed
        policy_action, log_prob = self._draw(actor, obs, eps)
        q_policy = twin_q(critics, obs, policy_action, self.activation, detach=True).min(1).values
        loss_actor = (alpha * log_prob - q_policy).mean(1)
        target_entropy = p["_target_entropy"].view(n, 1)
        loss_alpha = (-log_alpha.view(n, 1) * (log_prob.detach() + target_entropy)).mean(1)
        return {"loss_actor": loss_actor, "loss_qvalue": loss_qvalue, "loss_alpha": loss_alpha, "alpha": alpha.view(n)}
