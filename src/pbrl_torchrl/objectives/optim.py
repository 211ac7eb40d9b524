"""Per-member Adam and per-member gradient clipping over stacked parameters.

``torch.optim.Adam`` accepts only a scalar learning rate and keeps one step count per parameter
tensor; a population needs a learning rate and a bias-correction step count per member (a replaced
member inherits its parent's Adam moments *and* step), so the update is written here, following
``torch.optim.Adam``'s single-tensor arithmetic exactly.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict


def member_view(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``x [n]`` as a view that broadcasts against ``like [n, ...]``."""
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
        device = self.params[0].device  # the step counts and learning rates live with the weights (one graph on a GPU)
        lr = torch.as_tensor(lr, dtype=torch.float64)
        lr = (lr.clone().reshape(n) if lr.numel() == n else torch.full((n,), float(lr), dtype=torch.float64)).to(device)
        self.betas = betas
        self.eps = eps
        self.state = TensorDict(
            {
                "step": torch.zeros(n, dtype=torch.float64, device=device),
                "exp_avg": TensorDict({str(i): torch.zeros_like(p.data) for i, p in enumerate(self.params)}, [n]),
                "exp_avg_sq": TensorDict({str(i): torch.zeros_like(p.data) for i, p in enumerate(self.params)}, [n]),
                "lr": lr,
            },
            batch_size=[n],
            device=device,
        )
        self.lr = self.state["lr"]  # one tensor, so exploit's copy of state updates the live lr

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, active: torch.Tensor | None = None) -> None:
        """One Adam step (:func:`adam_`) of every member with ``active[i]`` (default: all), on the
        parameters' ``.grad``. Inactive members keep their parameters, moments and step count
        bit-identical."""
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        if not live:
            return
        adam_(
            [self.params[i] for i in live],
            [self.params[i].grad for i in live],
            [self.state["exp_avg", str(i)] for i in live],
            [self.state["exp_avg_sq", str(i)] for i in live],
            self.state["step"],
            self.lr,
            active,
            betas=self.betas,
            eps=self.eps,
        )


@torch.no_grad()
def adam_(
    params: Sequence[torch.Tensor],
    grads: Sequence[torch.Tensor],
    exp_avgs: Sequence[torch.Tensor],
    exp_avg_sqs: Sequence[torch.Tensor],
    step: torch.Tensor,
    lr: torch.Tensor,
    active: torch.Tensor | None = None,
    *,
    betas: tuple[float, float] = (0.9, 0.999),
    eps: float = 1e-8,
) -> list[torch.Tensor]:
    """The per-member Adam step, in place: ``torch.optim.Adam``'s single-tensor arithmetic with a
    learning rate ``lr [n]`` and a step count ``step [n]`` per member, for every member with
    ``active[i]`` (default: all).

    The one Adam of the package: :class:`PopulationAdam` and every algorithm's update step
    (objectives/update_step.py), eager and compiled, run it. Masked with arithmetic, not with a
    branch on ``active`` (no host sync, one graph): an inactive member's moments are lerped by 0
    and scaled by 1, its step count does not move and its step size is 0, so everything it has
    stays bit-identical (its gradient must be zero, as :func:`member_update_` leaves it, and its
    moments finite). Returns the per-member step sizes and bias corrections ``[n]`` in each weight
    dtype, as the update reads them: a compiled step that outputs them stores them once, where
    inductor would otherwise recompute them (two float64 powers) inside every weight's
    elementwise loop."""
    beta1, beta2 = betas
    params, grads, exp_avgs, exp_avg_sqs = list(params), list(grads), list(exp_avgs), list(exp_avg_sqs)
    if active is None:
        step.add_(1)
        step_size = lr.double() / (1 - beta1**step)
        bias2_sqrt = (1 - beta2**step).sqrt()
        lerp, decay = 1 - beta1, beta2
    else:
        on = active.to(step.device, torch.bool)
        step.add_(on.to(step.dtype))
        step_size = torch.where(on, lr.double() / (1 - beta1**step), 0.0)
        lerp = _per_member(torch.where(on, 1 - beta1, 0.0), params)
        decay = _per_member(torch.where(on, beta2, 1.0), params)
        # (the lerp weights and decays are selects of constants: recomputing them costs nothing)
        # a member that never stepped has bias 0: keep its denominator finite
        bias2_sqrt = torch.where(on, (1 - beta2**step).sqrt(), 1.0)
    factors: list[torch.Tensor] = []  # every per-member factor as the kernels read it (returned: see above)
    bias2, size = _per_member(bias2_sqrt, params, factors), _per_member(step_size, params, factors)
    if torch.compiler.is_compiling():
        # the same step spelled for inductor, each tensor's update one fused loop: the lerp as
        # m + w * (g - m) (how torch.lerp computes a weight below 0.5; the foreach lerp has no
        # lowering) and the mask as a select of the new values (equal to the eager step to
        # rounding; tests/objectives/test_compile.py)
        keep = None if active is None else active.to(step.device, torch.bool)
        for p, g, m, v, b, z in zip(params, grads, exp_avgs, exp_avg_sqs, bias2, size):
            new_m = m + (1 - beta1) * (g - m)
            new_v = v * beta2 + (1 - beta2) * g * g
            new_p = p - new_m / ((new_v.sqrt() / b + eps) / z)
            if keep is not None:  # an inactive member keeps its weights and moments
                k = member_view(keep, p)
                new_p, new_m, new_v = torch.where(k, new_p, p), torch.where(k, new_m, m), torch.where(k, new_v, v)
            p.copy_(new_p)
            m.copy_(new_m)
            v.copy_(new_v)
        return factors
    torch._foreach_lerp_(exp_avgs, grads, lerp)
    torch._foreach_mul_(exp_avg_sqs, decay)
    torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1 - beta2)
    denom = torch._foreach_sqrt(exp_avg_sqs)
    torch._foreach_div_(denom, bias2)
    torch._foreach_add_(denom, eps)
    # p -= step_size * m / denom, with the per-member step size folded into the denominator
    # (a step size of 0 makes it inf: the update is exactly 0)
    torch._foreach_div_(denom, size)
    torch._foreach_addcdiv_(params, exp_avgs, denom, value=-1.0)
    return factors


