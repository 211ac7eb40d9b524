"""Paper-style learning-curve plots (matplotlib, Agg canvas) from the ``.rrd`` files written by :class:`~pbrl_torchrl.logging.RunLogger`.

Alignment: members log at their own iterations (a member with no finished
episode has NaN, i.e. no row). Every member series is put on a common x grid
(``grid_points`` evenly spaced values between the smallest first x and the
largest last x of the label's series) by **forward fill**: the value at grid
point x is the member's last logged value at or before x. A series is NaN
before its first and after its last logged x (it is never extended flat past
its end), and the mean/band at a grid point use the series defined there.

``plot_runs`` pools every member series of every run of a label (one run =
the paths with the same recording id, i.e. its segments; several recording
ids = several runs/seeds) and draws their mean with a shaded band: min-max
(default) or mean ± 1 std, said in the legend.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .logging.readback import group_segments, read_member_scalars

__all__ = ["plot_runs", "plot_run", "aligned_member_curves", "PAPER_STYLE"]

Band = Literal["minmax", "std"]

PAPER_STYLE = {
    "figure.dpi": 110,
    "savefig.dpi": 150,
    "font.size": 11,
    "axes.titlesize": 12,
    "axes.labelsize": 11,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linestyle": "-",
    "legend.frameon": False,
    "legend.fontsize": 10,
    "lines.linewidth": 2.0,
    "axes.formatter.limits": (-3, 4),  # scientific x labels for env steps (x1e7)
    "axes.formatter.use_mathtext": True,
}

# Same member colors as the Rerun logger (tab10, then hsv).
_COLORS = matplotlib.colormaps["tab10"].colors
_X_LABELS = {"env_steps": "environment steps per member", "iteration": "iteration"}


def _figure(panels: int | None = None):
    """A Figure on an Agg canvas: no pyplot, no global backend switch, nothing to close.
    With ``panels``, a row of that many axes (returned as a list)."""
    fig = Figure(figsize=(6.4 * (panels or 1), 4.2))
    FigureCanvasAgg(fig)
    if panels is None:
        return fig, fig.subplots()
    axes = fig.subplots(1, panels, squeeze=False)[0]
    return fig, list(axes)


def _label_x(x: str) -> str:
    return _X_LABELS.get(x, x)


def _file_stem(metric: str) -> str:
    return metric.replace("/", "__")


def _paths(p: Path | str | Sequence[Path | str]) -> list[Path]:
    return [Path(p)] if isinstance(p, (str, Path)) else [Path(q) for q in p]


def _series(df: pd.DataFrame, x: str) -> list[tuple[np.ndarray, np.ndarray]]:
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


def _draw_runs(ax, runs: Mapping[str, Sequence[Path | str]], metric: str, x: str, band: Band, grid_points: int) -> int:
    """Draws one mean curve with a shaded band per label on ``ax``; returns how many were drawn."""
    plotted = 0
    for i, (label, paths) in enumerate(runs.items()):
        series: list[tuple[np.ndarray, np.ndarray]] = []
        groups = group_segments(_paths(paths))
        for segs in groups.values():
            df = read_member_scalars(segs)
            df = df[df["metric"] == metric]
            series += _series(df, x)
        grid, curves = aligned_member_curves(series, grid_points)
        if curves.size == 0:
            continue
        with warnings.catch_warnings():  # grid points where no series is defined stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(curves, axis=0)
            if band == "minmax":
                lo, hi = np.nanmin(curves, axis=0), np.nanmax(curves, axis=0)
            else:
                sd = np.nanstd(curves, axis=0)
                lo, hi = mean - sd, mean + sd
        color = _COLORS[i % len(_COLORS)]
        n_runs = len(groups)
        extra = f"{len(series)} series" + (f", {n_runs} runs" if n_runs > 1 else "")
        ax.plot(grid, mean, color=color, label=f"{label} ({extra})")
        ax.fill_between(grid, lo, hi, color=color, alpha=0.2, linewidth=0)
        plotted += 1
    ax.set_xlabel(_label_x(x))
    ax.set_ylabel(metric.replace("_", " "))
    if plotted:
        ax.legend(loc="best")
    else:
        ax.text(0.5, 0.5, f"no data for {metric!r}", ha="center", va="center", transform=ax.transAxes)
    return plotted


def plot_runs(
    runs: Mapping[str, Sequence[Path | str]],
    metric: str = "episode_return",
    out: Path | str = "learning_curves.png",
    x: str = "env_steps",
    band: Band = "minmax",
    grid_points: int = 200,
    title: str | None = None,
) -> Path:
    """Learning curves, one per label: mean over all member series of all its runs, shaded band.

    ``runs`` maps a legend label (e.g. ``"PPO baseline (8 seeds)"``, ``"PBRL n=4"``) to
    ``.rrd`` paths; paths with the same recording id are segments of one run. ``band`` is
    ``"minmax"`` (min to max over the series) or ``"std"`` (mean ± 1 std). Returns ``out``.
    """
    return plot_tasks({title or "": runs}, metric=metric, out=out, x=x, band=band, grid_points=grid_points)


def plot_tasks(
    tasks: Mapping[str, Mapping[str, Sequence[Path | str]]],
    metric: str = "episode_return",
    out: Path | str = "learning_curves.png",
    x: str = "env_steps",
    band: Band = "minmax",
    grid_points: int = 200,
) -> Path:
    """The paper's figure layout: one panel per task (``tasks[task] = runs`` as in :func:`plot_runs`)."""
    if band not in ("minmax", "std"):
        raise ValueError("band must be 'minmax' or 'std'")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    band_text = "min-max" if band == "minmax" else "±1 std"
    with matplotlib.rc_context(PAPER_STYLE):
        fig, axes = _figure(len(tasks))
        for ax, (task, runs) in zip(axes, tasks.items()):
            _draw_runs(ax, runs, metric, x, band, grid_points)
            head = f"{task}: " if task else ""
            ax.set_title(f"{head}{metric.replace('_', ' ')}: mean, shaded {band_text}")
        fig.tight_layout()
        fig.savefig(out)
    return out


