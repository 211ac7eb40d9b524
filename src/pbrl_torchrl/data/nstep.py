"""Done-aware n-step returns over windows of consecutive steps.

Why not TorchRL's ``MultiStep`` / ``MultiStepTransform``: they look ahead *within* a collected
trajectory batch ``[..., T]`` (or within sampled slices of a ``SliceSampler``). With the paper's
horizon of 1 every collector batch holds a single step per env, and the population replay samples
``[n, batch]`` independent (time, env) indices per member, so the look-ahead has to happen at
sampling time over the per-member ring buffer. This module is the arithmetic of that look-ahead;
:class:`~pbrl_torchrl.data.PopulationReplayBuffer` gathers the windows.

The output follows TorchRL's multi-step conventions so the unmodified TorchRL losses consume it:
``("next", "reward")`` holds the discounted sum, ``("next", "observation")`` the observation
``steps_to_next_obs`` steps later, and TorchRL's TD(0) estimator discounts the bootstrap by
``gamma ** steps_to_next_obs`` and masks it with ``("next", "terminated")``:

    target = sum_{l < m} gamma^l r_l + gamma^m (1 - terminated) Q_target(s_{t+m}, .)

where ``m <= n`` stops at the first step that ends the episode. A *termination* stops the sum and
kills the bootstrap; a *truncation* (time limit) stops the sum but keeps the bootstrap from the
true final observation of the episode (not from the reset observation that follows it).
"""

from __future__ import annotations

from typing import NamedTuple

import torch


class NStepReturns(NamedTuple):
    returns: torch.Tensor  # [...], discounted reward sum over the window up to the episode end
    steps: torch.Tensor  # [...] int64, m in [1, n]: steps from s_t to the bootstrap observation
    terminated: torch.Tensor  # [...] bool, the window ended in a termination (no bootstrap)
    truncated: torch.Tensor  # [...] bool, the window ended in a truncation (bootstrap from the final obs)
    end: torch.Tensor  # [...] int64, index (0..n-1) of the last step inside the window (= steps - 1)


def nstep_returns(
    reward: torch.Tensor, terminated: torch.Tensor, truncated: torch.Tensor, gamma: float | torch.Tensor
) -> NStepReturns:
    """n-step returns of windows ``[..., n]`` (oldest step first, one env's consecutive steps).

    ``terminated[..., l]`` / ``truncated[..., l]`` flag that step ``l`` ended the episode (the
    observation after it is a reset). Steps after the first episode end are excluded. When a step
    is both terminated and truncated, termination wins (no bootstrap), as in gymnasium.
    ``gamma`` is one number, or a tensor that broadcasts against ``reward``'s leading dims with a
    trailing 1 (each member's, ``[n, 1, 1]``).
    """
    if not (reward.shape == terminated.shape == truncated.shape):
        raise ValueError(
            f"reward {tuple(reward.shape)}, terminated {tuple(terminated.shape)} and truncated {tuple(truncated.shape)} differ"
        )
    n = reward.shape[-1]
    done = (terminated | truncated).to(torch.int64)
    # step l is inside the window iff no episode end happened at steps 0..l-1
    inside = (torch.cumsum(done, -1) - done) == 0
    discounts = torch.pow(
        torch.as_tensor(gamma, dtype=reward.dtype, device=reward.device),
        torch.arange(n, device=reward.device, dtype=reward.dtype),
    )
    returns = (reward * discounts * inside).sum(-1)
    steps = inside.sum(-1)
    end = (steps - 1).unsqueeze(-1)
    term = terminated.gather(-1, end).squeeze(-1)
    trunc = truncated.gather(-1, end).squeeze(-1) & ~term
    return NStepReturns(returns, steps, term, trunc, end.squeeze(-1))
