"""Per-member fitness windows: mean return of the episodes finished since the last evolution."""

from __future__ import annotations

import torch


class FitnessTracker:
    """Accumulates finished-episode returns per member.

    A member that finished no episode in the window keeps its previous fitness (the paper's
    released code scored it 0, which ranks a slow-episode task's best member arbitrarily).
    Before any episode finishes, fitness is NaN, which ranks last.
    """

    def __init__(self, num_members: int) -> None:
        self.num_members = num_members
        self.window_sum = torch.zeros(num_members, dtype=torch.float64)
        self.window_count = torch.zeros(num_members, dtype=torch.long)
        self.last_fitness = torch.full((num_members,), float("nan"), dtype=torch.float64)
        self.failed = torch.zeros(num_members, dtype=torch.bool)

    def observe(self, member: torch.Tensor, returns: torch.Tensor) -> None:
        """Adds finished episodes: ``member[j]`` finished an episode with return ``returns[j]``."""
        member = member.reshape(-1).long().cpu()
        returns = returns.reshape(-1).double().cpu()
        self.window_sum.index_add_(0, member, returns)
        self.window_count.index_add_(0, member, torch.ones_like(member))

    def fitness(self) -> torch.Tensor:
        """Current fitness per member (window mean, else the previous value; -inf if failed)."""
        mean = self.window_sum / self.window_count.clamp_min(1)
        fit = torch.where(self.window_count > 0, mean, self.last_fitness)
        return torch.where(self.failed, torch.tensor(float("-inf"), dtype=torch.float64), fit)

    def close_window(self) -> torch.Tensor:
        """Ends the window: freezes fitness as the new 'previous' value and clears the sums."""
        fit = self.fitness()
        self.last_fitness = fit.clone()
        self.window_sum.zero_()
        self.window_count.zero_()
        return fit

    def inherit(self, children: torch.Tensor, parents: torch.Tensor) -> None:
        """A replaced member starts from its parent's fitness and is healthy again."""
        self.last_fitness[children] = self.last_fitness[parents]
        self.failed[children] = False

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: getattr(self, k).clone() for k in ("window_sum", "window_count", "last_fitness", "failed")}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        for k, v in state.items():
            getattr(self, k).copy_(v)
