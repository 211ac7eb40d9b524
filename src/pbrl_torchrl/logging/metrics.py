"""Per-member quantities the training loop logs from a collected batch.

Kept apart from the loop so a custom loop logs the same numbers, and tests import public names.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from pbrl_torchrl.population.layout import as_member_major, by_member

__all__ = ["env_metrics", "episode_stats"]


def env_metrics(batch: TensorDictBase, n: int) -> dict[str, torch.Tensor]:
    """Per-member batch means of every env-provided ``("next", "reward_terms" | "info", name)``
    entry (e.g. a task's named reward terms, the quadruped's terrain level), for logging; for
    ``info`` entries also ``episode_end/<name>``: the mean over the episodes that ended in the
    batch (NaN if none), e.g. Franka's success rate or Shadow Hand's consecutive successes."""
    data = as_member_major(batch, n)
    out = {}
    done = by_member(data.get(("next", "done")), n, keep_last=0)
    count = done.sum(1)
    for group in ("reward_terms", "info"):
        sub = data.get(("next", group), None)
        if sub is None:
            continue
        for name, value in sub.items():
            if isinstance(value, torch.Tensor) and (value.is_floating_point() or value.dtype == torch.bool):
                value = by_member(value, n, keep_last=0).float()
                out[f"{group}/{name}"] = value.mean(1)
                if group == "info" and value.shape == done.shape:
                    end = (value * done).sum(1) / count.clamp_min(1)
                    out[f"episode_end/{name}"] = torch.where(count > 0, end, torch.full_like(end, float("nan")))
    return out


def episode_stats(batch: TensorDictBase, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean return and length of the episodes each member finished in ``batch`` (NaN if none)."""
    data = as_member_major(batch, n)
    done = by_member(data.get(("next", "done")), n, keep_last=0)
    ret = by_member(data.get(("next", "episode_reward")), n, keep_last=0)
    length = data.get(("next", "step_count"), None)
    length = torch.full_like(ret, float("nan")) if length is None else by_member(length, n, keep_last=0).to(ret.dtype)
    count = done.sum(1)
    nan = torch.tensor(float("nan"))
    mean_ret = torch.where(count > 0, (ret * done).sum(1) / count.clamp_min(1), nan)
    mean_len = torch.where(count > 0, (length * done).sum(1) / count.clamp_min(1), nan)
    return mean_ret, mean_len
