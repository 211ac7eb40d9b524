"""PBRL-SAC: a population of SAC agents trained as one vectorized model (on the off-policy core
shared with PBRL-DDPG, :class:`~pbrl_torchrl.objectives.offpolicy.OffPolicyPopulation`).

Per member: actor, two critics and their target copies, ``log_alpha`` (learned toward the member's
own target entropy), three Adam optimizers (actor, critic, alpha) each with a per-member learning
rate and step count, observation statistics, and its own replay slice. The loss is TorchRL's
``SACLoss`` (v2: no value network, ``num_qvalue_nets=2``, min over the target critics) vmapped over
the stacked members by :class:`~pbrl_torchrl.objectives.stacked.StackedLoss`; its scalar
``_target_entropy`` and ``log_alpha`` become per-member ``[n]`` tensors there. n-step returns come
from the replay (:mod:`pbrl_torchrl.data.nstep`) through TorchRL's TD(0) estimator, which
raises ``gamma`` to ``steps_to_next_obs``.

Sampling noise inside the loss: ``vmap(randomness="same")`` (``"different"`` fails on
``TanhNormal``'s in-place ``normal_``) draws one standard-normal tensor per call and shares it
across members. Each member's gradient is still an ordinary single-member SAC estimate (its eps
are standard normal draws, fresh at every step); members only share the draw, like common random
numbers. The collection policy samples outside ``vmap``, independently per member and env.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, ValueEstimators

from pbrl_torchrl.modules.policy import TanhOfLoc, copy_member_params_, make_mlp
from pbrl_torchrl.objectives.fused_sac import FusedSACLoss
from pbrl_torchrl.objectives.offpolicy import OffPolicyPopulation
from pbrl_torchrl.objectives.optim import PopulationAdam
from pbrl_torchrl.objectives.settings import SACSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population.hyperparameters import Hyperparameter, HyperparameterSpace


# -- settings and spaces ---------------------------------------------------------------------------
def sac_hyperparameter_space(
    actor_lr: tuple[float, float, float] = (1e-4, 1e-3, 1e-4),
    critic_lr: tuple[float, float, float] = (1e-4, 1e-3, 1e-4),
    target_entropy: tuple[float, float, float] = (-20.0, -10.0, -20.0),
) -> HyperparameterSpace:
    """The paper's PBRL-SAC space (Table II): (low, high, baseline default) per key."""
    return HyperparameterSpace(
        [
            Hyperparameter("actor_lr", *actor_lr, scale="linear"),
            Hyperparameter("critic_lr", *critic_lr, scale="linear"),
            Hyperparameter("target_entropy", *target_entropy, scale="linear"),
        ]
    )


# -- networks --------------------------------------------------------------------------------------
class BoundedLogStdHead(nn.Module):
    """Splits ``[..., 2 * act]`` into ``loc`` and ``scale = exp(log_std)``, with ``log_std`` squashed
    smoothly into ``[log_std_min, log_std_max]`` (tanh rescaling, gradients everywhere)."""

    def __init__(self, log_std_min: float = -5.0, log_std_max: float = 5.0) -> None:
        super().__init__()
        if not log_std_min < log_std_max:
            raise ValueError(f"log_std_min ({log_std_min}) must be < log_std_max ({log_std_max})")
        self.log_std_min = float(log_std_min)
        self.log_std_max = float(log_std_max)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, raw = x.chunk(2, dim=-1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(raw) + 1)
        return loc, log_std.exp()


def make_tanh_normal_actor(
    obs_dim: int,
    action_dim: int,
    hidden: Sequence[int],
    activation: str,
    log_std_min: float = -5.0,
    log_std_max: float = 5.0,
) -> ProbabilisticActor:
    """``observation -> (loc, scale) -> TanhNormal`` on ``[-1, 1]`` (TorchRL's ProbabilisticActor)."""
    return tanh_normal_actor(make_mlp(obs_dim, 2 * action_dim, hidden, activation), log_std_min, log_std_max)


def tanh_normal_actor(body: nn.Module, log_std_min: float = -5.0, log_std_max: float = 5.0) -> ProbabilisticActor:
    """Any body giving ``[..., 2 * act]`` (the mean and the raw log-std) under SAC's bounded
    log-std head and TanhNormal on ``[-1, 1]``."""
    net = nn.Sequential(body, BoundedLogStdHead(log_std_min, log_std_max))
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0, "tanh_loc": False},
    )


