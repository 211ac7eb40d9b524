"""KL-adaptive learning rate, per member (rl_games' "adaptive" schedule, used by the paper)."""

from __future__ import annotations

import torch


def adapt_learning_rate(
    lr: torch.Tensor,
    kl: torch.Tensor,
    kl_threshold: torch.Tensor,
    *,
    factor: float = 1.5,
    min_lr: float = 1e-6,
    max_lr: float = 1e-2,
) -> torch.Tensor:
    """Divides ``lr`` by ``factor`` where ``kl > 2 * threshold``, multiplies where ``kl < threshold / 2``,
    then clamps to ``[min_lr, max_lr]``. All tensors are ``[n]``; NaN KL leaves ``lr`` unchanged."""
    kl = kl.to(lr.dtype)
    thr = kl_threshold.to(lr.dtype)
    new = torch.where(kl > 2 * thr, lr / factor, torch.where(kl < thr / 2, lr * factor, lr))
    return new.clamp(min_lr, max_lr)
