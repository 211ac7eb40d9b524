"""PBRL-SAC: a population of SAC agents trained as one vectorized model, plus the off-policy core
it shares with PBRL-DDPG (:class:`OffPolicyPopulation`).

Per member: actor, two critics and their target copies, ``log_alpha`` (learned toward the member's
own target entropy), three Adam optimizers (actor, critic, alpha) each with a per-member learning
rate and step count, observation statistics, and its own replay slice. The loss is TorchRL's
``SACLoss`` (v2: no value network, ``num_qvalue_nets=2``, min over the target critics) vmapped over
the stacked members by :class:`~pbrl_torchrl.objectives.stacked.StackedLoss`; its scalar
``_target_entropy`` and ``log_alpha`` become per-member ``[n]`` tensors there. n-step returns come
from the replay (:mod:`pbrl_torchrl.objectives.nstep`) through TorchRL's TD(0) estimator, which
raises ``gamma`` to ``steps_to_next_obs``.

Sampling noise inside the loss: ``vmap(randomness="same")`` (``"different"`` fails on
``TanhNormal``'s in-place ``normal_``) draws one standard-normal tensor per call and shares it
across members. Each member's gradient is still an ordinary single-member SAC estimate (its eps
are standard normal draws, fresh at every step); members only share the draw, like common random
numbers. The collection policy samples outside ``vmap``, independently per member and env.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, ValueEstimators

from pbrl_torchrl.checkpoint import load_plain_into_, to_plain
from pbrl_torchrl.data.replay import PopulationReplayBuffer
from pbrl_torchrl.modules.exploration import uniform_actions
from pbrl_torchrl.modules.normalizer import PopulationObservationNorm
from pbrl_torchrl.modules.policy import TanhOfLoc, copy_member_params_, make_mlp
from pbrl_torchrl.objectives.optim import PopulationAdam, clip_grad_norm_per_member_, finite_per_member, zero_members_
from pbrl_torchrl.objectives.stacked import StackedLoss
from pbrl_torchrl.population.hyperparameters import Hyperparameter, HyperparameterSpace
from pbrl_torchrl.population.layout import as_member_major


# -- settings and spaces ---------------------------------------------------------------------------
@dataclass
class OffPolicySettings:
    """Non-mutated settings shared by PBRL-SAC and PBRL-DDPG (the paper's Table II defaults)."""

    hidden: list[int] = field(default_factory=lambda: [512, 256, 128])
    activation: str = "elu"
    batch_size: int = 4096  # per member, per gradient step
    buffer_size: int = 1_000_000  # transitions per member
    epochs: int = 4  # gradient steps per collected batch
    gamma: float = 0.99
    n_step: int = 3
    tau: float = 0.05
    warmup_steps: int = 32  # per-env steps of uniform random actions; updates start after them
    max_grad_norm: float = 0.0  # 0 = no clipping; otherwise per member and per network
    normalize_observations: bool = True
    loss_function: str = "l2"
    reward_scale: float = 1.0
    final_obs_fraction: float = 0.02  # side ring for final observations of truncated steps
    checkpoint_replay: bool = False  # store the replay contents in state_dict() (large)
    metrics_batch: int = 256  # samples used for the q-value / entropy diagnostics


@dataclass
class SACSettings(OffPolicySettings):
    initial_alpha: float = 1.0
    alpha_lr: float = 0.005
    log_std_min: float = -5.0
    log_std_max: float = 5.0


def sac_hyperparameter_space(
    actor_lr: tuple[float, float, float] = (1e-4, 1e-3, 1e-4),
    critic_lr: tuple[float, float, float] = (1e-4, 1e-3, 1e-4),
    target_entropy: tuple[float, float, float] = (-20.0, -10.0, -20.0),
) -> HyperparameterSpace:
    """The paper's PBRL-SAC space (Table II): (low, high, baseline default) per key."""
    return HyperparameterSpace(
        [
            Hyperparameter("actor_lr", *actor_lr, scale="linear", target="optimizer"),
            Hyperparameter("critic_lr", *critic_lr, scale="linear", target="optimizer"),
            Hyperparameter("target_entropy", *target_entropy, scale="linear", target="loss"),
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


def make_tanh_normal_actor(obs_dim: int, action_dim: int, hidden: Sequence[int], activation: str,
                           log_std_min: float = -5.0, log_std_max: float = 5.0) -> ProbabilisticActor:
    """``observation -> (loc, scale) -> TanhNormal`` on ``[-1, 1]`` (TorchRL's ProbabilisticActor)."""
    net = nn.Sequential(make_mlp(obs_dim, 2 * action_dim, hidden, activation), BoundedLogStdHead(log_std_min, log_std_max))
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0, "tanh_loc": False},
    )


def make_q_critic(obs_dim: int, action_dim: int, hidden: Sequence[int], activation: str) -> ValueOperator:
    """``(observation, action) -> state_action_value``."""
    return ValueOperator(make_mlp(obs_dim + action_dim, 1, hidden, activation), in_keys=["observation", "action"])


# -- helpers ---------------------------------------------------------------------------------------
def _first(key) -> str:
    return key[0] if isinstance(key, tuple) else key


@torch.no_grad()
def soft_update_(pairs: Sequence[tuple[torch.Tensor, torch.Tensor]], tau: float) -> None:
    """``target <- (1 - tau) * target + tau * online`` on stacked tensors, in place.

    TorchRL's ``SoftUpdate`` walks a *single* loss module's ``target_*`` parameters; the
    population's parameters live in the stacked TensorDict of a ``StackedLoss`` (the base loss only
    holds a template), so the same arithmetic (``lerp_`` by ``tau``) runs here over the stacked
    tensors, every member at once. Checked against ``SoftUpdate`` in tests/offpolicy.
    """
    if pairs:
        targets, online = zip(*pairs)
        torch._foreach_lerp_(list(targets), list(online), tau)


class OffPolicyPolicy(TensorDictModuleBase):
    """Collection policy: per-member normalization and vmapped actor, exploration outside ``vmap``.

    Reads ``observation`` flat ``[n * k, obs]`` (member blocks) or ``[n, k, obs]`` and writes
    ``action`` in the same layout. During warm-up (fewer than ``warmup_steps`` per-env steps stored)
    actions are uniform in ``[-1, 1]``; counted in stored steps, so with ``horizon > 1`` the warm-up
    is rounded up to whole collector batches.
    """

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, algo: "OffPolicyPopulation", deterministic: bool = False) -> None:
        super().__init__()
        self._algo = [algo]  # a list: the policy does not register the population as a submodule
        self.deterministic = deterministic

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        algo = self._algo[0]
        obs = tensordict.get("observation")
        lead = obs.shape[:-1]
        if not self.deterministic and algo.in_warmup:
            action = uniform_actions((*lead, algo.action_dim), generator=algo.generator, device=obs.device, dtype=obs.dtype)
        else:
            member_obs = obs.reshape(algo.num_members, -1, obs.shape[-1])
            action = algo.act(algo.normalizer.normalize(member_obs), deterministic=self.deterministic)
            action = torch.nan_to_num(action.reshape(*lead, -1), nan=0.0)  # a failed member must not break its envs
        tensordict.set("action", action)
        return tensordict


