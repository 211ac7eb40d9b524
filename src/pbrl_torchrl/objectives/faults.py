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

from pbrl_torchrl.objectives.optim import finite_per_member


class MemberFaults:
    """Mixin: ``self.faults`` (TensorDict ``[n]`` with ``failed``) and the checks around an update."""

    faults: TensorDict

    def _init_faults(self, num_members: int, device: torch.device | str = "cpu") -> None:
        # on the training device, with the weights: the update step reads and writes the flags in its graph
        failed = torch.zeros(num_members, dtype=torch.bool, device=device)
        self.faults = TensorDict({"failed": failed}, batch_size=[num_members], device=device)

    @property
    def failed(self) -> torch.Tensor:
        """``[n]`` bool: members whose updates were stopped by a non-finite loss, gradient or parameter."""
        return self.faults["failed"]

    def _flag_failures_(self, healthy: torch.Tensor, params: Sequence[torch.Tensor]) -> None:
        """After an update: members that were not healthy, or whose parameters went non-finite, fail."""
        self.failed.copy_(~healthy | ~finite_per_member(params).to(self.failed.device))

    def _finite_rows(self, obs: torch.Tensor) -> torch.Tensor:
        """``[n]`` bool on the host: healthy members whose observations are all finite (for the
        observation statistics, which are kept on the host)."""
        return ~self.failed.cpu() & finite_per_member([obs]).cpu()
