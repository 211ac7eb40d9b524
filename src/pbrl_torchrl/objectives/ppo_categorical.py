"""Discrete actions for PBRL-PPO: a one-hot categorical policy over the members' logits.

An env whose action spec is TorchRL's ``OneHot`` (gymnasium ``Discrete`` spaces through
``make_env`` or ``GymEnv``) gets a ``ProbabilisticActor`` with ``OneHotCategorical`` per member
(``modules.policy.categorical_actor``), trained by TorchRL's ``ClipPPOLoss`` under vmap. The
hyperparameters are PPO's ``kl_threshold`` and ``entropy_coeff``, which acts here (the entropy of
a categorical policy has a gradient), so it is mutated; there is no ``actor_variance``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from pbrl_torchrl.modules.policy import PopulationPolicy

__all__ = ["PopulationCategoricalPolicy", "categorical_entropy", "sample_one_hot"]


def categorical_entropy(logits: torch.Tensor) -> torch.Tensor:
    """``[..., A] -> [...]``: the entropy of ``softmax(logits)``, differentiable in the logits."""
    log_p = torch.log_softmax(logits, dim=-1)
    return -(log_p.exp() * log_p).sum(-1)


def sample_one_hot(logits: torch.Tensor, deterministic: bool, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """One-hot actions ``[..., A]`` drawn from (or, deterministic, the argmax of) ``logits`` and
    their log-probabilities ``[...]``. A row with any non-finite logit (a failed member's) draws
    uniformly, so its envs keep stepping; its log-probabilities stay non-finite, which only its
    own update sees."""
    broken = ~torch.isfinite(logits).all(-1, keepdim=True)
    finite = torch.where(broken, torch.zeros((), dtype=logits.dtype), logits)
    if deterministic:
        index = finite.argmax(-1)
    else:
        probs = torch.softmax(finite, dim=-1)
        index = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1).reshape(probs.shape[:-1])
    log_prob = torch.log_softmax(logits, dim=-1).gather(-1, index.unsqueeze(-1)).squeeze(-1)
    return torch.nn.functional.one_hot(index, logits.shape[-1]).to(dtype), log_prob


class PopulationCategoricalPolicy(PopulationPolicy):
    """Collection policy of a discrete-action population: per-member normalization, the vmapped
    logits, one-hot sampling. Reads ``observation`` ``[n * k, obs]`` (member blocks) or ``[n, k,
    obs]``; writes ``action`` (one-hot, int64 as TorchRL's ``OneHot`` spec), ``action_log_prob``
    and ``logits`` in the same layout."""

    out_keys = ["action", "action_log_prob", "logits"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        lead = obs.shape[:-1]
        logits = self.algo.actor_logits(self.member_observations(obs))
        action, log_prob = sample_one_hot(logits, self.deterministic, torch.int64)
        tensordict.set("action", action.reshape(*lead, -1))
        tensordict.set("action_log_prob", log_prob.reshape(lead))
        tensordict.set("logits", logits.reshape(*lead, -1))
        return tensordict
