"""One optimisation step per algorithm: the gradients of its loss, then the one per-member update.

Every population algorithm of the package (PPO, SAC, DDPG, and a plugin's) builds its step once, in
its constructor, as an :class:`UpdateStep`::

    step = UpdateStep(loss, params, groups, failed, loss_terms=..., max_grad_norm=...)
    out, healthy, norms = step(inputs, draws)

``loss(p, inputs, draws) -> {name: [n] tensor}`` is chosen then, once: a fused loss (batched
matmuls over the member-stacked weights, a function of the tensors ``p`` maps by their keys in the
stacked parameters) or TorchRL's own loss module under ``vmap`` (:class:`~pbrl_torchrl.objectives.
stacked.StackedLoss`, which reads the live parameters itself). The step then runs
:func:`member_update_`, written once for every algorithm: the fault mask, per-member gradient
clipping, every optimizer's :func:`~pbrl_torchrl.objectives.optim.adam_` and the soft target
update, in place on the live weights, moments, step counts, learning rates and fault flags.

``train.compile`` is ``torch.compile`` of this same function (:meth:`UpdateStep.compile`), one
graph per algorithm: the gradient is then taken inside the graph with ``torch.func.grad`` (dynamo
does not capture ``torch.autograd.grad``), eagerly with ``torch.autograd.grad`` over the live
parameters (the same arithmetic, without functorch's per-op wrapping). Random draws are made
before the step (the losses' ``draws``) and passed in, so a compiled step consumes torch's RNG as
the eager one does. Nothing the step reads is a Python number that exploit or mutation changes:
hyperparameters are tensors written in place, so neither recompiles.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from pbrl_torchrl.objectives.compile import call_retrying_state_changes, warn_fallback
from pbrl_torchrl.objectives.optim import (
    PopulationAdam,
    adam_,
    clip_coefficients,
    finite_per_member,
    member_grad_norms,
    member_view,
)

__all__ = ["LossFn", "OptimizerGroup", "UpdateStep", "member_update_", "soft_update_", "trainable_of"]

#: ``loss(p, inputs, draws)``: ``p`` maps each stacked-parameter key to its tensor (the live one
#: eagerly, the graph's input when compiled); returns the per-member losses and diagnostics ``[n]``
LossFn = Callable[[Mapping[Any, torch.Tensor], Any, tuple], Mapping[str, torch.Tensor]]


@dataclass(frozen=True)
class OptimizerGroup:
    """One optimizer of the step: its parameters, and whether ``max_grad_norm`` clips them (their
    per-member norm is then reported as ``grad_norm_<name>``)."""

    name: str
    optimizer: PopulationAdam
    clip: bool = False


@torch.no_grad()
def soft_update_(
    pairs: Sequence[tuple[torch.Tensor, torch.Tensor]], tau: float | torch.Tensor, members: torch.Tensor | None = None
) -> None:
    """``target <- (1 - tau) * target + tau * online`` on stacked tensors, in place (only for the
    members with ``members[i]`` when given). ``tau`` is one number, or each member's ``[n]``.

    TorchRL's ``SoftUpdate`` walks a *single* loss module's ``target_*`` parameters; the
    population's parameters live in the stacked TensorDict of a ``StackedLoss`` (the base loss only
    holds a template), so the same arithmetic (``lerp_`` by ``tau``) runs here over the stacked
    tensors, every member at once. Checked against ``SoftUpdate`` in tests/offpolicy.
    """
    if not pairs:
        return
    targets, online = zip(*pairs)
    if isinstance(tau, torch.Tensor):  # each member's own rate
        moved = [torch.lerp(t, o, member_view(tau.to(t.device), t).to(t.dtype)) for t, o in zip(targets, online)]
        keep = members if members is not None else torch.ones_like(tau, dtype=torch.bool)
        for target, new in zip(targets, moved):
            target.copy_(torch.where(member_view(keep.to(target.device), target), new, target))
        return
    if members is None:
        torch._foreach_lerp_(list(targets), list(online), tau)
        return
    moved = torch._foreach_lerp(list(targets), list(online), tau)  # out of place: the rest keep their bits
    for target, new in zip(targets, moved):
        target.copy_(torch.where(member_view(members.to(target.device), target), new, target))


@dataclass
class _AdamTensors:
    """One optimizer's tensors as the step reads and writes them."""

    params: list[torch.Tensor]
    exp_avgs: list[torch.Tensor]
    exp_avg_sqs: list[torch.Tensor]
    step: torch.Tensor
    lr: torch.Tensor
    betas: tuple[float, float]
    eps: float
    clip: bool
    name: str


