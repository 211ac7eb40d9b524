"""PBRL-DDPG: a population of deterministic actor-critic agents with mixed exploration.

Per member: a deterministic tanh actor, its critic(s) and target copies, actor and critic Adam
optimizers with per-member learning rates, observation statistics and its own replay slice. The
mutable hyperparameters are the two learning rates and the mixed-exploration bounds
``sigma_min``/``sigma_max`` (read by :class:`~pbrl_torchrl.modules.exploration.MixedGaussianNoise`
at every env step).

Critic (``double_q``):
- ``True`` (default; the paper: "double Q-learning"): TorchRL's ``TD3Loss`` with two critics and
  the min over the target critics. Target policy smoothing (TD3) is the ``target_policy_smoothing``
  option (``policy_noise``, ``noise_clip``); off, the target action is the target actor's, so the
  loss is DDPG with clipped double Q. TorchRL's TD3 actor loss uses the first critic.
- ``False``: TorchRL's ``DDPGLoss`` (one critic, ``delay_actor=True`` so it vmaps).
Both are vmapped over the stacked members by :class:`~pbrl_torchrl.objectives.stacked.StackedLoss`;
the smoothing noise inside ``vmap(randomness="same")`` is one draw shared by the members (see
:mod:`pbrl_torchrl.objectives.offpolicy`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import Actor
from torchrl.objectives import DDPGLoss, TD3Loss, ValueEstimators

from pbrl_torchrl.modules.exploration import MixedGaussianNoise
from pbrl_torchrl.modules.policy import copy_member_params_, make_mlp
from pbrl_torchrl.objectives.fused_mlp import ACTIVATIONS, stacked_mlp
from pbrl_torchrl.objectives.fused_td3 import FusedTD3Loss
from pbrl_torchrl.objectives.offpolicy import OffPolicyPopulation
from pbrl_torchrl.objectives.optim import PopulationAdam
from pbrl_torchrl.objectives.settings import DDPGSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population.hyperparameters import Hyperparameter, HyperparameterSpace


def ddpg_hyperparameter_space(
    actor_lr: tuple[float, float, float] = (1e-4, 1e-3, 1e-4),
    critic_lr: tuple[float, float, float] = (1e-4, 1e-3, 1e-4),
    sigma_min: tuple[float, float, float] = (0.01, 0.1, 0.01),
    sigma_max: tuple[float, float, float] = (0.5, 1.0, 1.0),
) -> HyperparameterSpace:
    """The paper's PBRL-DDPG space (Table II): (low, high, baseline default) per key."""
    return HyperparameterSpace(
        [
            Hyperparameter("actor_lr", *actor_lr, scale="linear"),
            Hyperparameter("critic_lr", *critic_lr, scale="linear"),
            Hyperparameter("sigma_min", *sigma_min, scale="linear"),
            Hyperparameter("sigma_max", *sigma_max, scale="linear"),
        ]
    )


def make_deterministic_actor(obs_dim: int, action_dim: int, hidden: Sequence[int], activation: str) -> Actor:
    """``observation -> tanh(MLP) = action`` in ``[-1, 1]`` (TorchRL's ``Actor``)."""
    return deterministic_actor(make_mlp(obs_dim, action_dim, hidden, activation), action_dim)


def deterministic_actor(body: nn.Module, action_dim: int) -> Actor:
    """``observation -> tanh(body) = action`` in ``[-1, 1]`` for any body giving ``[..., act]``."""
    net = nn.Sequential(body, nn.Tanh())
    return Actor(net, in_keys=["observation"], out_keys=["action"], spec=Bounded(-1.0, 1.0, shape=(action_dim,)))


def make_ddpg_loss(actor: Actor, critic, settings: DDPGSettings, reduction: str = "none"):
    """The TorchRL loss the population vmaps (also the oracle tests' reference)."""
    if settings.double_q:
        loss = TD3Loss(
            actor,
            critic,
            bounds=(-1.0, 1.0),
            num_qvalue_nets=2,
            policy_noise=settings.policy_noise if settings.target_policy_smoothing else 0.0,
            noise_clip=settings.noise_clip,
            loss_function=settings.loss_function,
            delay_actor=True,
            delay_qvalue=True,
            reduction=reduction,
        )
    else:
        if settings.target_policy_smoothing:
            raise ValueError("target_policy_smoothing needs double_q=True (TorchRL's DDPGLoss has no smoothing)")
        loss = DDPGLoss(
            actor, critic, loss_function=settings.loss_function, delay_actor=True, delay_value=True, reduction=reduction
        )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=settings.gamma)
    return loss


