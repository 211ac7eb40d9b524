"""PBRL-PPO: a population of PPO agents trained as one vectorized model.

Per member: its own weights, observation statistics, Adam moments and step count, KL-adaptive
learning rate, and three mutable hyperparameters (KL threshold, entropy coefficient, actor
variance). The loss is TorchRL's ``ClipPPOLoss`` vmapped over the stacked members; advantages come
from TorchRL's ``GAE`` on ``[n, envs, time]`` data; minibatches are drawn per member from that
member's own data only.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.modules import IndependentNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.trainers import OptimizationStepper

from pbrl_torchrl.checkpoint import load_plain_into_, to_plain
from pbrl_torchrl.errors import UnsupportedEnvError
from pbrl_torchrl.modules.policy import (
    OneHotArgmax,
    PopulationPolicy,
    categorical_actor,
    copy_member_params_,
    finite_actions,
    gaussian_actor,
    gaussian_entropy,
    log_std_entropy,
    make_gaussian_actor,
    make_mlp,
    make_value_critic,
)
from pbrl_torchrl.modules.user_networks import build_member_network, check_output_size, copy_member_state_
from pbrl_torchrl.objectives.base import StackedPopulation
from pbrl_torchrl.objectives.compile import CompilableCall
from pbrl_torchrl.objectives.fused_mlp import ACTIVATIONS, stacked_mlp
from pbrl_torchrl.objectives.fused_ppo import FusedPPOLoss
from pbrl_torchrl.objectives.lr_schedule import adapt_learning_rate
from pbrl_torchrl.objectives.optim import PopulationAdam
from pbrl_torchrl.objectives.ppo_categorical import PopulationCategoricalPolicy, categorical_entropy
from pbrl_torchrl.objectives.settings import PPOSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.objectives.stacked import find_key
from pbrl_torchrl.objectives.update_step import OptimizerGroup, UpdateStep
from pbrl_torchrl.population.hyperparameters import Hyperparameter, HyperparameterSpace
from pbrl_torchrl.population.layout import as_member_major


def ppo_hyperparameter_space(
    kl_threshold: tuple[float, float, float] = (0.008, 0.016, 0.016),
    entropy_coeff: tuple[float, float, float] = (1e-4, 1e-3, 1e-3),
    actor_variance: tuple[float, float, float] = (0.3, 1.0, 1.0),
    action_std: str = "fixed",
    discrete: bool = False,
) -> HyperparameterSpace:
    """The paper's PBRL-PPO space (Table I): (low, high, baseline default) per key.

    ``action_std="fixed"`` (the paper's released code): ``actor_variance`` is the Gaussian's
    variance, and PBT mutates it. The policy entropy is then a constant, so the entropy term
    shifts the loss value by ``-entropy_coeff * H`` but has no gradient: ``entropy_coeff`` is drawn
    and inherited but not mutated (``tests/objectives/test_ppo_learned_std.py`` shows it changes no
    gradient). ``action_std="learned"``: the variance is a learned log-std that ``actor_variance``
    only initialises (not mutated: exploit copies the parent's log-std), and ``entropy_coeff`` acts
    and is mutated. ``discrete=True`` (a categorical policy, ``objectives/ppo_categorical.py``):
    ``kl_threshold`` and ``entropy_coeff``, both mutated; no variance.
    """
    if discrete:
        return HyperparameterSpace(
            [
                Hyperparameter("kl_threshold", *kl_threshold, scale="linear"),
                Hyperparameter("entropy_coeff", *entropy_coeff, scale="linear"),
            ]
        )
    learned = action_std == "learned"
    return HyperparameterSpace(
        [
            Hyperparameter("kl_threshold", *kl_threshold, scale="linear"),
            Hyperparameter("entropy_coeff", *entropy_coeff, scale="linear", mutable=learned),
            Hyperparameter("actor_variance", *actor_variance, scale="linear", mutable=not learned),
        ]
    )


def update_path(settings: PPOSettings, spec: AlgorithmSpec) -> str:
    """Which loss the update runs: ``"fused"`` (batched matmuls: the package's MLPs with
    ``fused_update: true``) or ``"torchrl"`` (TorchRL's ``ClipPPOLoss`` under vmap: the user's
    own networks, or ``fused_update: false``)."""
    return "fused" if settings.fused_update and not spec.user_networks and not spec.discrete_actions else "torchrl"


def minibatch_split(frames_per_member: int, minibatch_size: int) -> tuple[int, int]:
    """``(rows, minibatches)`` per member and epoch of a PPO update: minibatches of
    ``minibatch_size`` rows (all of them when fewer), as many as fit."""
    rows = min(minibatch_size, frames_per_member)
    return rows, max(frames_per_member // rows, 1)


class PopulationGaussianPolicy(PopulationPolicy):
    """Collection policy: per-member normalization, vmapped actor mean and scale, Gaussian sampling.

    Reads ``observation`` shaped ``[n, k, obs]`` or flat ``[n * k, obs]`` (member blocks) and writes
    ``action``, ``action_log_prob`` and ``loc`` in the same layout. Sampling happens outside
    ``vmap`` so each member and env gets independent noise.
    """

    out_keys = ["action", "action_log_prob", "loc"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        lead = obs.shape[:-1]
        loc, scale = self.algo.actor_mean_and_scale(self.member_observations(obs))
        dist = IndependentNormal(loc, scale)
        # a failed member's NaN must not reach the simulator (its log-probs stay NaN: only its own update sees them)
        action = finite_actions(loc if self.deterministic else dist.sample())
        log_prob = dist.log_prob(action)
        tensordict.set("action", action.reshape(*lead, -1))
        tensordict.set("action_log_prob", log_prob.reshape(lead))
        tensordict.set("loc", loc.reshape(*lead, -1))
        return tensordict


class PopulationPPO(StackedPopulation):
    """``n`` PPO members as one stacked model; implements :class:`~pbrl_torchrl.population.PopulationAlgorithm`.

    Built from an :class:`~pbrl_torchrl.objectives.spec.AlgorithmSpec` with :class:`PPOSettings`
    (default space: :func:`ppo_hyperparameter_space` for the settings' ``action_std``).
    """

    #: ``train.compile: auto`` compiles the step for a run that plans at least this many update
    #: steps: the largest break-even measured on the package's PPO recipes (8,687 steps, the
    #: pendulum's small steps; 1,701-5,542 on the others, a cold compile included), rounded up, so no
    #: recipe's step loses time by compiling (docs/benchmarks.md, "Does compiling pay on a recipe's budget?")
    COMPILE_BREAK_EVEN: int | None = 9_000
    #: the settings this algorithm applies per member when a space tunes them: every one PPOSettings
    #: lists (a plugin's settings subclass that lists more is refused those, not ignored)
    APPLIES_TUNED_SETTINGS: tuple[str, ...] = PPOSettings.TUNABLE_SETTINGS

    def __init__(self, spec: AlgorithmSpec) -> None:
        settings: PPOSettings = spec.settings
        self.discrete = spec.discrete_actions
        if self.discrete and settings.action_std == "learned":
            raise UnsupportedEnvError(
                "ppo.action_std: 'learned' sets a Gaussian's log-std; a discrete-action env's categorical policy has "
                "none (leave it 'fixed')"
            )
        self.learned_std = settings.action_std == "learned" and not self.discrete
        self._build_members(spec, ppo_hyperparameter_space(action_std=settings.action_std, discrete=self.discrete))
        self._actor_params_key = "actor_network_params"
        # the fixed variance (a buffer PBT rewrites) or the learned log-std (a trained parameter); none for logits
        self._variance_key = (
            None
            if self.discrete
            else find_key(self.params, "log_std" if self.learned_std else "variance", under="actor_network_params")
        )
        self._actor_mean_module = self.loss.base.actor_network.module[0]
        self.gae = GAE(gamma=settings.gamma, lmbda=settings.gae_lambda, value_network=None, differentiable=False)
        # a tuned discount or lambda: each member's, as a [n, 1, 1, 1] buffer broadcasting over its
        # [k, T, 1] data (TorchRL's GAE then takes its tensor-gamma path)
        for name, buffer in (("gamma", "gamma"), ("gae_lambda", "lmbda")):
            if name in self.tuned:
                setattr(self.gae, buffer, self.tuned_values(name, (1, 1, 1)))
        # a tuned max_grad_norm: each member's [n], written in place by apply_hyperparameters
        max_grad_norm = self.tuned_values("max_grad_norm") if "max_grad_norm" in self.tuned else settings.max_grad_norm
        # a tuned initial_lr starts each member's learning rate (the KL schedule adapts it from there)
        initial_lr = self.hyperparameters["initial_lr"] if "initial_lr" in self.tuned else settings.initial_lr
        self.optimizer = PopulationAdam(self.loss.trainable_parameters(), lr=initial_lr)
        self._vmapped_mean = torch.vmap(self._member_mean_and_scale, (0, 0))
        self._vmapped_value = torch.vmap(self._member_value, (0, 0))
        # the update's loss, chosen once: batched matmuls over the same stacked parameters, or
        # TorchRL's ClipPPOLoss under vmap (the reference, and the path of any other network)
        self.update_path = update_path(settings, spec)
        if self.update_path == "fused":
            fused = FusedPPOLoss(self.params, settings, self._variance_key, self.learned_std, self.tuned)
            self.minibatch_loss, self._step_inputs, loss_fn, why = fused, fused.inputs, fused.step_loss, None
            reads = fused.buffer_keys
        else:
            reads = ()  # TorchRL's loss reads the live parameters itself
            self.minibatch_loss, self._step_inputs = self.loss, (lambda minibatch: minibatch)
            loss_fn = lambda p, minibatch, draws: self.loss(minibatch)  # noqa: E731 - reads the live weights
            why = "TorchRL's loss modules under vmap do not trace in one graph " + (
                "(the user's own networks take that path)"
                if spec.user_networks
                else "(discrete actions take that path)"
                if self.discrete
                else "(ppo.fused_update: true compiles)"
            )
        self.update_step = UpdateStep(
            loss_fn,
            self.params,
            [OptimizerGroup("ppo", self.optimizer, clip=True)],
            self.failed,
            loss_terms=("loss_objective", "loss_critic", "loss_entropy"),
            max_grad_norm=max_grad_norm,
            reads=reads,
            not_compilable=why,
        )
        # the collection policy's network: the vmapped actor, or (train.compile=all) its batched matmuls compiled
        self.policy_forward = CompilableCall(
            lambda obs: self._vmapped_mean(self.params[self._actor_params_key], obs),
            self._fused_mean_and_scale if self.update_path == "fused" else None,
        )
        self.apply_hyperparameters()

    # -- construction ------------------------------------------------------------------------
    def _make_member_loss(self, member: int) -> ClipPPOLoss:
        s, spec = self.settings, self.spec
        variance = None if self.discrete else float(self.hyperparameters["actor_variance"][member])
        if spec.user_networks or self.discrete:  # the user's networks, the package's MLP for one not given
            mean = (
                build_member_network(spec.actor_network, "actor_network")
                if spec.actor_network is not None
                else make_mlp(self.obs_dim, self.action_dim, s.hidden, s.activation)
            )
            value = (
                build_member_network(spec.critic_network, "critic_network")
                if spec.critic_network is not None
                else make_mlp(self.obs_dim, 1, s.hidden, s.activation)
            )
            if member == 0:
                what = "the logits of the actions" if self.discrete else "the Gaussian's mean"
                check_output_size(mean, "actor_network", self.obs_dim, self.action_dim, what)
                check_output_size(value, "critic_network", self.obs_dim, 1, "the state value")
            actor = (
                categorical_actor(mean)
                if self.discrete
                else gaussian_actor(mean, self.action_dim, variance, learned_std=self.learned_std)
            )
            critic = ValueOperator(value, in_keys=["observation"])
        else:
            actor = make_gaussian_actor(
                self.obs_dim, self.action_dim, s.hidden, s.activation, variance, learned_std=self.learned_std
            )
            critic = make_value_critic(self.obs_dim, s.hidden, s.activation)
        # entropy_bonus=False: TorchRL's entropy path has a data-dependent branch (isfinite check)
        # that vmap cannot trace; a state-independent Gaussian's entropy is analytic (and, with a
        # learned log-std, differentiable) and is added in _reduce_member_loss from the loss's own
        # entropy_coeff buffer instead.
        return ClipPPOLoss(
            actor,
            critic,
            clip_epsilon=s.clip_epsilon,
            entropy_bonus=False,
            # a tuned coefficient needs the buffer, which TorchRL registers only for a nonzero one
            # (apply_hyperparameters writes each member's value into it)
            critic_coeff=1.0 if "critic_coeff" in self.tuned else s.critic_coeff,
            loss_critic_type=s.loss_critic_type,
            normalize_advantage=s.normalize_advantage,
            reduction="none",
        )

    def _reduce_member_loss(self, out: TensorDictBase, data: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        if self.discrete:  # the mean entropy of the member's policy over the minibatch's observations
            entropy = categorical_entropy(
                self._member_logits(params[self._actor_params_key], data["observation"])
            ).mean()
        else:
            scale = params.get(self._variance_key)
            entropy = log_std_entropy(scale) if self.learned_std else gaussian_entropy(scale, self.action_dim)
        return TensorDict(
            {
                "loss_objective": out["loss_objective"].mean(),
                "loss_critic": out["loss_critic"].mean(),
                "loss_entropy": -params["entropy_coeff"] * entropy,
                "entropy": entropy.detach(),
                "kl_approx": out["kl_approx"].detach(),
                "clip_fraction": out["clip_fraction"].detach(),
            }
        )

    # -- functional pieces (run inside vmap) ---------------------------------------------------
    def _member_mean_and_scale(self, params: TensorDictBase, obs: torch.Tensor):
        with params.to_module(self.loss.base.actor_network):
            return self._actor_mean_module.module(obs)

    def _member_logits(self, actor_params: TensorDictBase, obs: torch.Tensor) -> torch.Tensor:
        with actor_params.to_module(self.loss.base.actor_network):
            return self._actor_mean_module.module(obs)

    def actor_logits(self, member_obs: torch.Tensor) -> torch.Tensor:
        """A discrete-action population's logits ``[n, B, A]`` for normalized ``[n, B, obs]``."""
        return self.policy_forward(member_obs)

    def _member_value(self, params: TensorDictBase, obs: torch.Tensor) -> torch.Tensor:
        critic = self.loss.base.critic_network
        with params.to_module(critic):
            return critic.module(obs)

    def _fused_mean_and_scale(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor's mean and scale as batched matmuls over the stacked weights (the arithmetic
        of the vmapped actor): what ``train.compile=all`` compiles."""
        loss = self.minibatch_loss
        loc = stacked_mlp(loss.actor, obs, ACTIVATIONS[self.settings.activation])
        scale_param = self.params.get(self._variance_key)  # the learned log-std [n, act] or the fixed variance [n]
        scale = scale_param.exp().unsqueeze(1) if self.learned_std else scale_param.sqrt().view(-1, 1, 1)
        return loc, scale.expand_as(loc)

    def actor_mean_and_scale(self, member_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``member_obs`` is normalized, ``[n, B, obs]``; returns loc and scale ``[n, B, act]``."""
        return self.policy_forward(member_obs)

    def values(self, member_obs: torch.Tensor) -> torch.Tensor:
        return self._vmapped_value(self.params["critic_network_params"], member_obs)

    def member_actor(self, member: int) -> nn.Module:
        """Member ``member``'s deterministic actor (the Gaussian mean) as a plain single-member
        ``nn.Module`` on *normalized* observations, weights copied (for export and rollout views)."""
        s = self.settings
        if self.discrete:  # logits -> the one-hot of the most likely action
            network = copy.deepcopy(self._actor_mean_module.module)
            stacked = self.params["actor_network_params"]["module", "0", "module"]
            return nn.Sequential(copy_member_state_(network, stacked, member), OneHotArgmax()).eval()
        stacked = self.params["actor_network_params"]["module", "0", "module", "0"]
        if self.spec.actor_network is not None:  # a copy of the user's network with the member's state
            return copy_member_state_(copy.deepcopy(self._actor_mean_module.module[0]), stacked, member).eval()
        mlp = make_mlp(self.obs_dim, self.action_dim, s.hidden, s.activation)
        return copy_member_params_(mlp, stacked, member).eval()

    def policy(self, deterministic: bool = False) -> PopulationPolicy:
        """A TensorDict module for TorchRL collectors (``Collector(env, ppo.policy())``)."""
        if self.discrete:
            return PopulationCategoricalPolicy(self, deterministic=deterministic)
        return PopulationGaussianPolicy(self, deterministic=deterministic)

    # -- PopulationMembers protocol -------------------------------------------------------------
    def _optimizer_member_states(self) -> dict[str, TensorDictBase]:
        return {"optimizer": self.optimizer.state}

    def _optimizer_state_dict(self) -> dict:
        return {"optimizer": to_plain(self.optimizer.state)}

    def _load_optimizer_state_dict(self, state: dict) -> None:
        load_plain_into_(self.optimizer.state, state["optimizer"])

    def apply_hyperparameters(self) -> None:
        hp = self.hyperparameters
        self.params["entropy_coeff"].data.copy_(hp["entropy_coeff"].to(self.params["entropy_coeff"].dtype))
        if self._variance_key is not None and not self.learned_std:  # a learned log-std is trained, never written
            variance = self.params.get(self._variance_key)
            variance.data.copy_(hp["actor_variance"].to(variance.dtype))
        # the tuned settings, where the loss (its buffers), GAE and the update step read them
        for name in self.tuned:
            if name in ("clip_epsilon", "critic_coeff"):
                self.params[name].data.copy_(self.tuned_values(name))
            elif name in ("gamma", "gae_lambda"):
                getattr(self.gae, "gamma" if name == "gamma" else "lmbda").copy_(self.tuned_values(name, (1, 1, 1)))
            elif name == "max_grad_norm":
                self.update_step.max_grad_norm.copy_(self.tuned_values(name))
            # initial_lr starts the optimizer's lr at construction; afterwards the lr is trained state

    @property
    def learning_rate(self) -> torch.Tensor:
        return self.optimizer.lr

    # -- training -----------------------------------------------------------------------------
    @torch.no_grad()
    def prepare(self, batch: TensorDictBase) -> TensorDictBase:
        """Member-major copy of ``batch`` with normalized observations, advantages and value targets.

        Normalization uses the statistics the collection policy used (they are updated after the
        update), so log-probabilities stay consistent with what the actor saw.
        """
        batch = as_member_major(batch, self.num_members)
        data = batch.select(
            "observation",
            "action",
            "action_log_prob",
            ("next", "observation"),
            ("next", "reward"),
            ("next", "done"),
            ("next", "terminated"),
        ).clone()
        data.set("observation", self.normalizer.normalize(data["observation"]))
        data.set(("next", "observation"), self.normalizer.normalize(data["next", "observation"]))
        if self.settings.reward_scale != 1.0:
            data.set(("next", "reward"), data["next", "reward"] * self.settings.reward_scale)
        n = self.num_members
        flat = lambda x: x.reshape(n, -1, x.shape[-1])  # noqa: E731
        data.set("state_value", self.values(flat(data["observation"])).reshape(*data.batch_size, 1))
        data.set(("next", "state_value"), self.values(flat(data["next", "observation"])).reshape(*data.batch_size, 1))
        self.gae(data)
        return data

    def train_step(self, minibatch: TensorDictBase) -> tuple[TensorDict, torch.Tensor, torch.Tensor]:
        """One optimisation step of every member on ``minibatch`` ``[n, mb]`` (:attr:`update_step`:
        the loss's gradients, per-member clipping, the fault mask, Adam). Returns the losses, the
        gradient norms before clipping (0 for a member not stepped) and the members stepped."""
        out, active, norms = self.update_step(self._step_inputs(minibatch))
        return TensorDict(dict(out), batch_size=[self.num_members]), norms["grad_norm_ppo"], active

    def update(self, batch: TensorDictBase) -> TensorDict:
        """One PPO iteration (epochs x per-member minibatches) on a collected batch.

        Returns per-member metrics (batch ``[n]``): losses, KL, clip fraction, grad norm, lr.
        A member whose loss or gradients are non-finite on a step is not updated on that step
        (nor afterwards) and is flagged in :attr:`failed`; the other members are unaffected.
        """
        s = self.settings
        raw_obs = as_member_major(batch, self.num_members).get("observation")
        data = self.prepare(batch).reshape(self.num_members, -1)
        per_member = data.batch_size[1]
        mb, num_minibatches = minibatch_split(per_member, s.minibatch_size)
        members = torch.arange(self.num_members).unsqueeze(1)
        params = self.optimizer.params
        sums: dict[str, torch.Tensor] = {}
        grad_norm_sum = torch.zeros(self.num_members, device=self.device)
        steps = 0
        for _ in range(s.epochs):
            order = torch.argsort(torch.rand(self.num_members, per_member, generator=self.generator), dim=1)
            for j in range(num_minibatches):
                idx = order[:, j * mb : (j + 1) * mb]
                minibatch = data[members, idx]
                out, norms, _ = self.train_step(minibatch)
                grad_norm_sum += norms
                for key, value in out.items():
                    sums[key] = sums.get(key, 0) + value.detach()
                steps += 1
        self._flag_failures_(~self.failed, params)  # parameters that went non-finite
        metrics = TensorDict({k: v / steps for k, v in sums.items()}, batch_size=[self.num_members])
        metrics["grad_norm"] = grad_norm_sum / steps
        new_lr = adapt_learning_rate(
            self.optimizer.lr,
            metrics["kl_approx"],
            self.hyperparameters["kl_threshold"],
            factor=s.lr_factor,
            min_lr=s.min_lr,
            max_lr=s.max_lr,
        )
        self.optimizer.lr.copy_(torch.where(self.failed, self.optimizer.lr, new_lr))
        metrics["lr"] = self.optimizer.lr.clone()
        metrics["failed"] = self.failed.clone().float()
        self.normalizer.update(raw_obs, members=self._finite_rows(raw_obs))
        return metrics


class PopulationPPOStepper(OptimizationStepper):
    """Runs :meth:`PopulationPPO.update` as the optimisation step of TorchRL's ``Trainer``.

    TorchRL's default stepper sums the losses and clips the gradient norm globally, which would
    let one member's gradient scale every other member's; this stepper keeps clipping per member.
    Use it with ``optim_steps_per_batch=1``: one call is a whole PPO iteration (epochs x minibatches).
    """

    def __init__(self, ppo: PopulationPPO) -> None:
        self.ppo = ppo
        self.last_metrics: TensorDict | None = None

    def step(self, trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        metrics = self.ppo.update(sub_batch)
        self.last_metrics = metrics
        return metrics.apply(lambda x: x.float().mean(), batch_size=[])