# -- PBRL-SAC --------------------------------------------------------------------------------------
class PopulationSAC(OffPolicyPopulation):
    """``n`` SAC members as one stacked model (actor lr, critic lr and target entropy mutable).

    Built from an :class:`~pbrl_torchrl.objectives.spec.AlgorithmSpec` with :class:`SACSettings`
    (default space: :func:`sac_hyperparameter_space`).
    """

    critic_key = "qvalue_network_params"
    loss_terms = ("loss_actor", "loss_qvalue", "loss_alpha")
    metric_names = (
        "loss_actor",
        "loss_qvalue",
        "loss_alpha",
        "q_value",
        "entropy",
        "grad_norm_actor",
        "grad_norm_critic",
    )

    def __init__(self, spec: AlgorithmSpec) -> None:
        super().__init__(spec, default_space=sac_hyperparameter_space())
        settings = self.settings
        if settings.max_grad_norm <= 0 and "max_grad_norm" not in self.tuned:
            self.metric_names = tuple(m for m in self.metric_names if not m.startswith("grad_norm"))
        self._vmapped_diag = torch.vmap(self._member_diagnostics, (0, 0, 0, 0))

    def _fused_loss(self) -> FusedSACLoss:
        return FusedSACLoss(self.params, self.settings)  # the same loss as batched matmuls

    def _fused_section(self) -> str:
        return "sac"

    def _fused_actor_forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.update_loss.loc_and_scale(self.update_loss.actor, obs)

    def _make_member_loss(self, member: int) -> SACLoss:
        s = self.settings
        body, critic = self._member_networks(member, 2 * self.action_dim, "the mean and the raw log-std, concatenated")
        actor = tanh_normal_actor(body, s.log_std_min, s.log_std_max)
        initial_alpha = (
            float(self.hyperparameters["initial_alpha"][member]) if "initial_alpha" in self.tuned else s.initial_alpha
        )
        return make_sac_loss(
            actor, critic, float(self.hyperparameters["target_entropy"][member]), s, initial_alpha=initial_alpha
        )

    def _make_optimizers(self) -> dict[str, PopulationAdam]:
        return {
            "actor": PopulationAdam(
                self._parameters_under("actor_network_params"), lr=self.hyperparameters["actor_lr"]
            ),
            "critic": PopulationAdam(
                self._parameters_under("qvalue_network_params"), lr=self.hyperparameters["critic_lr"]
            ),
            "alpha": PopulationAdam([self.params["log_alpha"]], lr=self.settings.alpha_lr),
        }

    @property
    def _actor_net(self) -> nn.Module:
        return self.loss.base.actor_network.module[0].module  # Sequential(MLP, BoundedLogStdHead)

    def _reduce_member_loss(self, out: TensorDictBase, data: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        return TensorDict(
            {
                "loss_actor": out["loss_actor"].mean(),
                "loss_qvalue": out["loss_qvalue"].mean(),
                "loss_alpha": out["loss_alpha"].mean(),
                "alpha": params["log_alpha"].detach().exp(),
            }
        )

    def apply_hyperparameters(self) -> None:
        super().apply_hyperparameters()
        target = self.params["_target_entropy"]
        target.data.copy_(self.hyperparameters["target_entropy"].to(target.dtype))

    @property
    def alpha(self) -> torch.Tensor:
        return self.params["log_alpha"].detach().exp()

    def member_actor(self, member: int) -> nn.Module:
        s = self.settings
        stacked = self.params["actor_network_params"]["module", "0", "module", "0"]
        if self.spec.actor_network is not None:
            return nn.Sequential(self._user_actor_copy(stacked, member), TanhOfLoc()).eval()
        mlp = make_mlp(self.obs_dim, 2 * self.action_dim, s.hidden, s.activation)
        copy_member_params_(mlp, stacked, member)
        return nn.Sequential(mlp, TanhOfLoc()).eval()  # tanh of the mean, as act(deterministic=True)

    def act(self, member_obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        loc, scale = self.policy_forward(member_obs)
        if deterministic:
            return torch.tanh(loc)
        eps = torch.randn(loc.shape, generator=self.generator, dtype=loc.dtype).to(loc.device)
        return torch.tanh(loc + scale * eps)  # a TanhNormal(loc, scale) sample on [-1, 1]

    # diagnostics: min-Q of replayed (s, a) and a one-sample entropy estimate, no grad
    def _member_diagnostics(self, params: TensorDictBase, obs: torch.Tensor, action: torch.Tensor, eps: torch.Tensor):
        base = self.loss.base
        q_net = base.qvalue_network.module
        qs = []
        for j in range(base.num_qvalue_nets):
            with params["qvalue_network_params"][j].to_module(base.qvalue_network):
                qs.append(q_net(obs, action))
        q = torch.stack(qs).min(0).values.mean()
        with params["actor_network_params"].to_module(base.actor_network):
            loc, scale = self._actor_net(obs)
        u = loc + scale * eps
        normal_lp = (-0.5 * eps.pow(2) - scale.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_det = (2 * (math.log(2.0) - u - nn.functional.softplus(-2 * u))).sum(-1)  # log(1 - tanh(u)^2)
        return q, -(normal_lp - log_det).mean()

    @torch.no_grad()
    def _diagnostics(self, data: TensorDictBase) -> dict[str, torch.Tensor]:
        obs, action = data.get("observation"), data.get("action")
        eps = torch.randn(action.shape, generator=self.generator, dtype=action.dtype).to(action.device)
        q, entropy = self._vmapped_diag(self.params, obs, action, eps)
        return {"q_value": q, "entropy": entropy}

    def _extra_metrics(self) -> dict[str, torch.Tensor]:
        return {"alpha": self.alpha, "alpha_lr": self.optimizers["alpha"].lr}


def make_sac_loss(
    actor: ProbabilisticActor,
    critic: ValueOperator,
    target_entropy: float,
    settings: SACSettings,
    reduction: str = "none",
    initial_alpha: float | None = None,
) -> SACLoss:
    """TorchRL's ``SACLoss`` as the population uses it (also the oracle tests' reference)."""
    kwargs = {"scalar_output_mode": "exclude"} if reduction == "none" else {}
    loss = SACLoss(
        actor,
        critic,
        num_qvalue_nets=2,
        loss_function=settings.loss_function,
        alpha_init=settings.initial_alpha if initial_alpha is None else initial_alpha,
        target_entropy=target_entropy,
        delay_qvalue=True,
        reduction=reduction,
        **kwargs,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=settings.gamma)
    _ = loss.target_entropy  # creates the lazily registered `_target_entropy` buffer, so it is stacked
    return loss
