"""PB2: Population-Based Bandits (Parker-Holder et al., NeurIPS 2020) as an explore step.

At each evolution the population's last interval becomes data: for every member, the
hyperparameters it trained with since the previous evolution and how much its fitness changed
(relative to the fitness its weights had then: a replaced member's parent's). A Gaussian process on
(time, hyperparameters) -> fitness change, with time as one more input whose length scale is fitted
(so old intervals count less: the paper's time-varying GP), predicts which hyperparameters improve
fastest *now*; each replaced member gets the maximizer of an upper confidence bound (mean +
kappa * std) inside the bounds. Several children are chosen as a batch the paper's way (GP-BUCB,
Desautels et al. 2014): each point chosen, and every member that keeps training, is added to the GP
as a pending point at its predicted mean, which shrinks the uncertainty there, so the next child's
bound peaks elsewhere.

Inputs are normalized to [0, 1] per key (log-scale keys in log space), fitness changes are
standardized. The GP is scikit-learn's ``GaussianProcessRegressor`` (a maintained implementation
with marginal-likelihood fitting of the kernel; docs/dependencies.md). Every random draw (the
acquisition's candidate points, the optimizer's restarts) comes from the PBT generator, and the
data are the gathered population values every rank holds, so every rank decides the same. Until
the history holds ``min_rows`` intervals, the explore step is ``perturb`` and says so (a note the
trainer logs as an event).

Differences from Ray Tune's PB2: time enters a squared-exponential kernel with its own fitted
length scale instead of the paper's ``(1 - eps)^(|t - t'| / 2)`` factor, and the acquisition is
maximized over random candidates plus the parent's point rather than by restarted L-BFGS-B.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from pbrl_torchrl.population.hyperparameters import HyperparameterSpace
from pbrl_torchrl.population.mutation import Mutation, PerturbMutation, register_mutation


def to_unit(values: torch.Tensor, space: HyperparameterSpace, names: list[str]) -> torch.Tensor:
    """``[m, d]`` values of ``names`` -> ``[m, d]`` in [0, 1] (log-scale keys in log space)."""
    cols = []
    for j, name in enumerate(names):
        s = space[name]
        v = values[:, j].double().clamp(s.low, s.high)
        if s.scale == "log":
            cols.append((v.log() - math.log(s.low)) / (math.log(s.high) - math.log(s.low)))
        else:
            cols.append((v - s.low) / (s.high - s.low))
    return torch.stack(cols, 1)


def from_unit(unit: torch.Tensor, space: HyperparameterSpace, names: list[str]) -> torch.Tensor:
    """The inverse of :func:`to_unit` (clamped to the bounds)."""
    cols = []
    for j, name in enumerate(names):
        s = space[name]
        u = unit[:, j].double().clamp(0.0, 1.0)
        if s.scale == "log":
            cols.append(torch.exp(math.log(s.low) + u * (math.log(s.high) - math.log(s.low))).clamp(s.low, s.high))
        else:
            cols.append((s.low + u * (s.high - s.low)).clamp(s.low, s.high))
    return torch.stack(cols, 1)


@register_mutation("pb2")
@dataclass
class PB2Mutation(Mutation):
    """``population.mutation: pb2``. ``kappa``: weight of the GP's standard deviation in the
    bound; ``candidates``: random points per key the bound is evaluated at; ``min_rows``: intervals
    of history before the GP decides (``perturb`` until then); ``max_rows``: the newest intervals kept."""

    kappa: float = 2.0
    candidates: int = 512
    min_rows: int = 4
    max_rows: int = 256
    perturb_low: float = 0.8
    perturb_high: float = 1.2
    clamp: bool = True
    # history: one row per member and interval (time, fitness change, hyperparameters), and the
    # previous evolution's fitness and plan (to know where each member's weights started)
    rows: list = field(default_factory=list, repr=False)
    previous: dict | None = field(default=None, repr=False)
    now: float = field(default=0.0, repr=False)
    names: list = field(default_factory=list, repr=False)
    _notes: list = field(default_factory=list, repr=False)
    _keeping: Any = field(default=None, repr=False)  # [members that keep training, d]: GP-BUCB's pending points

    def __post_init__(self) -> None:
        if not self.kappa >= 0:
            raise ValueError(f"pb2 kappa must be >= 0, got {self.kappa}")
        if self.candidates < 1 or self.min_rows < 2 or self.max_rows < self.min_rows:
            raise ValueError(
                f"pb2 needs candidates >= 1 and 2 <= min_rows <= max_rows, got {self.candidates}, "
                f"{self.min_rows}, {self.max_rows}"
            )

    @classmethod
    def from_config(cls, population: Any) -> PB2Mutation:
        return cls(perturb_low=population.perturb_low, perturb_high=population.perturb_high, clamp=population.clamp)

    # -- history -----------------------------------------------------------------------------
    def observe(
        self, time: int, hyperparameters: TensorDictBase, fitness: torch.Tensor, plan: Any, space: HyperparameterSpace
    ) -> None:
        """At an evolution, before the explore step: the interval since the previous evolution
        becomes data (``hyperparameters``: what every member trained with, ``fitness``: now)."""
        names = space.mutable_names
        if self.names and self.names != names:
            raise ValueError(f"pb2 history was recorded for keys {self.names}, this space mutates {names}")
        self.names = list(names)
        fitness = fitness.detach().double().cpu()
        if self.previous is not None:
            start = self.previous["fitness"].clone()
            children, parents = self.previous["children"], self.previous["parents"]
            start[children] = self.previous["fitness"][parents]  # a child's weights started at its parent's fitness
            change = fitness - start
            values = torch.stack([hyperparameters.get(k).double().cpu() for k in names], 1)
            for i in torch.nonzero(torch.isfinite(change)).flatten().tolist():
                self.rows.append([float(time), float(change[i]), *values[i].tolist()])
            self.rows = self.rows[-self.max_rows :]
        self.previous = {
            "fitness": fitness.clone(),
            "children": plan.children.clone().long().cpu(),
            "parents": plan.parents.clone().long().cpu(),
        }
        self.now = float(time)
        self._keeping = torch.stack([hyperparameters.get(k).double().cpu() for k in names], 1)
        self._keeping = self._keeping[
            torch.ones(len(fitness), dtype=torch.bool).index_fill_(0, plan.children.long().cpu(), False)
        ]

    def pop_notes(self) -> list[str]:
        notes, self._notes = self._notes, []
        return notes

    # -- explore -----------------------------------------------------------------------------
    def _mutate(self, parents: TensorDict, space: HyperparameterSpace, generator: torch.Generator) -> TensorDict:
        names = space.mutable_names
        if len(self.rows) < self.min_rows or not names:
            self._notes.append(
                f"pb2: {len(self.rows)} interval(s) of history, fewer than the {self.min_rows} the GP "
                "needs; this evolution explores by perturb"
            )
            return PerturbMutation(self.perturb_low, self.perturb_high, clamp=self.clamp)._mutate(
                parents, space, generator
            )
        data = torch.tensor(self.rows, dtype=torch.float64)
        chosen = self.choose(data, parents, space, names, generator)
        out = {name: parents.get(name).clone() for name in space.names}
        for j, name in enumerate(names):
            out[name] = chosen[:, j]
        return TensorDict(out, batch_size=parents.batch_size)

    def choose(
        self,
        data: torch.Tensor,
        parents: TensorDict,
        space: HyperparameterSpace,
        names: list[str],
        generator: torch.Generator,
    ) -> torch.Tensor:
        """``[m, d]`` new values for the ``m`` children: sequential UCB with pending points."""
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        d = len(names)
        times, change, values = data[:, 0], data[:, 1], data[:, 2:]
        t_scale = max(float(times.max() - times.min()), 1.0)
        t_unit = ((times - times.min()) / t_scale).unsqueeze(1)
        now = (self.now - float(times.min())) / t_scale
        x = torch.cat([t_unit, to_unit(values, space, names)], 1).numpy()
        y = change.numpy()
        y = (y - y.mean()) / (y.std() if y.std() > 0 else 1.0)
        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(d + 1), (1e-2, 1e2)) + WhiteKernel(0.1, (1e-6, 1e1))
        gp = GaussianProcessRegressor(kernel, normalize_y=False, n_restarts_optimizer=0, random_state=0)
        with warnings.catch_warnings():  # a length scale at its bound is a fact of small data, not an error
            warnings.simplefilter("ignore")
            gp.fit(x, y)
        m = parents.batch_size[0]
        parents_unit = to_unit(torch.stack([parents.get(k).double() for k in names], 1), space, names)
        pending = (
            to_unit(self._keeping, space, names)
            if self._keeping is not None and len(self._keeping)
            else torch.zeros(0, d, dtype=torch.float64)
        )
        chosen = []
        for j in range(m):
            cand = torch.rand(self.candidates * d, d, generator=generator, dtype=torch.float64)
            cand = torch.cat([parents_unit[j : j + 1], cand])
            xc = np.concatenate([np.full((len(cand), 1), now), cand.numpy()], 1)
            mean = gp.predict(xc)
            if len(pending):  # GP-BUCB: the same kernel conditioned on pending points at their predicted mean
                xp = np.concatenate([np.full((len(pending), 1), now), pending.numpy()], 1)
                hallucinated = GaussianProcessRegressor(gp.kernel_, optimizer=None, normalize_y=False)
                hallucinated.fit(np.concatenate([x, xp]), np.concatenate([y, gp.predict(xp)]))
                _, std = hallucinated.predict(xc, return_std=True)
            else:
                _, std = gp.predict(xc, return_std=True)
            best = int(np.argmax(mean + self.kappa * std))
            chosen.append(cand[best])
            pending = torch.cat([pending, cand[best : best + 1]])
        return from_unit(torch.stack(chosen), space, names)

    # -- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "rows": [list(r) for r in self.rows],
            "previous": self.previous,
            "now": self.now,
            "names": list(self.names),
            "keeping": self._keeping,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rows = [list(r) for r in state["rows"]]
        self.previous = state["previous"]
        self.now = float(state["now"])
        self.names = list(state["names"])
        self._keeping = state.get("keeping")
