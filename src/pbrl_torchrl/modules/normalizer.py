"""Per-member running observation statistics.

TorchRL's ``VecNorm``/``ObservationNorm`` keep one set of statistics for a whole env batch; a
population needs one per member (each member normalizes with what it has seen, and exploit copies
the statistics with the weights), so the statistics here carry a leading member dimension.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from pbrl_torchrl.population.layout import by_member


class PopulationObservationNorm:
    """Running mean/variance per member over every non-member batch dimension (parallel Welford)."""

    def __init__(
        self, num_members: int, obs_dim: int, *, clip: float = 10.0, eps: float = 1e-8, enabled: bool = True
    ) -> None:
        self.num_members = num_members
        self.obs_dim = obs_dim
        self.clip = clip
        self.eps = eps
        self.enabled = enabled
        self.state = TensorDict(
            {
                "mean": torch.zeros(num_members, obs_dim, dtype=torch.float64),
                "var": torch.ones(num_members, obs_dim, dtype=torch.float64),
                "count": torch.zeros(num_members, dtype=torch.float64),
            },
            batch_size=[num_members],
        )

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs`` is ``[n, ..., obs_dim]``; returns float32 normalized and clipped values."""
        if not self.enabled:
            return obs
        shape = (self.num_members,) + (1,) * (obs.ndim - 2) + (self.obs_dim,)
        mean = self.state["mean"].to(obs.device, torch.float32).view(shape)
        std = (self.state["var"].to(obs.device, torch.float32) + self.eps).sqrt().view(shape)
        return ((obs - mean) / std).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def update(self, obs: torch.Tensor, members: torch.Tensor | None = None) -> None:
        """Merges the statistics of ``obs`` (``[n, ..., obs_dim]``) into each member's running stats;
        with a bool mask ``members``, only those members' statistics change."""
        if not self.enabled:
            return
        if members is not None and not members.all():
            before = self.state.clone()
            self.update(torch.where(members.view(-1, *[1] * (obs.ndim - 1)).to(obs.device), obs, 0.0))
            keep = ~members.cpu()
            self.state[keep] = before[keep]
            return
        x = by_member(obs, self.num_members).double().cpu()
        batch_count = x.shape[1]
        batch_mean = x.mean(1)
        batch_var = x.var(1, unbiased=False)
        count = self.state["count"]
        total = count + batch_count
        delta = batch_mean - self.state["mean"]
        new_mean = self.state["mean"] + delta * (batch_count / total).unsqueeze(-1)
        m2 = (
            self.state["var"] * count.unsqueeze(-1)
            + batch_var * batch_count
            + delta.pow(2) * (count * batch_count / total).unsqueeze(-1)
        )
        self.state["mean"].copy_(new_mean)
        self.state["var"].copy_(m2 / total.unsqueeze(-1))
        self.state["count"].copy_(total)
