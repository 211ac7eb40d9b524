"""Per-member Adam and per-member gradient clipping over stacked parameters.

``torch.optim.Adam`` accepts only a scalar learning rate and keeps one step count per parameter
tensor; a population needs a learning rate and a bias-correction step count per member (a replaced
member inherits its parent's Adam moments *and* step), so the update is written here, following
``torch.optim.Adam``'s single-tensor arithmetic exactly.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict


def _member_view(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return x.view(-1, *[1] * (like.ndim - 1))


class PopulationAdam:
    """Adam over parameters shaped ``[n, ...]`` with ``lr`` of shape ``[n]``.

    ``state`` is a TensorDict of batch ``[n]`` holding ``step`` and the first and second moments of
    every parameter, so PBT's exploit copies it like any other per-member state.
    """

    def __init__(
        self,
        params: Sequence[torch.Tensor],
        lr: torch.Tensor,
        *,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = list(params)
        if not self.params:
            raise ValueError("PopulationAdam needs at least one parameter")
        n = self.params[0].shape[0]
        if any(p.shape[0] != n for p in self.params):
            raise ValueError("every parameter must have the member dimension first, with the same size")
        self.num_members = n
        lr = torch.as_tensor(lr, dtype=torch.float64)
        lr = lr.clone().reshape(n) if lr.numel() == n else torch.full((n,), float(lr), dtype=torch.float64)
        self.betas = betas
        self.eps = eps
        self.state = TensorDict(
            {
                "step": torch.zeros(n, dtype=torch.float64),
                "exp_avg": TensorDict({str(i): torch.zeros_like(p.data) for i, p in enumerate(self.params)}, [n]),
                "exp_avg_sq": TensorDict({str(i): torch.zeros_like(p.data) for i, p in enumerate(self.params)}, [n]),
                "lr": lr,
            },
            batch_size=[n],
        )
        self.lr = self.state["lr"]  # one tensor, so exploit's copy of state updates the live lr

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, active: torch.Tensor | None = None) -> None:
        """One Adam step for every member with ``active[i]`` (default: all)."""
        beta1, beta2 = self.betas
        n = self.num_members
        active = torch.ones(n, dtype=torch.bool) if active is None else active.bool().cpu()
        step = self.state["step"]
        step.add_(active.to(step.dtype))
        bias1 = 1 - beta1 ** step
        bias2_sqrt = (1 - beta2 ** step).sqrt()
        step_size = self.lr.double() / bias1
        for i, p in enumerate(self.params):
            if p.grad is None:
                continue
            grad = p.grad
            m = self.state["exp_avg", str(i)]
            v = self.state["exp_avg_sq", str(i)]
            act = _member_view(active, p).to(p.device)
            new_m = torch.lerp(m, grad, 1 - beta1)
            new_v = v * beta2 + grad * grad * (1 - beta2)
            denom = new_v.sqrt() / _member_view(bias2_sqrt, p).to(p.device, p.dtype) + self.eps
            new_p = p.data - _member_view(step_size, p).to(p.device, p.dtype) * (new_m / denom)
            m.copy_(torch.where(act, new_m, m))
            v.copy_(torch.where(act, new_v, v))
            p.data.copy_(torch.where(act, new_p, p.data))


@torch.no_grad()
def clip_grad_norm_per_member_(params: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Clips each member's gradient to total norm ``max_norm`` independently; returns the norms.

    ``torch.nn.utils.clip_grad_norm_`` over stacked parameters would compute one norm across all
    members, letting one member's large gradient shrink every other member's update.
    """
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(0)
    n = grads[0].shape[0]
    sq = torch.zeros(n, dtype=torch.float32, device=grads[0].device)
    for g in grads:
        sq += g.reshape(n, -1).float().pow(2).sum(1)
    norms = sq.sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(_member_view(coef, g).to(g.dtype))
    return norms
