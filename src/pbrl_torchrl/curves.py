"""Learning curves as numbers: member series aligned on one grid, and the band around their mean.

Shared by the plots (:mod:`pbrl_torchrl.plotting`, which only draws) and the campaign report
(:mod:`pbrl_torchrl.experiments.report`); the final-score statistics of
:mod:`pbrl_torchrl.experiments.statistics` resample through the same :func:`interval_estimates`,
so every interval in a plot or report comes from one bootstrap: rliable's (Agarwal et al.,
NeurIPS 2021), the reference implementation reviewers expect for RL statistics.

Alignment: members log at their own iterations (a member with no finished episode has NaN, i.e.
no row). Every member series is put on a common x grid (``grid_points`` evenly spaced values
between the smallest first x and the largest last x) by **forward fill**: the value at grid point
x is the member's last logged value at or before x. A series is NaN before its first and after its
last logged x (it is never extended flat past its end).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd

__all__ = [
    "member_series",
    "aligned_member_curves",
    "interval_estimates",
    "bootstrap_ci",
    "Curve",
    "label_curve",
    "Band",
]

Band = Literal["minmax", "std"]


def member_series(df: pd.DataFrame, x: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """One (x, value) series per member, sorted by x, last value kept for a repeated x."""
    out = []
    for _, g in df.groupby("member", sort=True):
        g = g.sort_values([x, "iteration"], kind="stable").drop_duplicates(subset=[x], keep="last")
        out.append((g[x].to_numpy(dtype=np.float64), g["value"].to_numpy(dtype=np.float64)))
    return out


def _ffill_on_grid(xs: np.ndarray, ys: np.ndarray, grid: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(xs, grid, side="right") - 1
    out = np.where(idx >= 0, ys[np.clip(idx, 0, None)], np.nan)
    out[grid > xs[-1]] = np.nan  # never extend a series past its last point
    return out


def aligned_member_curves(
    series: Sequence[tuple[np.ndarray, np.ndarray]], grid_points: int = 200
) -> tuple[np.ndarray, np.ndarray]:
    """Forward-fill member series onto a common grid -> (grid [G], values [S, G], NaN where undefined)."""
    series = [(xs, ys) for xs, ys in series if len(xs)]
    if not series:
        return np.zeros(0), np.zeros((0, 0))
    lo = min(xs[0] for xs, _ in series)
    hi = max(xs[-1] for xs, _ in series)
    grid = np.linspace(lo, hi, grid_points) if hi > lo else np.array([lo])
    # keep every series' exact last point on the grid so its end is not cut by rounding
    grid = np.unique(np.concatenate([grid, [xs[-1] for xs, _ in series]]))
    return grid, np.stack([_ffill_on_grid(xs, ys, grid) for xs, ys in series])


def interval_estimates(score_dict: Mapping[str, Any], func: Callable, reps: int, seed: int, level: float):
    """rliable's ``get_interval_estimates`` (stratified percentile bootstrap), reproducible: its
    resampling draws from numpy's *global* generator (``np.random.choice``), not from
    ``random_state``, so the global generator is seeded here (and restored afterwards)."""
    from rliable import library as rly

    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch deprecates RandomState; rliable still passes one
            warnings.simplefilter("ignore", FutureWarning)
            return rly.get_interval_estimates(
                score_dict, func, reps=reps, confidence_interval_size=level, random_state=np.random.RandomState(seed)
            )
    finally:
        np.random.set_state(saved)


def bootstrap_ci(
    values: np.ndarray, axis: int = 0, n_boot: int = 1000, seed: int = 0, level: float = 0.95
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile-bootstrap confidence interval of the mean of ``values`` along ``axis`` (the
    runs, or agents), at every point of the other axes, through :func:`interval_estimates`.

    The entries along ``axis`` are resampled with replacement ``n_boot`` times (seeded: the
    interval is reproducible). A NaN entry (a run that has not reached that x) is left out: at
    each point only the entries defined there are resampled; a point where none is stays NaN.
    Returns ``(lo, hi)``, the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of the
    resampled means, with ``axis`` removed."""
    if not 0.0 < level < 1.0:
        raise ValueError("level must be in (0, 1)")
    if n_boot < 1:
        raise ValueError("n_boot must be >= 1")
    v = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0)
    n = v.shape[0]
    if n == 0:
        raise ValueError("bootstrap_ci needs at least one value along axis")
    rest = v.shape[1:]
    flat = v.reshape(n, -1)
    finite = np.isfinite(flat)
    lo = np.full(flat.shape[1], np.nan)
    hi = np.full(flat.shape[1], np.nan)
    # the points that have the same entries defined are resampled together, as one score matrix
    patterns, which = np.unique(finite.T, axis=0, return_inverse=True)
    for p, rows in enumerate(patterns):
        if not rows.any():
            continue
        cols = np.flatnonzero(np.ravel(which) == p)
        scores = flat[np.ix_(rows, cols)]  # [defined entries, points]
        _, intervals = interval_estimates({"mean": scores}, lambda s: np.mean(s, axis=0), n_boot, seed, level)
        lo[cols], hi[cols] = np.asarray(intervals["mean"]).reshape(2, -1)
    return lo.reshape(rest), hi.reshape(rest)


@dataclass(frozen=True)
class Curve:
    """What one label of a learning-curve plot shows: its mean curve, the band, how many runs,
    the band's description and the evolutions to mark."""

    grid: np.ndarray
    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_runs: int
    band_text: str
    evolutions: np.ndarray


def label_curve(
    runs: Sequence[Any], metric: str, x: str, band: Band, grid_points: int, ci_level: float, n_boot: int
) -> Curve | None:
    """The curve of one label: the mean over its runs of each run's population mean. Several runs:
    the band is a ``ci_level`` bootstrap CI of that mean across runs (the runs are the independent
    replicates; a PBT population's members copy each other). One run: the spread over its
    members, min-max or mean ± 1 std. ``runs`` are :class:`~pbrl_torchrl.logging.readback.RunData`."""
    from pbrl_torchrl.logging.readback import evolution_steps

    series: list[tuple[np.ndarray, np.ndarray]] = []
    owner: list[int] = []
    evolutions: list[np.ndarray] = []
    n_runs = 0
    for r in runs:
        s = [(xs, ys) for xs, ys in member_series(r.members[r.members["metric"] == metric], x) if len(xs)]
        if not s:
            continue
        series += s
        owner += [n_runs] * len(s)
        evolutions.append(evolution_steps(r.events, x))
        n_runs += 1
    grid, curves = aligned_member_curves(series, grid_points)
    if curves.size == 0:
        return None
    owner_arr = np.asarray(owner)
    with warnings.catch_warnings():  # grid points where no series is defined stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        if n_runs > 1:
            run_means = np.stack([np.nanmean(curves[owner_arr == i], axis=0) for i in range(n_runs)])
            mean = np.nanmean(run_means, axis=0)
            lo, hi = bootstrap_ci(run_means, axis=0, n_boot=n_boot, seed=0, level=ci_level)
            band_text = f"{ci_level:.0%} CI over runs"
        else:
            mean = np.nanmean(curves, axis=0)
            if band == "minmax":
                lo, hi = np.nanmin(curves, axis=0), np.nanmax(curves, axis=0)
                band_text = "min-max over members"
            else:
                sd = np.nanstd(curves, axis=0)
                lo, hi = mean - sd, mean + sd
                band_text = "±1 std over members"
    evo = np.unique(np.concatenate(evolutions)) if evolutions else np.zeros(0)
    return Curve(grid, mean, lo, hi, n_runs, band_text, evo)
