"""PPO's whole optimisation step as one function of plain tensors, for ``train.compile``.

Compiling the loss and ``apply_gradients`` as two regions around live state (compile.py's general
path) leaves three costs above the arithmetic (docs/benchmarks.md, "The update step against the
arithmetic limit"): dynamo's guards on the stacked-parameter TensorDicts the regions read, the
copies of gradients accumulated into ``.grad`` and of compiled outputs written back, and
``_foreach_lerp_``, which inductor does not lower. :func:`ppo_step` is the same step with none of
them: its inputs are flat tuples of tensors (weights, Adam moments, step counts and learning
rates, the fault flags, the minibatch, the loss's coefficient tensors), the gradient is taken
inside the graph (``torch.func.grad``, which dynamo traces), and per-member clipping, the fault
mask and :class:`~pbrl_torchrl.objectives.optim.PopulationAdam`'s masked step follow in the same
graph, writing the new weights, moments, step counts and flags into the input tensors in place.
No ``.item()`` and no host tensor is read inside: on a GPU the whole step is one graph replay.

The arithmetic is :meth:`FusedPPOLoss.losses`, ``clip_grad_norm_per_member_`` and
``PopulationAdam.step(active=...)`` term for term (the lerp written as ``m + w * (g - m)``, which
is how ``torch.lerp`` computes a weight below 0.5); an inactive member keeps its weights, moments
and step count bit-identical (``torch.where`` on the old values), as eager does.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase

from pbrl_torchrl.objectives.fused_ppo import LOSS_KEYS, MINIBATCH_KEYS, FusedPPOLoss
from pbrl_torchrl.objectives.optim import member_view

__all__ = ["PPOGraphStep", "ppo_step"]


def _index_of(tensor: torch.Tensor, params: Sequence[torch.Tensor]) -> int:
    for i, p in enumerate(params):
        if p is tensor:
            return i
    raise LookupError("not an optimizer parameter")


def ppo_step(
    loss: FusedPPOLoss, params: Sequence[torch.Tensor], max_grad_norm: float, betas: tuple[float, float], eps: float
) -> Callable | None:
    """The pure step of ``loss`` over ``params`` (the optimizer's parameter list), or None when
    the loss reads a trainable tensor ``params`` does not hold (or the other way round), so the
    step cannot be written over them.

    The returned ``step(weights, exp_avgs, exp_avg_sqs, step, lr, failed, scale, entropy_coeff,
    *minibatch)`` updates its first six arguments in place and returns ``(losses, norms, active,
    factors)``: the :data:`LOSS_KEYS` tensors ``[n]``, the gradient norms before clipping, the
    members stepped, and the per-member clip coefficients, step sizes and bias corrections.
    ``scale`` is the fixed variance (unused with a learned log-std, a weight)."""
    try:
        actor = [(_index_of(w, params), _index_of(b, params)) for w, b in loss.actor]
        critic = [(_index_of(w, params), _index_of(b, params)) for w, b in loss.critic]
        log_std = _index_of(loss.params.get(loss.scale_key), params) if loss.learned_std else None
    except LookupError:
        return None
    used = {i for pair in actor + critic for i in pair} | ({log_std} if log_std is not None else set())
    if used != set(range(len(params))):
        return None
    beta1, beta2 = betas

    def total_loss(weights, scale, entropy_coeff, *minibatch):
        losses = loss.losses(
            [(weights[w], weights[b]) for w, b in actor],
            [(weights[w], weights[b]) for w, b in critic],
            weights[log_std] if log_std is not None else scale,
            entropy_coeff,
            *minibatch,
        )
        total = losses[0] + losses[1] + losses[2]
        # members share no weights: the sum's gradient is each member's own
        return total.sum(), (total.detach(), tuple(x.detach() for x in losses))

    grad_and_loss = torch.func.grad(total_loss, has_aux=True)

    def step(weights, exp_avgs, exp_avg_sqs, steps, lr, failed, scale, entropy_coeff, *minibatch):
        grads, (total, losses) = grad_and_loss(weights, scale, entropy_coeff, *minibatch)
        n = total.shape[0]
        # clip_grad_norm_per_member_: one norm per member over all its gradients
        sq = torch.zeros(n, dtype=torch.float32, device=total.device)
        for g in grads:
            sq = sq + g.reshape(n, -1).float().pow(2).sum(1)
        norms = sq.sqrt()
        coef = (max_grad_norm / (norms + 1e-6)).clamp(max=1.0)
        active = ~failed & torch.isfinite(total) & torch.isfinite(norms)
        # PopulationAdam.step(active=...): step counts and step sizes in float64, then per dtype
        new_steps = steps + active.to(steps.dtype)
        step_size = torch.where(active, lr.double() / (1 - beta1**new_steps), 0.0).to(weights[0].dtype)
        bias2_sqrt = torch.where(active, (1 - beta2**new_steps).sqrt(), 1.0).to(weights[0].dtype)
        for w, m, v, g in zip(weights, exp_avgs, exp_avg_sqs, grads):
            keep = member_view(active, w)
            g = torch.where(keep, g * member_view(coef, g), 0.0)
            new_m = m + (1 - beta1) * (g - m)
            new_v = v * beta2 + (1 - beta2) * g * g
            denom = (new_v.sqrt() / member_view(bias2_sqrt, w) + eps) / member_view(step_size, w)
            new_w = w - new_m / denom
            w.copy_(torch.where(keep, new_w, w))
            m.copy_(torch.where(keep, new_m, m))
            v.copy_(torch.where(keep, new_v, v))
        steps.copy_(new_steps)
        failed.copy_(~active)
        # the per-member factors are outputs too: inductor then stores them once, where it would
        # otherwise recompute them (two float64 powers) inside every weight's elementwise loop
        return losses, norms, active, (coef, step_size, bias2_sqrt)

    return step


class PPOGraphStep:
    """``PopulationPPO.train_step`` as one call of a compiled :func:`ppo_step`: gathers the plain
    tensors (detached aliases of the live ones, so the graph's in-place writes are the update) and
    returns what ``train_step`` returns."""

    def __init__(self, algo, compiled: Callable) -> None:
        self.algo = algo
        self.compiled = compiled
        self.loss: FusedPPOLoss = algo.minibatch_loss

    def __call__(self, minibatch: TensorDictBase) -> tuple[TensorDict, torch.Tensor, torch.Tensor]:
        optimizer, loss = self.algo.optimizer, self.loss
        state = optimizer.state
        count = len(optimizer.params)
        losses, norms, active, _ = self.compiled(
            tuple(p.detach() for p in optimizer.params),
            tuple(state.get(("exp_avg", str(i))) for i in range(count)),
            tuple(state.get(("exp_avg_sq", str(i))) for i in range(count)),
            state.get("step"),
            state.get("lr"),
            self.algo.failed,
            loss.params.get(loss.scale_key).detach(),
            loss.params.get("entropy_coeff").detach(),
            *(minibatch.get(key) for key in MINIBATCH_KEYS),
        )
        out = TensorDict(dict(zip(LOSS_KEYS, losses)), batch_size=[norms.shape[0]])
        return out, norms, active
