"""The pick success detector (the PBRL paper's Franka task): a lift held by both fingers throughout.

A lift starts when the object is off the table (``lift_start``) with both fingers on it; from then
on any step without both contacts marks the episode as lost (no success possible), so an object
flung up or balanced on one finger never counts. Success latches for the episode.
"""

from __future__ import annotations

import torch


def update_lift_success(
    lifting: torch.Tensor,
    lost: torch.Tensor,
    success: torch.Tensor,
    height: torch.Tensor,
    both: torch.Tensor,
    lift_start: float,
    success_height: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(lifting, lost, success, new_success)`` after one step; ``height`` above the rest height."""
    lifting = lifting | (both & (height > lift_start))
    lost = lost | (lifting & ~both)
    now = lifting & ~lost & both & (height > success_height)
    return lifting, lost, success | now, now & ~success
