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
    layer_keys,
    layers_of,
    stacked_layers,
    stacked_mlp,
    td0_target,
    twin_critic_loss,
    twin_q,
)
from pbrl_torchrl.objectives.fused_sac import INPUT_KEYS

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
        self.actor = stacked_layers(params, self.ACTOR)  # the live layers (the policy forward reads them)
        self.actor_keys = layer_keys(params, self.ACTOR)
        self.target_actor_keys = layer_keys(params, self.TARGET_ACTOR)
        self.critic_keys = layer_keys(params, self.CRITICS)
        self.target_critic_keys = layer_keys(params, self.TARGET_CRITICS)
        # the untrained tensors step_loss reads (the update step passes only these)
        self.buffer_keys = (("_value_estimator", "gamma"),) + tuple(
            k for pair in self.target_actor_keys + self.target_critic_keys for k in pair
        )
        self.activation = ACTIVATIONS[settings.activation]
        self.distance = DISTANCES[settings.loss_function]
        self.smoothing = settings.target_policy_smoothing
        self.policy_noise, self.noise_clip = settings.policy_noise, settings.noise_clip

    def draws(self, sample: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """TD3's target-policy noise (one draw shared by the members, as TD3Loss draws it), or
        nothing: drawn outside the update step, so a compiled step consumes torch's global RNG
        exactly as eager does."""
        if not self.smoothing:
            return ()
        action = sample.get("action")
        noise = torch.randn(action.shape[1:], dtype=action.dtype, device=action.device) * self.policy_noise
        return (noise.clamp(-self.noise_clip, self.noise_clip),)

    def inputs(self, sample: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """What the update step hands :meth:`step_loss`: the sample's :data:`INPUT_KEYS`."""
        return tuple(sample.get(key) for key in INPUT_KEYS)

    def __call__(self, sample: TensorDictBase) -> TensorDict:
        return self.compute(sample, *self.draws(sample))

    def compute(self, sample: TensorDictBase, noise: torch.Tensor | None = None) -> TensorDict:
        """The losses on the live parameters given the draw of :meth:`draws`."""
        draws = () if noise is None else (noise,)
        out = self.step_loss(dict(self.params.items(True, True)), self.inputs(sample), draws)
        return TensorDict(out, batch_size=[sample.batch_size[0]])

    def step_loss(self, p, inputs: tuple[torch.Tensor, ...], draws: tuple[torch.Tensor, ...] = ()) -> dict:
        """The losses as the update step takes them (:data:`~pbrl_torchrl.objectives.update_step.LossFn`):
        ``p`` maps the stacked-parameter keys to the tensors to differentiate; no RNG inside."""
        obs, action, next_obs, reward, terminated, steps_to_next_obs = inputs
        n = obs.shape[0]
        critics = layers_of(p, self.critic_keys)
        # actor: -Q1(s, pi(s)), the critics held fixed
        policy_action = torch.tanh(stacked_mlp(layers_of(p, self.actor_keys), obs, self.activation))
        loss_actor = -twin_q(critics, obs, policy_action, self.activation, detach=True)[:, 0].mean(1)
        # critics: TD(0) on the n-step sample, min over the target critics
        with torch.no_grad():
            next_action = torch.tanh(stacked_mlp(layers_of(p, self.target_actor_keys), next_obs, self.activation))
            if draws:
                next_action = (next_action + draws[0]).clamp(-1.0, 1.0)
            target_critics = layers_of(p, self.target_critic_keys)
            next_value = twin_q(target_critics, next_obs, next_action, self.activation).min(1).values  # [n, B]
            target = td0_target(p[("_value_estimator", "gamma")], reward, terminated, steps_to_next_obs, next_value)
        current = twin_q(critics, obs, action, self.activation)  # [n, 2, B]
        loss_qvalue = twin_critic_loss(self.distance, current, target)
        return {
            "loss_actor": loss_actor,
            "loss_qvalue": loss_qvalue,
            "q_value": current.detach().reshape(n, -1).mean(1),
            "target_value": target.reshape(n, -1).mean(1),
        }