class PopulationDDPG(OffPolicyPopulation):
    """``n`` DDPG members as one stacked model (actor lr, critic lr, sigma_min, sigma_max mutable).

    Built from an :class:`~pbrl_torchrl.objectives.spec.AlgorithmSpec` with :class:`DDPGSettings`
    (default space: :func:`ddpg_hyperparameter_space`).
    """

    loss_terms = ("loss_actor", "loss_qvalue")
    metric_names = ("loss_actor", "loss_qvalue", "q_value", "target_value", "grad_norm_actor", "grad_norm_critic")

    def __init__(self, spec: AlgorithmSpec) -> None:
        settings: DDPGSettings = spec.settings
        self.critic_key = "qvalue_network_params" if settings.double_q else "value_network_params"
        super().__init__(spec, default_space=ddpg_hyperparameter_space())
        num_members = self.num_members
        if settings.max_grad_norm <= 0 and "max_grad_norm" not in self.tuned:
            self.metric_names = tuple(m for m in self.metric_names if not m.startswith("grad_norm"))
        self.noise = MixedGaussianNoise(self, num_members, generator=self.generator)

    def _fused_loss(self) -> FusedTD3Loss | None:
        # the same loss as batched matmuls; single-critic DDPG has only TorchRL's
        return FusedTD3Loss(self.params, self.settings) if self.settings.double_q else None

    def _fused_section(self) -> str:
        return "ddpg" + ("" if self.settings.double_q else " (with double_q: true)")

    def _fused_actor_forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(stacked_mlp(self.update_loss.actor, obs, ACTIVATIONS[self.settings.activation]))

    def _make_member_loss(self, member: int):
        body, critic = self._member_networks(member, self.action_dim, "the action before its tanh")
        return make_ddpg_loss(deterministic_actor(body, self.action_dim), critic, self.settings)

    def _make_optimizers(self) -> dict[str, PopulationAdam]:
        return {
            "actor": PopulationAdam(
                self._parameters_under("actor_network_params"), lr=self.hyperparameters["actor_lr"]
            ),
            "critic": PopulationAdam(self._parameters_under(self.critic_key), lr=self.hyperparameters["critic_lr"]),
        }

    @property
    def _actor_net(self) -> nn.Module:
        return self.loss.base.actor_network.module  # Sequential(MLP, Tanh)

    def _reduce_member_loss(self, out: TensorDictBase, data: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        critic_loss = out["loss_qvalue"] if "loss_qvalue" in out.keys() else out["loss_value"]
        return TensorDict(
            {
                "loss_actor": out["loss_actor"].mean(),
                "loss_qvalue": critic_loss.mean(),
                "q_value": out["pred_value"].mean(),
                "target_value": out["target_value"].mean(),
            }
        )

    def member_actor(self, member: int) -> nn.Module:
        s = self.settings
        stacked = self.params["actor_network_params"]["module", "0"]
        if self.spec.actor_network is not None:
            return nn.Sequential(self._user_actor_copy(stacked, member), nn.Tanh()).eval()
        mlp = make_mlp(self.obs_dim, self.action_dim, s.hidden, s.activation)
        copy_member_params_(mlp, stacked, member)
        return nn.Sequential(mlp, nn.Tanh()).eval()

    def act(self, member_obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        action = self.policy_forward(member_obs)
        return action if deterministic else self.noise.add_noise(action)

    def noise_sigmas(self) -> torch.Tensor:
        """Current per-env noise scales ``[n, k]``."""
        return self.noise.sigmas(self.envs_per_member)

    def _extra_metrics(self) -> dict[str, torch.Tensor]:
        hp = self.hyperparameters
        return {"sigma_min": hp["sigma_min"], "sigma_max": hp["sigma_max"]}
