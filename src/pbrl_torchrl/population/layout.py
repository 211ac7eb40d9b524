"""Member-major data layout: every batch the population trains on has the member index first."""

from __future__ import annotations

from tensordict import TensorDictBase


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
