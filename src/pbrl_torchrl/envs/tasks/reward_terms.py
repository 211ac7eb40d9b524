"""Reward terms as named functions with a weights dict: one idiom for every engine task.

The idea of Isaac Lab's ``RewTerm(func, weight)`` and MuJoCo Playground's ``_reward_<name>`` with
``reward_scales``: a task declares each term once, as a pure function of the step's quantities
with a default weight, so a recipe reweights a term, or switches it off with weight 0, from YAML
(``env.kwargs.reward_scales: {name: weight}``) without touching the task. The env reports every
declared term, weighted, as ``("reward_terms", name)``; the reward is their sum. (The gymnasium
tasks take the weights from gymnasium's own keyword arguments, ``ctrl_cost_weight`` and so on.)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Generic, TypeVar

import torch

Step = TypeVar("Step")


class RewardTerms(Generic[Step]):
    """A task's terms (``name -> term(step)``) and their weights, a recipe's overrides applied.

    ``split_costs``: sum the positive-weight terms, sum the negative-weight ones, then add the two
    (gymnasium's ``rewards - costs``, which keeps the gymnasium tasks bit-identical to it);
    otherwise the weighted terms are added in declaration order. ``clip``: bounds on a term's
    weighted value (gymnasium clips Humanoid's weighted contact cost).
    """

    def __init__(
        self,
        terms: Mapping[str, Callable[[Step], torch.Tensor]],
        weights: Mapping[str, float],
        overrides: Mapping[str, float] | None = None,
        *,
        split_costs: bool = False,
        clip: Mapping[str, tuple[float, float]] | None = None,
    ) -> None:
        if set(terms) != set(weights):
            raise ValueError(f"reward terms {sorted(terms)} and their weights {sorted(weights)} differ")
        overrides = dict(overrides or {})
        unknown = [name for name in overrides if name not in terms]
        if unknown:
            raise ValueError(
                f"unknown reward term(s) {', '.join(map(repr, unknown))} in reward_scales; allowed terms: {', '.join(terms)}"
            )
        self.terms = dict(terms)
        self.weights: dict[str, float] = {}
        for name in terms:
            weight = overrides.get(name, weights[name])
            if isinstance(weight, bool) or not isinstance(weight, (int, float)):
                raise TypeError(f"reward_scales[{name!r}] must be a number, got {weight!r}")
            self.weights[name] = float(weight)
        self.split_costs = split_costs
        self.clip = dict(clip or {})

    def __call__(
        self, step: Step, like: torch.Tensor, scale: float = 1.0
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``(reward, {name: term(step) * weight * scale})``, all shaped like ``like``.

        A zero-weight term is not evaluated (a switched-off term costs nothing and cannot turn the
        reward into NaN) and reports 0.
        """
        weighted = {}
        for name, term in self.terms.items():
            weight = self.weights[name]
            if weight == 0:
                continue
            value = term(step) * weight * scale
            if name in self.clip:
                value = value.clamp(*self.clip[name])
            weighted[name] = value
        if self.split_costs:
            gains = _sum(v for n, v in weighted.items() if self.weights[n] > 0)
            costs = _sum(v for n, v in weighted.items() if self.weights[n] < 0)
            total = _sum(x for x in (gains, costs) if x is not None)
        else:
            total = _sum(weighted.values())
        if total is None:
            total = torch.zeros_like(like)
        return total, {name: weighted[name] if name in weighted else torch.zeros_like(like) for name in self.terms}


def _sum(values: Iterable[torch.Tensor]) -> torch.Tensor | None:
    """Left-to-right sum, None if empty (a task's terms add in the order it declares them)."""
    total = None
    for v in values:
        total = v if total is None else total + v
    return total
