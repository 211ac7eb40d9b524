"""One member of a population as a plain ``nn.Module``: ``obs -> deterministic action``.

Used by the training loop's rollout views and by ``pbrl export`` (which writes it with
``torch.export``); it lives here, below both, so the recipes never import the deployment tools.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

__all__ = ["ExportedPolicy", "member_module", "member_policy"]


class ExportedPolicy(nn.Module):
    """``obs -> actor(clamp((obs - mean) / std, -clip, clip))``: one member, normalization folded in."""

    def __init__(self, actor: nn.Module, mean: torch.Tensor, std: torch.Tensor, clip: float | None) -> None:
        super().__init__()
        self.actor = actor
        self.register_buffer("mean", mean.to(torch.float32))
        self.register_buffer("std", std.to(torch.float32))
        self.clip = clip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs - self.mean) / self.std
        if self.clip is not None:
            x = x.clamp(-self.clip, self.clip)
        return self.actor(x)


def member_module(algo, member: int) -> ExportedPolicy:
    """The live member ``member`` of ``algo`` as a plain ``nn.Module`` (weights copied)."""
    if not 0 <= member < algo.num_members:
        raise ValueError(f"member {member} is out of range for a population of {algo.num_members}")
    norm = algo.normalizer
    if norm.enabled:
        mean = norm.state["mean"][member].to(torch.float32)
        std = (norm.state["var"][member].to(torch.float32) + norm.eps).sqrt()
        clip = float(norm.clip)
    else:
        mean, std, clip = torch.zeros(algo.obs_dim), torch.ones(algo.obs_dim), None
    return ExportedPolicy(algo.member_actor(member), mean, std, clip).eval()


def member_policy(algo, member: int) -> TensorDictModule:
    """Member ``member`` as a TensorDict module, ``observation -> action`` (deterministic, the
    normalizer folded in, weights copied): a policy for ``env.rollout`` or a TorchRL collector."""
    return TensorDictModule(member_module(algo, member), in_keys=["observation"], out_keys=["action"])
