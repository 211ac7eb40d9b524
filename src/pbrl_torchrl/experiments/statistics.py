"""Final-performance statistics of a campaign, with rliable (Agarwal et al., NeurIPS 2021).

Scores are one number per agent (a population member's final deterministic evaluation); a
variant's agents are all members of all its runs (the paper's S runs x |P| members = 8 agents).
Point estimates: mean, interquartile mean (IQM) and best agent; intervals: rliable's stratified
bootstrap (one task per call: a plain bootstrap over agents). Probability of improvement
P(X > Y) is the Mann-Whitney statistic divided by ``n_x * n_y`` (ties count one half), with its
bootstrap interval. rliable is used rather than a hand-written bootstrap because it is the
reference implementation reviewers expect for RL statistics; the seeded call is
:func:`pbrl_torchrl.curves.interval_estimates`, which the learning-curve bands use too.

The unit of a comparison is the run (:func:`run_improvement_probability`): members of one PBT
population are not independent (they copy each other's weights at every evolution), so an
interval over them is narrower than one over independent seeds would be, and it leaves out the
run-to-run spread. A run delivers one policy, the member its own end-of-run fitness ranks best,
and the runs of a variant are its independent seeds. The member-level figures stay, labelled as
members of one run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

# the one bootstrap of the package: learning-curve bands resample through it too
from pbrl_torchrl.curves import interval_estimates as _interval_estimates

__all__ = [
    "AGGREGATES",
    "PairedComparison",
    "aggregate_estimates",
    "improvement_probabilities",
    "paired_comparison",
    "run_improvement_probability",
]

#: the aggregate statistics, in table order
AGGREGATES = ("mean", "iqm", "best")


def _aggregate(scores: np.ndarray) -> np.ndarray:
    from rliable import metrics

    return np.array([metrics.aggregate_mean(scores), metrics.aggregate_iqm(scores), np.max(scores)])


def aggregate_estimates(
    scores: Mapping[str, np.ndarray], reps: int = 2000, seed: int = 0, level: float = 0.95
) -> dict[str, dict[str, tuple[float, float, float]]]:
    """``{variant: {"mean"|"iqm"|"best": (point, lo, hi)}}`` from ``scores[variant]`` (one score per agent)."""
    data = {k: np.asarray(v, dtype=np.float64).reshape(-1, 1) for k, v in scores.items()}
    points, intervals = _interval_estimates(data, _aggregate, reps, seed, level)
    return {
        k: {
            name: (float(points[k][i]), float(intervals[k][0, i]), float(intervals[k][1, i]))
            for i, name in enumerate(AGGREGATES)
        }
        for k in data
    }


def improvement_probabilities(
    scores: Mapping[str, np.ndarray], baseline: str, reps: int = 2000, seed: int = 0, level: float = 0.95
) -> dict[str, tuple[float, float, float]]:
    """``{variant: (P(variant > baseline), lo, hi)}`` for every variant other than ``baseline``."""
    from rliable import metrics

    base = np.asarray(scores[baseline], dtype=np.float64).reshape(-1, 1)
    pairs = {k: (np.asarray(v, dtype=np.float64).reshape(-1, 1), base) for k, v in scores.items() if k != baseline}
    if not pairs:
        return {}
    points, intervals = _interval_estimates(pairs, metrics.probability_of_improvement, reps, seed, level)
    return {k: (float(points[k]), float(np.ravel(intervals[k])[0]), float(np.ravel(intervals[k])[1])) for k in pairs}


def run_improvement_probability(
    runs: np.ndarray, reference_runs: np.ndarray, reps: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """``(P(a run of X > a run of Y), lo, hi)`` over independent runs: one score per run (its
    delivered policy's). rliable's stratified bootstrap resamples the runs of each side; with a
    single run on either side there is nothing to resample, so ``lo`` and ``hi`` are NaN rather
    than the degenerate interval [P, P] a bootstrap would print."""
    x, y = np.asarray(runs, dtype=np.float64).ravel(), np.asarray(reference_runs, dtype=np.float64).ravel()
    if x.size == 0 or y.size == 0:
        raise ValueError("run_improvement_probability needs at least one run on each side")
    p, lo, hi = improvement_probabilities({"x": x, "y": y}, "y", reps=reps, seed=seed, level=level)["x"]
    if min(x.size, y.size) < 2:
        return p, float("nan"), float("nan")
    return p, lo, hi


@dataclass(frozen=True)
class PairedComparison:
    """Runs of two variants compared seed by seed (runs of one seed share their prior draws and
    initial weights, so the seed is a block): how many pairs X wins, loses and ties, the one-sided
    sign test's p-value (ties left out) and the mean difference X - Y over the pairs."""

    ahead: int
    behind: int
    ties: int
    p_value: float  # P(at least `ahead` wins of ahead + behind fair coin flips); 1.0 with no untied pair
    mean_difference: float  # NaN with no pair

    @property
    def pairs(self) -> int:
        return self.ahead + self.behind + self.ties


def paired_comparison(runs: Mapping[int, float], reference_runs: Mapping[int, float]) -> PairedComparison:
    """X against Y over the seeds both ran (``{seed: delivered score}``). The sign test is the
    exact binomial tail, two lines of arithmetic (checked against ``scipy.stats.binomtest``): it
    needs no assumption about the size of the differences, which 2-5 pairs could not check."""
    seeds = sorted(set(runs) & set(reference_runs))
    diffs = np.asarray([float(runs[s]) - float(reference_runs[s]) for s in seeds], dtype=np.float64)
    ahead, behind = int((diffs > 0).sum()), int((diffs < 0).sum())
    n = ahead + behind
    p = sum(math.comb(n, k) for k in range(ahead, n + 1)) / 2**n if n else 1.0
    return PairedComparison(ahead, behind, len(seeds) - n, p, float(diffs.mean()) if seeds else float("nan"))