def _per_member(
    x: torch.Tensor, params: Sequence[torch.Tensor], converted_out: list | None = None
) -> list[torch.Tensor]:
    """``x [n]`` as a broadcastable view per parameter, converted once per (device, dtype); the
    converted tensors are appended to ``converted_out`` when given."""
    converted: dict = {}
    out = []
    for p in params:
        key = (p.device, p.dtype)
        if key not in converted:
            converted[key] = x.to(p.device, p.dtype)
        out.append(member_view(converted[key], p))
    if converted_out is not None:
        converted_out.extend(converted.values())
    return out


@torch.no_grad()
def finite_per_member(tensors: Sequence[torch.Tensor | None]) -> torch.Tensor:
    """``[n]`` bool: member ``i`` has only finite values in every ``tensors[j][i]`` (None is skipped).

    One float64 sum per tensor and member instead of an elementwise ``isfinite``: a NaN or inf
    anywhere makes the sum non-finite (inf - inf is NaN), and float32/float16 values cannot
    overflow a float64 sum, so the answer is the same with a third of the kernels."""
    present = [t for t in tensors if t is not None]
    n = present[0].shape[0]
    sums = [t.reshape(n, -1).sum(1, dtype=torch.float64) for t in present]
    return torch.isfinite(sums[0] if len(sums) == 1 else torch.stack(sums).sum(0))


def member_grad_norms(grads: Sequence[torch.Tensor]) -> torch.Tensor:
    """``[n]`` float32: each member's total gradient norm over ``grads`` (every tensor ``[n, ...]``)."""
    n = grads[0].shape[0]
    sq = torch.zeros(n, dtype=torch.float32, device=grads[0].device)
    for g in grads:
        sq = sq + g.reshape(n, -1).float().pow(2).sum(1)
    return sq.sqrt()


def clip_coefficients(norms: torch.Tensor, max_norm: float) -> torch.Tensor:
    """``[n]``: the factor that brings each member's gradient norm to at most ``max_norm``
    (``torch.nn.utils.clip_grad_norm_``'s, per member)."""
    return (max_norm / (norms + 1e-6)).clamp(max=1.0)


@torch.no_grad()
def clip_grad_norm_per_member_(params: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Clips each member's gradient to total norm ``max_norm`` independently; returns the norms.

    ``torch.nn.utils.clip_grad_norm_`` over stacked parameters would compute one norm across all
    members, letting one member's large gradient shrink every other member's update.
    """
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(0)
    norms = member_grad_norms(grads)
    coef = clip_coefficients(norms, max_norm)
    for g in grads:
        g.mul_(member_view(coef, g).to(g.dtype))
    return norms
