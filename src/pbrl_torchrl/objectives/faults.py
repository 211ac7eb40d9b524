"""Per-member fault isolation, shared by the population algorithms.

A member whose loss, gradients or parameters go non-finite stops updating and is flagged in
``faults["failed"]``; PBT gives it fitness -inf and the next evolution replaces it (copying a
healthy parent's state over it clears the flag, since ``faults`` is part of ``member_state``).
The other members' updates are untouched.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict

from pbrl_torchrl.objectives.optim import finite_per_member, zero_members_


class MemberFaults:
    """Mixin: ``self.faults`` (TensorDict ``[n]`` with ``failed``) and the checks around an update."""

    faults: TensorDict

    def _init_faults(self, num_members: int) -> None:
        self.faults = TensorDict({"failed": torch.zeros(num_members, dtype=torch.bool)}, batch_size=[num_members])

    @property
    def failed(self) -> torch.Tensor:
        """``[n]`` bool: members whose updates were stopped by a non-finite loss, gradient or parameter."""
        return self.faults["failed"]

    def _healthy_members(self, loss: torch.Tensor, grads: Sequence[torch.Tensor | None]) -> torch.Tensor:
        """``[n]`` bool: not failed, with a finite loss and finite gradients; the others' gradients
        are zeroed in place (a bad member's gradient stays its own, and is dropped)."""
        healthy = ~self.failed & torch.isfinite(loss.detach()).cpu() & finite_per_member(grads).cpu()
        zero_members_(grads, ~healthy)
        return healthy

    def _flag_failures_(self, healthy: torch.Tensor, params: Sequence[torch.Tensor]) -> None:
        """After a step: members that were not healthy, or whose parameters went non-finite, fail."""
        self.failed.copy_(~healthy | ~finite_per_member(params).cpu())

    def _finite_rows(self, obs: torch.Tensor) -> torch.Tensor:
        """``[n]`` bool: healthy members whose observations are all finite (for statistics updates)."""
        return ~self.failed & finite_per_member([obs]).cpu()
