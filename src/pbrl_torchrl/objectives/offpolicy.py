"""The off-policy core PBRL-SAC and PBRL-DDPG share (:class:`OffPolicyPopulation`).

Per member: actor, critics and their target copies, per-network Adam optimizers with per-member
learning rates and step counts, observation statistics and its own replay slice. The member loss
(a TorchRL loss module) is vmapped over the stacked members by
:class:`~pbrl_torchrl.objectives.stacked.StackedLoss`; n-step returns come from the replay
(:mod:`pbrl_torchrl.data.nstep`). Subclasses (:mod:`~pbrl_torchrl.objectives.sac`,
:mod:`~pbrl_torchrl.objectives.ddpg`) build the member loss, the optimizers and the action.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.modules import ValueOperator

from pbrl_torchrl.checkpoint import load_plain_into_, to_plain
from pbrl_torchrl.data.replay import PopulationReplayBuffer
from pbrl_torchrl.errors import UnsupportedEnvError
from pbrl_torchrl.modules.exploration import uniform_actions
from pbrl_torchrl.modules.policy import PopulationPolicy, finite_actions, make_mlp
from pbrl_torchrl.modules.user_networks import build_member_network, check_output_size, copy_member_state_
from pbrl_torchrl.objectives.base import StackedPopulation
from pbrl_torchrl.objectives.compile import CompilableCall
from pbrl_torchrl.objectives.optim import PopulationAdam
from pbrl_torchrl.objectives.settings import OffPolicySettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.objectives.update_step import OptimizerGroup, UpdateStep, soft_update_, trainable_of
from pbrl_torchrl.population.hyperparameters import HyperparameterSpace
from pbrl_torchrl.population.layout import as_member_major

__all__ = ["OffPolicySettings", "OffPolicyPolicy", "OffPolicyPopulation", "make_q_critic", "soft_update_"]


# -- networks --------------------------------------------------------------------------------------
def make_q_critic(obs_dim: int, action_dim: int, hidden: Sequence[int], activation: str) -> ValueOperator:
    """``(observation, action) -> state_action_value``."""
    return ValueOperator(make_mlp(obs_dim + action_dim, 1, hidden, activation), in_keys=["observation", "action"])


# -- helpers ---------------------------------------------------------------------------------------
def _first(key) -> str:
    return key[0] if isinstance(key, tuple) else key


class OffPolicyPolicy(PopulationPolicy):
    """Collection policy: per-member normalization and vmapped actor, exploration outside ``vmap``.

    Writes ``action`` in the layout of ``observation``. During warm-up (fewer than ``warmup_steps``
    per-env steps stored) actions are uniform in ``[-1, 1]``; counted in stored steps, so with
    ``horizon > 1`` the warm-up is rounded up to whole collector batches.
    """

    out_keys = ["action"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        algo = self.algo
        obs = tensordict.get("observation")
        lead = obs.shape[:-1]
        if not self.deterministic and algo.in_warmup:
            action = uniform_actions(
                (*lead, algo.action_dim), generator=algo.generator, device=obs.device, dtype=obs.dtype
            )
        else:
            action = algo.act(self.member_observations(obs), deterministic=self.deterministic)
            action = finite_actions(action.reshape(*lead, -1))  # a failed member must not break its envs
        tensordict.set("action", action)
        return tensordict


# -- the shared off-policy population --------------------------------------------------------------
class OffPolicyPopulation(StackedPopulation):
    """Everything PBRL-SAC and PBRL-DDPG share: stacked loss, per-member optimizers, target
    networks, observation statistics, per-member replay, the update loop, exploit state and
    checkpoints. Subclasses build the member loss, the optimizers and the action computation.

    Implements :class:`~pbrl_torchrl.population.PopulationAlgorithm`.
    """

    #: member axis of each :meth:`state_dict` entry not on axis 0 (None: population-level); the
    #: replay storage is time-major ``[S, n, k, ...]``
    STATE_MEMBER_AXES = {"generator": None, "gradient_steps": None, "replay.written": None, "replay.data": 1}
    critic_key: str = "qvalue_network_params"
    loss_terms: tuple[str, ...] = ("loss_actor", "loss_qvalue")
    #: ``train.compile: auto``'s break-even (update steps): none measured for SAC and DDPG, whose
    #: one-graph step takes 0.67-0.74x the eager one at the recipes' shapes (docs/benchmarks.md,
    #: "The one step of every algorithm"), so auto keeps them eager; train.compile=update compiles
    COMPILE_BREAK_EVEN: int | None = None
    #: the settings this algorithm applies per member when a space tunes them
    APPLIES_TUNED_SETTINGS: tuple[str, ...] = ("gamma", "tau", "max_grad_norm", "alpha_lr", "initial_alpha")
    metric_names: tuple[str, ...] = ()

    def __init__(self, spec: AlgorithmSpec, *, default_space: HyperparameterSpace) -> None:
        if spec.discrete_actions:
            raise UnsupportedEnvError(
                f"{type(self).__name__} acts in a continuous [-1, 1]^d: discrete actions are PPO's only"
            )
        self.envs_per_member = envs_per_member = spec.envs_per_member
        self._build_members(spec, default_space)
        settings, num_members, obs_dim, action_dim = self.settings, self.num_members, self.obs_dim, self.action_dim
        self.replay = PopulationReplayBuffer(
            num_members,
            envs_per_member,
            obs_dim,
            action_dim,
            settings.buffer_size,
            n_step=settings.n_step,
            gamma=settings.gamma,
            final_obs_fraction=settings.final_obs_fraction,
            device=self.device,
        )
        if "gamma" in self.tuned:  # each member's discount of its own n-step windows [n, B, N]
            self.replay.gamma = self.tuned_values("gamma", (1, 1))
        self.optimizers: dict[str, PopulationAdam] = self._make_optimizers()
        self._target_pairs = self._find_target_pairs()
        self.gradient_steps = 0
        self._vmapped_actor = torch.vmap(self._member_actor, (0, 0))
        # the update's loss, chosen once: a subclass's batched-matmul loss, or TorchRL's own loss
        # module under vmap (the reference, and the path of any other network)
        # the fused losses know the package's MLPs only; the user's networks take TorchRL's loss
        fused = self._fused_loss() if settings.fused_update and not spec.user_networks else None
        self.update_path = "fused" if fused is not None else "torchrl"
        if fused is not None:
            self.update_loss, loss_fn, why = fused, fused.step_loss, None
            self._step_inputs, self._draws = fused.inputs, fused.draws
            reads = fused.buffer_keys
        else:
            reads = ()  # TorchRL's loss reads the live parameters itself
            self.update_loss = self.loss
            loss_fn = lambda p, sample, draws: self.loss(sample)  # noqa: E731 - reads the live weights
            self._step_inputs, self._draws = (lambda sample: sample), (lambda sample: ())
            why = "TorchRL's loss modules under vmap do not trace in one graph " + (
                "(the user's own networks take that path)"
                if spec.user_networks
                else f"({self._fused_section()}.fused_update: true compiles)"
            )
        self.update_step = UpdateStep(
            loss_fn,
            self.params,
            [OptimizerGroup(name, opt, clip=name in ("actor", "critic")) for name, opt in self.optimizers.items()],
            self.failed,
            loss_terms=self.loss_terms,
            # a tuned setting is each member's [n], written in place by apply_hyperparameters
            max_grad_norm=self.tuned_values("max_grad_norm")
            if "max_grad_norm" in self.tuned
            else settings.max_grad_norm,
            targets=self._target_pairs,
            tau=self.tuned_values("tau") if "tau" in self.tuned else settings.tau,
            check_params=True,
            reads=reads,
            not_compilable=why,
        )
        # the collection policy's network: the vmapped actor, or (train.compile=all) a compiled fused forward
        self.policy_forward = CompilableCall(
            lambda obs: self._vmapped_actor(self.params["actor_network_params"], obs),
            self._fused_actor_forward if fused is not None else None,
        )
        self.apply_hyperparameters()

    # -- subclass hooks ------------------------------------------------------------------------
    def _make_optimizers(self) -> dict[str, PopulationAdam]:
        raise NotImplementedError

    def _fused_loss(self):
        """The batched-matmul loss of the update (``step_loss``, ``inputs``, ``draws``), or None
        where the algorithm has none for its settings: TorchRL's loss under vmap then."""
        return None

    def _fused_section(self) -> str:
        return type(self).__name__

    def _fused_actor_forward(self, obs: torch.Tensor):
        """The actor's forward as batched matmuls (what ``train.compile=all`` compiles)."""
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
    def _member_networks(self, member: int, actor_outputs: int, actor_what: str) -> tuple[nn.Module, ValueOperator]:
        """Member ``member``'s actor body (normalized observation -> ``actor_outputs``) and Q
        network (``(observation, action) -> value``, as a ``ValueOperator``): the spec's own
        networks (built per member, sizes checked once) or the package's MLPs, in that order."""
        s, spec = self.settings, self.spec
        body = (
            build_member_network(spec.actor_network, "actor_network")
            if spec.actor_network is not None
            else make_mlp(self.obs_dim, actor_outputs, s.hidden, s.activation)
        )
        q = (
            build_member_network(spec.critic_network, "critic_network")
            if spec.critic_network is not None
            else make_mlp(self.obs_dim + self.action_dim, 1, s.hidden, s.activation)
        )
        if member == 0 and spec.user_networks:
            check_output_size(body, "actor_network", self.obs_dim, actor_outputs, actor_what)
            check_output_size(q, "critic_network", (self.obs_dim, self.action_dim), 1, "the Q value")
        return body, ValueOperator(q, in_keys=["observation", "action"])

    def _user_actor_copy(self, stacked: TensorDictBase, member: int) -> nn.Module:
        """A copy of the user's actor network holding member ``member``'s state."""
        return copy_member_state_(copy.deepcopy(self._actor_net[0]), stacked, member)

    def _parameters_under(self, prefix: str) -> list[torch.Tensor]:
        """The stacked trainable tensors whose key starts with ``prefix`` (e.g. ``actor_network_params``)."""
        return trainable_of(self.params, prefix)

    def _find_target_pairs(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        pairs = []
        for key, target in self.params.items(True, True):
            head = _first(key)
            if head.startswith("target_"):
                source_key = (head[len("target_") :], *key[1:]) if isinstance(key, tuple) else head[len("target_") :]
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

    def _optimizer_member_states(self) -> dict[str, TensorDictBase]:
        return {f"optimizer_{name}": opt.state for name, opt in self.optimizers.items()}

    def _extra_member_state(self) -> dict[str, TensorDictBase | torch.Tensor]:
        return dict(self.replay.member_state())  # member-major views of the replay storage

    def apply_hyperparameters(self) -> None:
        hp = self.hyperparameters
        self.optimizers["actor"].lr.copy_(hp["actor_lr"])
        self.optimizers["critic"].lr.copy_(hp["critic_lr"])
        for name in self.tuned:  # the tuned settings, where the update step reads them
            if name == "alpha_lr":
                self.optimizers["alpha"].lr.copy_(hp[name])
            elif (
                name == "gamma"
            ):  # the loss's TD target (its value estimator's stacked buffer) and the replay's returns
                self.params[("_value_estimator", "gamma")].data.copy_(self.tuned_values(name))
                self.replay.gamma.copy_(self.tuned_values(name, (1, 1)))
            elif name in ("tau", "max_grad_norm"):
                getattr(self.update_step, name).copy_(self.tuned_values(name))
            # initial_alpha starts log_alpha at construction; afterwards log_alpha is trained state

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
        """One gradient step of every member on ``data`` (``[n, B]``, prepared): :attr:`update_step`
        (the loss's gradients, the fault mask, optional per-member clipping, the actor/critic(/alpha)
        Adam steps, the soft target update).

        A member whose loss, gradients or parameters go non-finite is not updated (weights, targets
        and optimizer state unchanged), now or later, and is flagged in :attr:`failed`.
        """
        out, _, norms = self.update_step(self._step_inputs(data), self._draws(data))
        self.gradient_steps += 1
        return TensorDict({**out, **norms}, batch_size=[self.num_members])

    def update(self, batch: TensorDictBase) -> TensorDict:
        """Stores a collected batch, then ``epochs`` gradient steps on fresh per-member replay samples.

        Returns per-member metrics (batch ``[n]``); losses and q-values are NaN during warm-up.
        """
        s = self.settings
        data = as_member_major(batch, self.num_members)
        self.replay.extend(data)
        obs = data.get("observation")
        self.normalizer.update(obs, members=self._finite_rows(obs))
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

    # -- checkpoints (the replay contents only with ``settings.checkpoint_replay``: they are
    # ``len(replay) * bytes_per_transition`` per member; without them the buffers restart empty
    # and the warm-up runs again) ---------------------------------------------------------------
    def _optimizer_state_dict(self) -> dict:
        return {"optimizers": {name: to_plain(opt.state) for name, opt in self.optimizers.items()}}

    def _load_optimizer_state_dict(self, state: dict) -> None:
        for name, opt in self.optimizers.items():
            load_plain_into_(opt.state, state["optimizers"][name])

    def _extra_state_dict(self) -> dict:
        return {
            "gradient_steps": torch.tensor(self.gradient_steps),
            "replay": self.replay.state_dict(include_data=self.settings.checkpoint_replay),
        }

    def _load_extra_state_dict(self, state: dict) -> None:
        self.gradient_steps = int(state["gradient_steps"])
        self.replay.load_state_dict(state["replay"])