# -- the shared off-policy population --------------------------------------------------------------
class OffPolicyPopulation:
    """Everything PBRL-SAC and PBRL-DDPG share: stacked loss, per-member optimizers, target
    networks, observation statistics, per-member replay, the update loop, exploit state and
    checkpoints. Subclasses build the member loss, the optimizers and the action computation.

    Implements :class:`~pbrl_torchrl.population.PopulationAlgorithm`.
    """

    critic_key: str = "qvalue_network_params"
    loss_terms: tuple[str, ...] = ("loss_actor", "loss_qvalue")
    metric_names: tuple[str, ...] = ()

    def __init__(
        self,
        num_members: int,
        obs_dim: int,
        action_dim: int,
        envs_per_member: int,
        settings: OffPolicySettings,
        hyperparameters: TensorDict,
        *,
        space: HyperparameterSpace,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ) -> None:
        self.num_members = num_members
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.envs_per_member = envs_per_member
        self.settings = settings
        self.space = space
        self.space.check(hyperparameters)
        self.hyperparameters = hyperparameters.clone()
        self.device = torch.device(device)
        losses = []
        for i in range(num_members):
            torch.manual_seed(seed + i)
            losses.append(self._make_member_loss(i))
        self.loss = StackedLoss(losses, self._reduce_member_loss).to(self.device)
        self.params = self.loss.params
        self.normalizer = PopulationObservationNorm(num_members, obs_dim, enabled=settings.normalize_observations)
        self.replay = PopulationReplayBuffer(
            num_members, envs_per_member, obs_dim, action_dim, settings.buffer_size,
            n_step=settings.n_step, gamma=settings.gamma, final_obs_fraction=settings.final_obs_fraction, device=self.device,
        )
        self.optimizers: dict[str, PopulationAdam] = self._make_optimizers()
        self._target_pairs = self._find_target_pairs()
        self.generator = torch.Generator().manual_seed(seed + 10_007)
        # A member whose loss, gradients or parameters go non-finite stops updating and is flagged
        # here; PBT gives it fitness -inf and the next evolution replaces it (as in PopulationPPO).
        self.faults = TensorDict({"failed": torch.zeros(num_members, dtype=torch.bool)}, batch_size=[num_members])
        self.gradient_steps = 0
        self._vmapped_actor = torch.vmap(self._member_actor, (0, 0))
        self.apply_hyperparameters()

    # -- subclass hooks ------------------------------------------------------------------------
    def _make_member_loss(self, member: int):
        raise NotImplementedError

    def _make_optimizers(self) -> dict[str, PopulationAdam]:
        raise NotImplementedError

    def _reduce_member_loss(self, out: TensorDictBase, data: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError

    def act(self, member_obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions ``[n, B, act]`` for normalized observations ``[n, B, obs]``."""
        raise NotImplementedError

    def member_actor(self, member: int) -> nn.Module:
        """Member ``member``'s deterministic actor as a plain ``nn.Module`` on *normalized*
        observations, weights copied (for export and rollout views)."""
        raise NotImplementedError

    def _diagnostics(self, data: TensorDictBase) -> dict[str, torch.Tensor]:
        return {}

    def _extra_metrics(self) -> dict[str, torch.Tensor]:
        return {}

    # -- construction helpers ------------------------------------------------------------------
    def _parameters_under(self, prefix: str) -> list[torch.Tensor]:
        """The stacked trainable tensors whose key starts with ``prefix`` (e.g. ``actor_network_params``)."""
        return [
            p for key, p in self.params.items(True, True)
            if _first(key) == prefix and isinstance(p, nn.Parameter) and p.requires_grad
        ]

    def _find_target_pairs(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        pairs = []
        for key, target in self.params.items(True, True):
            head = _first(key)
            if head.startswith("target_"):
                source_key = (head[len("target_"):], *key[1:]) if isinstance(key, tuple) else head[len("target_"):]
                pairs.append((target.data, self.params.get(source_key).data))
        if not pairs:
            raise RuntimeError("the loss has no target parameters")
        return pairs

    def _member_actor(self, params: TensorDictBase, obs: torch.Tensor):
        with params.to_module(self.loss.base.actor_network):
            return self._actor_net(obs)

    @property
    def _actor_net(self) -> nn.Module:
        raise NotImplementedError

    # -- PopulationAlgorithm protocol ----------------------------------------------------------
    def policy(self, deterministic: bool = False) -> OffPolicyPolicy:
        """A TensorDict module for TorchRL collectors (``Collector(env, algo.policy())``)."""
        return OffPolicyPolicy(self, deterministic=deterministic)

    def member_state(self) -> Mapping[str, TensorDictBase]:
        """Weights and target weights (and ``log_alpha`` / loss buffers), every optimizer's
        moments, step and lr, the observation statistics, and the replay (member-major views)."""
        return {
            "params": self.params,
            **{f"optimizer_{name}": opt.state for name, opt in self.optimizers.items()},
            "normalizer": self.normalizer.state,
            "faults": self.faults,
            **self.replay.member_state(),
        }

    @property
    def failed(self) -> torch.Tensor:
        """``[n]`` bool: members whose updates were stopped by a non-finite loss, gradient or parameter."""
        return self.faults["failed"]

    def apply_hyperparameters(self) -> None:
        hp = self.hyperparameters
        self.optimizers["actor"].lr.copy_(hp["actor_lr"])
        self.optimizers["critic"].lr.copy_(hp["critic_lr"])

    @property
    def in_warmup(self) -> bool:
        return self.replay.written < self.settings.warmup_steps

    @property
    def ready(self) -> bool:
        """Whether :meth:`update` takes gradient steps (warm-up over and n-step windows stored)."""
        return not self.in_warmup and self.replay.can_sample()

    # -- training ------------------------------------------------------------------------------
    @torch.no_grad()
    def prepare(self, sample: TensorDictBase) -> TensorDictBase:
        """Normalizes a replay sample's observations (current statistics) and scales its rewards."""
        sample.set("observation", self.normalizer.normalize(sample.get("observation")))
        sample.set(("next", "observation"), self.normalizer.normalize(sample.get(("next", "observation"))))
        if self.settings.reward_scale != 1.0:
            sample.set(("next", "reward"), sample.get(("next", "reward")) * self.settings.reward_scale)
        return sample

    def gradient_step(self, data: TensorDictBase) -> TensorDict:
        """One gradient step of every member on ``data`` (``[n, B]``, prepared): loss, backward,
        optional per-member clipping, the actor/critic(/alpha) Adam steps, the soft target update.

        A member whose loss or gradients are non-finite is not updated (weights, targets and
        optimizer state unchanged), now or later, and is flagged in :attr:`failed`.
        """
        out = self.loss(data)
        total = sum(out[key] for key in self.loss_terms)
        for opt in self.optimizers.values():
            opt.zero_grad()
        total.sum().backward()  # members share no parameters: each gets its own gradient
        grads = [p.grad for opt in self.optimizers.values() for p in opt.params]
        healthy = ~self.failed & torch.isfinite(total.detach()).cpu() & finite_per_member(grads).cpu()
        zero_members_(grads, ~healthy)
        metrics = {key: out[key].detach() for key in out.keys()}
        if self.settings.max_grad_norm > 0:
            for name in ("actor", "critic"):
                metrics[f"grad_norm_{name}"] = clip_grad_norm_per_member_(self.optimizers[name].params, self.settings.max_grad_norm)
        active = None if bool(healthy.all()) else healthy
        for opt in self.optimizers.values():
            opt.step(active=active)
        if active is None:
            soft_update_(self._target_pairs, self.settings.tau)
        else:  # a stopped member's targets stay as they were
            keep = ~healthy.to(self.device)
            saved = [target[keep].clone() for target, _ in self._target_pairs]
            soft_update_(self._target_pairs, self.settings.tau)
            for (target, _), old in zip(self._target_pairs, saved):
                target[keep] = old
        params = [p for opt in self.optimizers.values() for p in opt.params]
        self.failed.copy_(~healthy | ~finite_per_member(params).cpu())
        self.gradient_steps += 1
        return TensorDict(metrics, batch_size=[self.num_members])

    def update(self, batch: TensorDictBase) -> TensorDict:
        """Stores a collected batch, then ``epochs`` gradient steps on fresh per-member replay samples.

        Returns per-member metrics (batch ``[n]``); losses and q-values are NaN during warm-up.
        """
        s = self.settings
        data = as_member_major(batch, self.num_members)
        self.replay.extend(data)
        obs = data.get("observation")
        self.normalizer.update(obs, members=~self.failed & finite_per_member([obs]).cpu())
        metrics: dict[str, torch.Tensor] = {}
        if self.ready:
            sums: dict[str, torch.Tensor] = {}
            for _ in range(s.epochs):
                sample = self.prepare(self.replay.sample(s.batch_size, generator=self.generator))
                out = self.gradient_step(sample)
                for key in out.keys():
                    sums[key] = sums.get(key, 0) + out[key].float()
            metrics = {key: value / s.epochs for key, value in sums.items()}
            metrics.update(self._diagnostics(sample[:, : s.metrics_batch]))
        nan = torch.full((self.num_members,), float("nan"))
        result = {name: metrics.get(name, nan).float().cpu() for name in self.metric_names}
        result["actor_lr"] = self.optimizers["actor"].lr.float().cpu()
        result["critic_lr"] = self.optimizers["critic"].lr.float().cpu()
        result["replay_transitions"] = torch.full((self.num_members,), float(len(self.replay)))
        result["lost_final_obs"] = self.replay.finals["lost_final_obs"].float().cpu()
        result["failed"] = self.failed.float()
        result.update({k: v.float().cpu() for k, v in self._extra_metrics().items()})
        return TensorDict(result, batch_size=[self.num_members])

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Plain tensors (``weights_only``-loadable). The replay contents are included only with
        ``settings.checkpoint_replay`` (they are ``len(replay) * bytes_per_transition`` per member)."""
        return {
            "params": to_plain(self.params),
            "optimizers": {name: to_plain(opt.state) for name, opt in self.optimizers.items()},
            "normalizer": to_plain(self.normalizer.state),
            "faults": to_plain(self.faults),
            "hyperparameters": to_plain(self.hyperparameters),
            "generator": self.generator.get_state(),
            "gradient_steps": torch.tensor(self.gradient_steps),
            "replay": self.replay.state_dict(include_data=self.settings.checkpoint_replay),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`; without stored replay data the buffers restart empty (and
        the warm-up runs again)."""
        load_plain_into_(self.params, state["params"])
        for name, opt in self.optimizers.items():
            load_plain_into_(opt.state, state["optimizers"][name])
        load_plain_into_(self.normalizer.state, state["normalizer"])
        load_plain_into_(self.faults, state["faults"])
        load_plain_into_(self.hyperparameters, state["hyperparameters"])
        self.generator.set_state(state["generator"])
        self.gradient_steps = int(state["gradient_steps"])
        self.replay.load_state_dict(state["replay"])
        self.apply_hyperparameters()


# -- PBRL-SAC --------------------------------------------------------------------------------------
class PopulationSAC(OffPolicyPopulation):
    """``n`` SAC members as one stacked model (actor lr, critic lr and target entropy mutable).

    Args:
        num_members: population size ``n``.
        obs_dim, action_dim: flat observation and action sizes (actions in [-1, 1]).
        envs_per_member: ``k`` envs per member (the replay's layout).
        settings: non-mutated settings (:class:`SACSettings`).
        hyperparameters: ``TensorDict`` of batch ``[n]`` with the keys of ``space``.
        space: the mutable hyperparameters (default: :func:`sac_hyperparameter_space`).
        seed: member ``i``'s weights are initialised under ``torch.manual_seed(seed + i)``.
    """

    critic_key = "qvalue_network_params"
    loss_terms = ("loss_actor", "loss_qvalue", "loss_alpha")
    metric_names = ("loss_actor", "loss_qvalue", "loss_alpha", "q_value", "entropy", "grad_norm_actor", "grad_norm_critic")

    def __init__(self, num_members: int, obs_dim: int, action_dim: int, envs_per_member: int, settings: SACSettings,
                 hyperparameters: TensorDict, *, space: HyperparameterSpace | None = None, seed: int = 0,
                 device: str | torch.device = "cpu") -> None:
        super().__init__(num_members, obs_dim, action_dim, envs_per_member, settings, hyperparameters,
                         space=space or sac_hyperparameter_space(), seed=seed, device=device)
        if settings.max_grad_norm <= 0:
            self.metric_names = tuple(m for m in self.metric_names if not m.startswith("grad_norm"))
        self._vmapped_diag = torch.vmap(self._member_diagnostics, (0, 0, 0, 0))

    def _make_member_loss(self, member: int) -> SACLoss:
        s = self.settings
        actor = make_tanh_normal_actor(self.obs_dim, self.action_dim, s.hidden, s.activation, s.log_std_min, s.log_std_max)
        critic = make_q_critic(self.obs_dim, self.action_dim, s.hidden, s.activation)
        return make_sac_loss(actor, critic, float(self.hyperparameters["target_entropy"][member]), s)

    def _make_optimizers(self) -> dict[str, PopulationAdam]:
        return {
            "actor": PopulationAdam(self._parameters_under("actor_network_params"), lr=self.hyperparameters["actor_lr"]),
            "critic": PopulationAdam(self._parameters_under("qvalue_network_params"), lr=self.hyperparameters["critic_lr"]),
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
        mlp = make_mlp(self.obs_dim, 2 * self.action_dim, s.hidden, s.activation)
        copy_member_params_(mlp, self.params["actor_network_params"]["module", "0", "module", "0"], member)
        return nn.Sequential(mlp, TanhOfLoc()).eval()  # tanh of the mean, as act(deterministic=True)

    def act(self, member_obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        loc, scale = self._vmapped_actor(self.params["actor_network_params"], member_obs)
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


def make_sac_loss(actor: ProbabilisticActor, critic: ValueOperator, target_entropy: float, settings: SACSettings,
                  reduction: str = "none") -> SACLoss:
    """TorchRL's ``SACLoss`` as the population uses it (also the oracle tests' reference)."""
    kwargs = {"scalar_output_mode": "exclude"} if reduction == "none" else {}
    loss = SACLoss(
        actor, critic, num_qvalue_nets=2, loss_function=settings.loss_function, alpha_init=settings.initial_alpha,
        target_entropy=target_entropy, delay_qvalue=True, reduction=reduction, **kwargs,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=settings.gamma)
    _ = loss.target_entropy  # creates the lazily registered `_target_entropy` buffer, so it is stacked
    return loss