@torch.no_grad()
def member_update_(
    groups: Sequence[_AdamTensors],
    grads: Sequence[Sequence[torch.Tensor | None]],
    total: torch.Tensor,
    failed: torch.Tensor,
    *,
    max_grad_norm: float | torch.Tensor,
    targets: Sequence[tuple[torch.Tensor, torch.Tensor]] = (),
    tau: float | torch.Tensor = 0.0,
    check_params: bool = False,
) -> tuple[torch.Tensor, dict[str, torch.Tensor], list[torch.Tensor]]:
    """After the gradients, for every algorithm: which members are healthy, per-member clipping,
    each optimizer's Adam step, the soft target update, and the fault flags, in place. Returns
    ``healthy [n]``, the clipped groups' gradient norms (before clipping; 0 for an unhealthy member)
    and the Adam steps' per-member factors (:func:`~pbrl_torchrl.objectives.optim.adam_`).

    A member is healthy when it had not failed and its total loss and gradients are finite (the norm
    clipping computes anyway answers for the clipped groups; a float64 sum for the others). An
    unhealthy member's gradients are zeroed, so its weights, moments, step counts and targets stay
    bit-identical, and it is flagged failed (``check_params``: so is a member whose parameters went
    non-finite in the step). ``max_grad_norm`` and ``tau`` are one number for all, or each
    member's ``[n]`` (a tuned setting). One tensor program: no ``.item()``, no branch on a tensor.
    """
    live = [
        [(p, g, m, v) for p, g, m, v in zip(gr.params, gs, gr.exp_avgs, gr.exp_avg_sqs) if g is not None]
        for gr, gs in zip(groups, grads)
    ]
    clip = isinstance(max_grad_norm, torch.Tensor) or max_grad_norm > 0
    healthy = ~failed & torch.isfinite(total)
    norms: dict[str, torch.Tensor] = {}
    for group, entries in zip(groups, live):
        if not entries:
            continue
        group_grads = [g for _, g, _, _ in entries]
        if clip and group.clip:
            norms[group.name] = member_grad_norms(group_grads)
            healthy = healthy & torch.isfinite(norms[group.name])
        else:
            healthy = healthy & finite_per_member(group_grads)
    factors: list[torch.Tensor] = []
    for group, entries in zip(groups, live):
        if not entries:
            continue
        params, group_grads, exp_avgs, exp_avg_sqs = (list(x) for x in zip(*entries))
        coef = clip_coefficients(norms[group.name], max_grad_norm) if group.name in norms else None
        factors += [] if coef is None else [coef]
        group_grads = [
            torch.where(member_view(healthy, g), g if coef is None else g * member_view(coef, g).to(g.dtype), 0.0)
            for g in group_grads
        ]
        adam_(
            params, group_grads, exp_avgs, exp_avg_sqs, group.step, group.lr, healthy, betas=group.betas, eps=group.eps
        )
    soft_update_(targets, tau, members=healthy)
    stopped = ~healthy
    if check_params:
        stopped = stopped | ~finite_per_member([p for group in groups for p in group.params])
    failed.copy_(stopped)
    norms = {f"grad_norm_{name}": torch.where(healthy, n, 0.0) for name, n in norms.items()}
    return healthy, norms, factors


def _key_of(tensor: torch.Tensor, params: TensorDictBase) -> Any:
    for key, value in params.items(True, True):
        if value is tensor:
            return key
    raise LookupError("an optimizer parameter is not in the stacked parameters")


