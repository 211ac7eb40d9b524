"""Declarations of mutable hyperparameters and their per-member values.

Every member's hyperparameters live in one ``TensorDict`` of batch size ``[n]`` (one float64 scalar
per key and member). A :class:`HyperparameterSpace` says, for each key, its prior range, its scale
(linear or log) and whether PBT mutates it, so mutation operators can stay generic; the algorithm
writes each value where it takes effect (``apply_hyperparameters``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import torch
from tensordict import TensorDict

Scale = Literal["linear", "log"]


@dataclass(frozen=True)
class Hyperparameter:
    """One mutable hyperparameter.

    ``low``/``high`` bound the prior (initial sampling, resampling) and, when clamping is on,
    every mutated value. ``default`` is the value a non-evolving baseline uses. ``mutable=False``
    keeps the value out of the explore step: it is drawn at the start and a replaced member
    inherits its parent's value with the weights, but no mutation rewrites it (for a value whose
    mutation would do nothing: PPO's entropy coefficient under a fixed variance, or an initial
    value such as the learned log-std's starting variance).
    """

    name: str
    low: float
    high: float
    default: float
    scale: Scale = "linear"
    mutable: bool = True

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"hyperparameter name must be a non-empty string, got {self.name!r}")
        for attr in ("low", "high", "default"):
            value = getattr(self, attr)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"hyperparameter {self.name!r}: {attr} must be a finite number, got {value!r}")
        if not self.low < self.high:
            raise ValueError(f"hyperparameter {self.name!r}: low ({self.low}) must be < high ({self.high})")
        if not self.low <= self.default <= self.high:
            raise ValueError(
                f"hyperparameter {self.name!r}: default ({self.default}) must lie in [low, high] = [{self.low}, {self.high}]"
            )
        if self.scale not in ("linear", "log"):
            raise ValueError(f"hyperparameter {self.name!r}: scale must be 'linear' or 'log', got {self.scale!r}")
        if self.scale == "log" and self.low <= 0:
            raise ValueError(f"hyperparameter {self.name!r}: log scale needs low > 0, got low={self.low}")


@dataclass
class HyperparameterSpace:
    """An ordered set of :class:`Hyperparameter` with sampling and clamping for ``[n]`` TensorDicts."""

    specs: Sequence[Hyperparameter] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        self.specs = tuple(self.specs)
        names = [s.name for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate hyperparameter names in {names}")
        self._by_name = {s.name: s for s in self.specs}

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    @property
    def mutable_names(self) -> list[str]:
        """The keys the explore step rewrites."""
        return [s.name for s in self.specs if s.mutable]

    def __getitem__(self, name: str) -> Hyperparameter:
        return self._by_name[name]

    def __iter__(self) -> Iterable[Hyperparameter]:
        return iter(self.specs)

    def __len__(self) -> int:
        return len(self.specs)

    def defaults(self, n: int) -> TensorDict:
        """Every member at the spec's default value (the non-evolving baseline)."""
        return TensorDict(
            {s.name: torch.full((n,), float(s.default), dtype=torch.float64) for s in self.specs}, batch_size=[n]
        )

    def sample(self, n: int, generator: torch.Generator) -> TensorDict:
        """Draws ``n`` members from the prior: uniform, or log-uniform for ``scale="log"``."""
        values = {}
        for s in self.specs:
            u = torch.rand(n, generator=generator, dtype=torch.float64)
            if s.scale == "log":
                values[s.name] = torch.exp(math.log(s.low) + u * (math.log(s.high) - math.log(s.low)))
            else:
                values[s.name] = s.low + u * (s.high - s.low)
        return TensorDict(values, batch_size=[n])

    def clamp(self, values: TensorDict) -> TensorDict:
        """Returns a copy with each key clamped to ``[low, high]``."""
        return TensorDict(
            {s.name: values.get(s.name).clamp(s.low, s.high) for s in self.specs}, batch_size=values.batch_size
        )

    def check(self, values: TensorDict) -> None:
        """Raises if ``values`` lacks a key, has an unknown one, or holds a non-finite number."""
        missing = set(self.names) - set(values.keys())
        extra = set(values.keys()) - set(self.names)
        if missing or extra:
            raise KeyError(f"hyperparameter keys mismatch: missing {sorted(missing)}, unknown {sorted(extra)}")
        for name in self.names:
            if not torch.isfinite(values.get(name)).all():
                raise ValueError(f"hyperparameter {name!r} holds a non-finite value: {values.get(name).tolist()}")
