"""Member-major data layout: every batch the population trains on has the member index first.

The one rule, named here and used everywhere: with ``k`` envs per member, member ``i`` owns the
contiguous flat env indices ``[i * k, (i + 1) * k)`` (:func:`member_envs`), so a flat batch splits
into members by a reshape (:func:`by_member`, :func:`as_member_major`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["as_member_major", "by_member", "member_envs"]


def member_envs(member: int, envs_per_member: int) -> slice:
    """The flat env indices member ``member`` owns."""
    return slice(member * envs_per_member, (member + 1) * envs_per_member)


def by_member(x: torch.Tensor, num_members: int, keep_last: int = 1) -> torch.Tensor:
    """A flat ``[n * k, ...]`` (or ``[n, k, ...]``) tensor as ``[n, -1, *x.shape[-keep_last:]]``:
    member first, everything else of the member in one dimension, the last ``keep_last`` dims kept."""
    tail = tuple(x.shape[x.dim() - keep_last :]) if keep_last else ()
    return x.reshape(num_members, -1, *tail)


def as_member_major(batch: TensorDictBase, num_members: int) -> TensorDictBase:
    """Returns ``batch`` shaped ``[n, envs_per_member, ...]``.

    Accepts data that is already member-major (leading size ``n``) or flat over
    ``n * envs_per_member`` environments, where member ``i`` owns the contiguous block of envs
    ``[i * k, (i + 1) * k)`` (the layout :func:`pbrl_torchrl.envs.gym.make_population_gym_env` builds).
    """
    lead = batch.batch_size[0] if batch.batch_dims else None
    if lead == num_members:
        return batch
    if lead is None or lead % num_members:
        raise ValueError(
            f"batch of shape {tuple(batch.batch_size)} cannot be split into {num_members} members: "
            f"its leading size must be {num_members} or a multiple of it"
        )
    return batch.reshape(num_members, lead // num_members, *batch.batch_size[1:])