def plot_run(
    path: Path | str | Sequence[Path | str],
    out_dir: Path | str,
    x: str = "env_steps",
    metrics: Sequence[str] | None = None,
) -> list[Path]:
    """One PNG per logged member metric of one run (all members overlaid, population mean dashed).

    ``path`` is one ``.rrd`` file or the segments of one run. Members are drawn from
    their own logged points (no alignment); the dashed mean uses the forward-fill grid.
    Files are named ``<metric>.png`` (``/`` in a metric becomes ``__``). Returns the paths.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    df = read_member_scalars(_paths(path))
    written: list[Path] = []
    names = list(dict.fromkeys(df["metric"])) if metrics is None else list(metrics)
    with matplotlib.rc_context(PAPER_STYLE):
        for metric in names:
            sub = df[df["metric"] == metric]
            fig, ax = _figure()
            members = sorted(sub["member"].unique())
            for m in members:
                xs, ys = _series(sub[sub["member"] == m], x)[0]
                color = _COLORS[m % len(_COLORS)]
                ax.plot(xs, ys, color=color, linewidth=1.2, alpha=0.85, label=f"m{m:02d}")
            grid, curves = aligned_member_curves(_series(sub, x))
            if curves.size and len(members) > 1:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    ax.plot(grid, np.nanmean(curves, axis=0), color="black", linestyle="--", label="mean")
            ax.set_xlabel(_label_x(x))
            ax.set_ylabel(metric.replace("_", " "))
            ax.set_title(f"{metric}: {len(members)} members")
            if len(members) <= 16:
                ax.legend(loc="best", ncol=2 if len(members) > 6 else 1, fontsize=8)
            fig.tight_layout()
            target = out_dir / f"{_file_stem(metric)}.png"
            fig.savefig(target)
            written.append(target)
    return written