class UpdateStep:
    """An algorithm's optimisation step over its live member-stacked state, built once.

    Args:
        loss: the update's loss (:data:`LossFn`), chosen by the algorithm at construction.
        params: the stacked parameters (every tensor ``loss`` may read, by key).
        groups: the optimizers; their parameters are what the step differentiates.
        failed: the fault flags ``[n]`` (written in place).
        loss_terms: the keys of ``loss``'s output whose sum is each member's total loss.
        max_grad_norm: per-member clipping of the groups with ``clip`` (0: none), one number or
            each member's ``[n]`` (written in place when the setting is tuned).
        targets: ``(target, online)`` tensor pairs of the soft target update, by ``tau`` (one
            number, or each member's ``[n]``).
        check_params: flag members whose parameters went non-finite in the step.
        reads: the keys of the other stacked tensors ``loss`` reads through ``p`` (its buffers,
            target networks); None: every one. The fewer, the fewer inputs a compiled graph guards.
        not_compilable: why ``torch.compile`` cannot take this step (None: it can), in one line.
    """

    def __init__(
        self,
        loss: LossFn,
        params: TensorDictBase,
        groups: Sequence[OptimizerGroup],
        failed: torch.Tensor,
        *,
        loss_terms: Sequence[str],
        max_grad_norm: float | torch.Tensor = 0.0,
        targets: Sequence[tuple[torch.Tensor, torch.Tensor]] = (),
        tau: float | torch.Tensor = 0.0,
        check_params: bool = False,
        reads: Sequence[Any] | None = None,
        not_compilable: str | None = None,
    ) -> None:
        self.loss = loss
        self.params = params
        self.groups = list(groups)
        self.failed = failed
        self.loss_terms = tuple(loss_terms)
        self.max_grad_norm = max_grad_norm if isinstance(max_grad_norm, torch.Tensor) else float(max_grad_norm)
        self.targets = list(targets)
        self.tau = tau if isinstance(tau, torch.Tensor) else float(tau)
        self.check_params = check_params
        self.not_compilable = not_compilable
        self.trainable = [p for group in self.groups for p in group.optimizer.params]
        self.trainable_keys = [_key_of(p, params) for p in self.trainable]
        trainable_ids = {id(p) for p in self.trainable}
        others = [k for k, v in params.items(True, True) if id(v) not in trainable_ids]
        if reads is not None:
            unknown = [k for k in reads if k not in others]
            if unknown:
                raise KeyError(f"the loss reads {unknown}, which are not untrained stacked tensors")
            others = list(reads)
        self.other_keys = others
        self.sizes = [len(group.optimizer.params) for group in self.groups]
        self._compiled: Callable | None = None
        self._states: dict[bool, tuple] = {}
        self.stats = None  # the CompileStats of train.compile, once compiled

    # -- the step, as one function of plain tensors -------------------------------------------------
    def _step(
        self, functional: bool, trainable, others, exp_avgs, exp_avg_sqs, steps, lrs, failed, targets, inputs, draws
    ):
        def total_loss(weights):
            p = dict(zip(self.trainable_keys, weights))
            p.update(zip(self.other_keys, others))
            out = self.loss(p, inputs, draws)
            total = sum(out[key] for key in self.loss_terms)
            # members share no weights: the gradient of the sum is each member's own
            return total.sum(), (total.detach(), {key: out[key].detach() for key in out.keys()})

        if functional:  # inside torch.compile's graph
            grads, (total, out) = torch.func.grad(total_loss, has_aux=True)(tuple(trainable))
        else:
            with torch.enable_grad():
                summed, (total, out) = total_loss(tuple(trainable))
                grads = torch.autograd.grad(summed, trainable, allow_unused=True)
        groups, start = [], 0
        grouped = []
        for i, (group, size) in enumerate(zip(self.groups, self.sizes)):
            opt = group.optimizer
            end = start + size
            groups.append(
                _AdamTensors(
                    list(trainable[start:end]),
                    list(exp_avgs[start:end]),
                    list(exp_avg_sqs[start:end]),
                    steps[i],
                    lrs[i],
                    opt.betas,
                    opt.eps,
                    group.clip,
                    group.name,
                )
            )
            grouped.append(grads[start:end])
            start = end
        healthy, norms, factors = member_update_(
            groups,
            grouped,
            total,
            failed,
            max_grad_norm=self.max_grad_norm,
            targets=list(zip(targets[0::2], targets[1::2])),
            tau=self.tau,
            check_params=self.check_params,
        )
        return out, healthy, norms, factors

    def _state(self, functional: bool) -> tuple:
        """The live tensors the step reads and writes (detached aliases where it is compiled: the
        graph's in-place writes are then the update). Gathered once and kept: everything that
        changes them (an exploit, a checkpoint's load, a mutation) writes into them in place."""
        cached = self._states.get(functional)
        if cached is not None:
            return cached
        as_input = (lambda t: t.detach()) if functional else (lambda t: t)
        states = [group.optimizer.state for group in self.groups]
        cached = self._states[functional] = (
            tuple(as_input(p) for p in self.trainable),
            tuple(as_input(self.params.get(k)) for k in self.other_keys),
            tuple(s.get(("exp_avg", str(i))) for s, n in zip(states, self.sizes) for i in range(n)),
            tuple(s.get(("exp_avg_sq", str(i))) for s, n in zip(states, self.sizes) for i in range(n)),
            tuple(s.get("step") for s in states),
            tuple(s.get("lr") for s in states),
            self.failed,
            tuple(t for pair in self.targets for t in pair),
        )
        return cached

    def __call__(self, inputs: Any, draws: tuple = ()) -> tuple[dict[str, torch.Tensor], torch.Tensor, dict]:
        """One step of every member: ``(losses and diagnostics [n], healthy [n], gradient norms)``."""
        if self._compiled is not None:
            first = self.stats.first_step_s is None
            start = time.perf_counter()
            try:
                out, healthy, norms, _ = call_retrying_state_changes(
                    self._compiled, self.stats, *self._state(True), inputs, draws
                )
            except Exception as err:  # noqa: BLE001 - a compile failure falls back; an eager error re-raises below
                self._compiled = None
                warn_fallback(self.stats, err, "the update")
            else:
                if first:
                    self.stats.first_step_s = time.perf_counter() - start
                return out, healthy, norms
        # nothing ran before a compile failure: the graph is built before it runs
        out, healthy, norms, _ = self._step(False, *self._state(False), inputs, draws)
        return out, healthy, norms

    def compile(self, compiler: Callable[[Callable, str], Callable], name: str) -> None:
        """Hands the whole step to ``compiler`` (``torch.compile`` with the run's backend)."""
        if self.not_compilable is not None:
            raise ValueError(self.not_compilable)
        functional = lambda *args: self._step(True, *args)  # noqa: E731
        self._compiled = compiler(functional, name)

    @property
    def compiled(self) -> bool:
        return self._compiled is not None


def trainable_of(params: TensorDictBase, prefix: str) -> list[nn.Parameter]:
    """The stacked trainable tensors whose key starts with ``prefix`` (e.g. ``actor_network_params``)."""
    return [
        p
        for key, p in params.items(True, True)
        if (key[0] if isinstance(key, tuple) else key) == prefix and isinstance(p, nn.Parameter) and p.requires_grad
    ]
