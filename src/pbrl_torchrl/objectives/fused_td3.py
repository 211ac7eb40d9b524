"""The PBRL-DDPG population loss (TorchRL's ``TD3Loss``: two critics, the min in the target) as
batched matmuls over the member-stacked weights.

The same arithmetic as ``TD3Loss`` under ``torch.vmap`` (:mod:`~pbrl_torchrl.objectives.ddpg`):

- actor: ``-Q1(s, tanh(MLP(s)))`` with the critics' weights detached, averaged over the sample;
- critics: ``sum over the 2 critics of distance(Q_i(s, a), y)``, averaged, with
  ``y = r + gamma ** steps_to_next_obs * (1 - terminated) * min_i Q'_i(s', a')`` and ``a'`` the target
  actor's action, plus TD3's clipped noise when ``target_policy_smoothing`` is on (one draw from
  torch's global RNG shared by the members, as ``vmap(randomness="same")`` draws it).

It reads and differentiates the parameter tensors of the population's ``StackedLoss``, so the
optimizers, exploit, checkpoints and the reference path are unchanged; the 2 critics of a member
are one ``[n * 2]`` batch of matmuls. ``tests/offpolicy/test_fused_td3.py`` checks it against the
vmapped ``TD3Loss``. Used when ``ddpg.fused_update`` is true and ``ddpg.double_q`` is true.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from pbrl_torchrl.objectives.fused_mlp import (
    ACTIVATIONS,
    DISTANCES,
    stacked_layers,
    stacked_mlp,
    td0_target,
    twin_critic_loss,
    twin_q,
)

__all__ = ["FusedTD3Loss"]


class FusedTD3Loss:
    """``loss(sample) -> TensorDict [n]``: ``loss_actor``, ``loss_qvalue``, ``q_value``, ``target_value``
    (the keys of ``PopulationDDPG``'s vmapped path). ``sample`` is member-major ``[n, B]``, prepared
    (normalized observations, scaled rewards) with ``steps_to_next_obs`` from the n-step replay."""

    ACTOR = ("actor_network_params", "module", "0")
    TARGET_ACTOR = ("target_actor_network_params", "module", "0")
    CRITICS = ("qvalue_network_params", "module")
    TARGET_CRITICS = ("target_qvalue_network_params", "module")

    def __init__(self, params: TensorDictBase, settings) -> None:
        self.params = params
        self.actor = stacked_layers(params, self.ACTOR)
        self.target_actor = stacked_layers(params, self.TARGET_ACTOR)
        self.critics = stacked_layers(params, self.CRITICS)
        self.target_critics = stacked_layers(params, self.TARGET_CRITICS)
        self.activation = ACTIVATIONS[settings.activation]
        self.distance = DISTANCES[settings.loss_function]
        self.smoothing = settings.target_policy_smoothing
        self.policy_noise, self.noise_clip = settings.policy_noise, settings.noise_clip

    def draws(self, sample: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """TD3's target-policy noise (one draw shared by the members, as TD3Loss draws it), or
        nothing: drawn outside :meth:`compute`, so a compiled ``compute`` consumes torch's global
        RNG exactly as eager does."""
        if not self.smoothing:
            return ()
        action = sample.get("action")
        noise = torch.randn(action.shape[1:], dtype=action.dtype, device=action.device) * self.policy_noise
        return (noise.clamp(-self.noise_clip, self.noise_clip),)

    def __call__(self, sample: TensorDictBase) -> TensorDict:
        return self.compute(sample, *self.draws(sample))

    def compute(self, sample: TensorDictBase, noise: torch.Tensor | None = None) -> TensorDict:
        """The losses given the draw of :meth:`draws` (no RNG: what ``train.compile`` compiles)."""
        obs, action = sample.get("observation"), sample.get("action")
        n = obs.shape[0]
        # actor: -Q1(s, pi(s)), the critics held fixed
        policy_action = torch.tanh(stacked_mlp(self.actor, obs, self.activation))
        loss_actor = -twin_q(self.critics, obs, policy_action, self.activation, detach=True)[:, 0].mean(1)
        # critics: TD(0) on the n-step sample, min over the target critics
        with torch.no_grad():
            next_obs = sample.get(("next", "observation"))
            next_action = torch.tanh(stacked_mlp(self.target_actor, next_obs, self.activation))
            if noise is not None:
                next_action = (next_action + noise).clamp(-1.0, 1.0)
            next_value = twin_q(self.target_critics, next_obs, next_action, self.activation).min(1).values  # [n, B]
            target = td0_target(self.params, sample, next_value)
        current = twin_q(self.critics, obs, action, self.activation)  # [n, 2, B]
        loss_qvalue = twin_critic_loss(self.distance, current, target)
        return TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_qvalue": loss_qvalue,
                "q_value": current.detach().reshape(n, -1).mean(1),
                "target_value": target.reshape(n, -1).mean(1),
            },
            batch_size=[n],
        )
