"""Paper-style learning-curve plots (matplotlib, Agg canvas) from the ``.rrd`` files written by :class:`~pbrl_torchrl.logging.RunLogger`.

Alignment: members log at their own iterations (a member with no finished
episode has NaN, i.e. no row). Every member series is put on a common x grid
(``grid_points`` evenly spaced values between the smallest first x and the
largest last x of the label's series) by **forward fill**: the value at grid
point x is the member's last logged value at or before x. A series is NaN
before its first and after its last logged x (it is never extended flat past
its end), and the mean/band at a grid point use the series defined there.

Curves and bands (:func:`plot_runs`, :func:`plot_tasks`): a label maps to the
paths of one or more runs (one run = the paths with the same recording id,
i.e. its segments). Each run contributes its **population mean** (mean over
its members at each grid point); the curve is the mean of those over runs.

* several runs: the band is a 95% percentile-bootstrap confidence interval of
  that mean **across runs** (:func:`bootstrap_ci`), because seeds/runs are the
  independent replicates; the members of one PBT population are not (they
  copy each other's weights at every evolution).
* one run: there is nothing to resample, so the band is the spread over that
  run's members: min-max (default) or mean ± 1 std.

The title says which band is drawn (or each legend entry does, when a panel
mixes both). Each evolution (a PBT exploit event at ``/events``) of a label's
runs is marked on its curve, with one "evolution" legend entry.

Unreadable segments (an empty file, a file with no recording) are skipped
with a :class:`SkippedSegmentWarning` instead of failing the whole figure.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .logging.readback import read_run, recording_id

__all__ = [
    "plot_runs",
    "plot_run",
    "plot_tasks",
    "learning_curves_figure",
    "aligned_member_curves",
    "member_series",
    "bootstrap_ci",
    "load_runs",
    "logged_metrics",
    "evolution_steps",
    "RunData",
    "SkippedSegmentWarning",
    "EVOLUTION_GID",
    "PAPER_STYLE",
]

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

#: ``gid`` of the marker lines drawn at evolutions (lets tests and callers find them).
EVOLUTION_GID = "evolution"
_EVOLUTION_MARKER = {"linestyle": "none", "marker": "|", "markersize": 11, "markeredgewidth": 1.6}
# The exploit event text of LineageEvent.describe(): "member 3 (fitness 1.2) <- member 0 (fitness 4.5); lr: ..."
# One such line per replaced member; one evolution = all of them at one step.
_EXPLOIT_EVENT = re.compile(r"^member \d+ \(fitness [^)]*\) <- member \d+ ")


class SkippedSegmentWarning(UserWarning):
    """A ``.rrd`` segment could not be read and was left out of a plot."""


@dataclass(frozen=True)
class RunData:
    """One run (one recording id): its readable segments, in order, and their tables."""

    recording_id: str
    paths: tuple[Path, ...]
    members: pd.DataFrame
    events: pd.DataFrame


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


# -- reading ----------------------------------------------------------------------------------
def _signature(paths: Sequence[Path]) -> tuple[tuple[str, int, int], ...]:
    """Cache key of a read: a file that grew or was rewritten (a live run) is read again."""
    out = []
    for p in paths:
        st = p.stat()
        out.append((str(p.resolve()), st.st_mtime_ns, st.st_size))
    return tuple(out)


@lru_cache(maxsize=64)
def _read_signature(sig: tuple[tuple[str, int, int], ...]) -> dict[str, pd.DataFrame]:
    return read_run([Path(s[0]) for s in sig])


def _read(paths: Sequence[Path]) -> dict[str, pd.DataFrame]:
    """``read_run`` with a small cache: ``pbrl plot`` checks the metric, draws per-run figures
    and the comparison figure from the same files, and each ``.rrd`` should be decoded once.
    Callers must not modify the returned frames."""
    return _read_signature(_signature(paths))


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")


def load_runs(paths: Path | str | Sequence[Path | str]) -> tuple[list[RunData], list[tuple[Path, str]]]:
    """Group ``paths`` into runs by recording id and read each; returns ``(runs, skipped)``.

    ``skipped`` lists ``(path, reason)`` for segments that could not be read (empty or
    cut-off files, a missing file): a plot of what was logged beats no plot, and the
    caller decides how to report them (``pbrl plot`` prints one line each).
    """
    skipped: list[tuple[Path, str]] = []
    groups: dict[str, list[Path]] = {}
    for p in _paths(paths):
        try:
            rid = recording_id(p)
        except Exception as err:  # any unreadable segment is reported and left out, never fatal
            skipped.append((p, _reason(err)))
            continue
        groups.setdefault(rid, []).append(p)
    runs: list[RunData] = []
    for rid, segs in groups.items():
        try:
            tables = _read(segs)
        except Exception:
            # find the bad segment(s): read one by one, keep the rest in order
            good = []
            for s in segs:
                try:
                    _read([s])
                    good.append(s)
                except Exception as err:
                    skipped.append((s, _reason(err)))
            if not good:
                continue
            try:
                tables = _read(good)
            except Exception as err:
                skipped += [(s, _reason(err)) for s in good]
                continue
            segs = good
        runs.append(RunData(rid, tuple(segs), tables["members"], tables["events"]))
    return runs, skipped


def _load_warn(paths: Path | str | Sequence[Path | str]) -> list[RunData]:
    runs, skipped = load_runs(paths)
    for p, why in skipped:
        warnings.warn(f"skipping unreadable segment {p}: {why}", SkippedSegmentWarning, stacklevel=3)
    return runs


def logged_metrics(runs: Sequence[RunData]) -> list[str]:
    """Sorted names of the per-member metrics logged in ``runs`` (what ``metric=`` can be)."""
    names: set[str] = set()
    for r in runs:
        names.update(r.members["metric"].unique().tolist())
    return sorted(names)


def evolution_steps(events: pd.DataFrame, x: str = "env_steps") -> np.ndarray:
    """The ``x`` values (``env_steps`` or ``iteration``) of each evolution in an events table.

    An evolution logs one exploit line per replaced member, all at the same step; other
    events (resume, rollout view, member failure) are not evolutions.
    """
    if events is None or len(events) == 0 or x not in events:
        return np.zeros(0)
    is_exploit = events["text"].astype(str).str.match(_EXPLOIT_EVENT)
    return np.unique(events.loc[is_exploit, x].to_numpy(dtype=np.float64))


# -- statistics -------------------------------------------------------------------------------
def bootstrap_ci(
    values: np.ndarray, axis: int = 0, n_boot: int = 1000, seed: int = 0, level: float = 0.95
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile-bootstrap confidence interval of the mean of ``values`` along ``axis``.

    Resamples the ``n`` entries along ``axis`` (runs) with replacement ``n_boot`` times,
    with ``np.random.default_rng(seed).integers(0, n, size=(n_boot, n))`` as the draws, so
    the interval is reproducible and can be checked by hand. NaN entries (a run that has
    not reached that x) are left out of each resample's mean. Returns ``(lo, hi)``, the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of the resampled means, with
    ``axis`` removed. numpy only, so plots need no extra statistics package.
    """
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
    idx = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
    # counts[b, i] = how often entry i is in resample b: the resampled means are a matrix
    # product, without materialising the [n_boot, n, ...] resampled array
    counts = np.zeros((n_boot, n))
    np.add.at(counts, (np.arange(n_boot)[:, None], idx), 1.0)
    finite = np.isfinite(flat)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = (counts @ np.where(finite, flat, 0.0)) / (counts @ finite.astype(np.float64))
    alpha = (1.0 - level) / 2.0
    with warnings.catch_warnings():  # an x where no run is defined stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanpercentile(means, [100.0 * alpha, 100.0 * (1.0 - alpha)], axis=0)
    return lo.reshape(rest), hi.reshape(rest)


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


@dataclass(frozen=True)
class _Curve:
    """What one label draws: mean curve, band, how many runs, and the band's description."""

    grid: np.ndarray
    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_runs: int
    band_text: str
    evolutions: np.ndarray


def _label_curve(
    runs: Sequence[RunData], metric: str, x: str, band: Band, grid_points: int, ci_level: float, n_boot: int
) -> _Curve | None:
    """Mean over runs of each run's population mean; CI across runs, or the member spread of one run."""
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
    return _Curve(grid, mean, lo, hi, n_runs, band_text, evo)


def _mark_evolutions(ax: Axes, xs: np.ndarray, grid: np.ndarray, curve: np.ndarray, color) -> bool:
    """Ticks on ``curve`` at each evolution ``xs`` inside its defined range; True if any drawn."""
    ok = np.isfinite(curve)
    if not ok.any() or len(xs) == 0:
        return False
    gx, gy = grid[ok], curve[ok]
    xs = xs[(xs >= gx[0]) & (xs <= gx[-1])]
    if len(xs) == 0:
        return False
    ax.plot(xs, np.interp(xs, gx, gy), color=color, gid=EVOLUTION_GID, label="_nolegend_", zorder=3,
            markeredgecolor="black", alpha=0.8, **_EVOLUTION_MARKER)
    return True


def _mark_evolutions_on_axis(ax: Axes, xs: np.ndarray, logged_x: pd.Series) -> bool:
    """Ticks along the bottom of ``ax`` at each evolution within the logged x range.

    Used where members are drawn one by one: a tick on the dashed mean would hide in it."""
    if len(xs) == 0 or len(logged_x) == 0:
        return False
    xs = xs[(xs >= logged_x.min()) & (xs <= logged_x.max())]
    if len(xs) == 0:
        return False
    ax.plot(xs, np.full(len(xs), 0.03), transform=ax.get_xaxis_transform(), color="black", alpha=0.8,
            gid=EVOLUTION_GID, label="_nolegend_", zorder=3, **_EVOLUTION_MARKER)
    return True


def _evolution_handle() -> Line2D:
    return Line2D([], [], color="black", alpha=0.8, label="evolution", **_EVOLUTION_MARKER)


def _draw_runs(
    ax: Axes,
    runs: Mapping[str, Sequence[Path | str]],
    metric: str,
    x: str,
    band: Band,
    grid_points: int,
    ci_level: float = 0.95,
    n_boot: int = 1000,
) -> list[str]:
    """Draws one mean curve with a shaded band per label on ``ax``; returns the band texts drawn.

    The legend names each label once, with ``, N runs`` when it averages several runs;
    when the panel's curves do not all have the same kind of band, each entry says its own.
    """
    drawn: list[tuple[Line2D, str, _Curve]] = []
    any_evolution = False
    for i, (label, paths) in enumerate(runs.items()):
        curve = _label_curve(_load_warn(paths), metric, x, band, grid_points, ci_level, n_boot)
        if curve is None:
            continue
        color = _COLORS[i % len(_COLORS)]
        (line,) = ax.plot(curve.grid, curve.mean, color=color)
        ax.fill_between(curve.grid, curve.lo, curve.hi, color=color, alpha=0.2, linewidth=0)
        any_evolution |= _mark_evolutions(ax, curve.evolutions, curve.grid, curve.mean, color)
        drawn.append((line, label, curve))
    ax.set_xlabel(_label_x(x))
    ax.set_ylabel(metric.replace("_", " "))
    band_texts = list(dict.fromkeys(c.band_text for _, _, c in drawn))
    if drawn:
        handles, labels = [], []
        for line, label, c in drawn:
            text = label + (f", {c.n_runs} runs" if c.n_runs > 1 else "")
            if len(band_texts) > 1:
                text += f" (band: {c.band_text})"
            handles.append(line)
            labels.append(text)
        if any_evolution:
            handles.append(_evolution_handle())
            labels.append("evolution")
        ax.legend(handles, labels, loc="best")
    else:
        ax.text(0.5, 0.5, f"no data for {metric!r}", ha="center", va="center", transform=ax.transAxes)
    return band_texts


def learning_curves_figure(
    tasks: Mapping[str, Mapping[str, Sequence[Path | str]]],
    metric: str = "episode_return",
    x: str = "env_steps",
    band: Band = "minmax",
    grid_points: int = 200,
    ci_level: float = 0.95,
    n_boot: int = 1000,
) -> Figure:
    """The figure :func:`plot_tasks` saves (one panel per task), for callers that inspect or restyle it."""
    if band not in ("minmax", "std"):
        raise ValueError("band must be 'minmax' or 'std'")
    if not 0.0 < ci_level < 1.0:
        raise ValueError("ci_level must be in (0, 1)")
    with matplotlib.rc_context(PAPER_STYLE):
        fig, axes = _figure(len(tasks))
        for ax, (task, runs) in zip(axes, tasks.items()):
            band_texts = _draw_runs(ax, runs, metric, x, band, grid_points, ci_level, n_boot)
            head = f"{task}: " if task else ""
            shaded = f", shaded {band_texts[0]}" if len(band_texts) == 1 else ""
            ax.set_title(f"{head}{metric.replace('_', ' ')}: mean{shaded}")
        fig.tight_layout()
    return fig


def plot_runs(
    runs: Mapping[str, Sequence[Path | str]],
    metric: str = "episode_return",
    out: Path | str = "learning_curves.png",
    x: str = "env_steps",
    band: Band = "minmax",
    grid_points: int = 200,
    title: str | None = None,
    ci_level: float = 0.95,
    n_boot: int = 1000,
) -> Path:
    """Learning curves, one per label: mean over its runs of each run's population mean, shaded band.

    ``runs`` maps a legend label (e.g. ``"PPO baseline, 4 seeds"``, ``"PBRL-PPO |P|=4"``) to
    ``.rrd`` paths; paths with the same recording id are segments of one run, and the legend
    adds ``", N runs"`` when there are several. With several runs the band is a ``ci_level``
    bootstrap CI across runs; with one run ``band`` chooses the spread over its members:
    ``"minmax"`` (min to max) or ``"std"`` (mean ± 1 std). Evolutions are marked on the curves.
    Returns ``out``.
    """
    return plot_tasks(
        {title or "": runs}, metric=metric, out=out, x=x, band=band, grid_points=grid_points,
        ci_level=ci_level, n_boot=n_boot,
    )


def plot_tasks(
    tasks: Mapping[str, Mapping[str, Sequence[Path | str]]],
    metric: str = "episode_return",
    out: Path | str = "learning_curves.png",
    x: str = "env_steps",
    band: Band = "minmax",
    grid_points: int = 200,
    ci_level: float = 0.95,
    n_boot: int = 1000,
) -> Path:
    """The paper's figure layout: one panel per task (``tasks[task] = runs`` as in :func:`plot_runs`)."""
    fig = learning_curves_figure(tasks, metric, x, band, grid_points, ci_level, n_boot)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with matplotlib.rc_context(PAPER_STYLE):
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
    their own logged points (no alignment); the dashed mean uses the forward-fill grid;
    evolutions are ticks along the x axis. Files are named ``<metric>.png`` (``/`` in a metric
    becomes ``__``). Returns the paths (none if no segment could be read).
    """
    loaded = _load_warn(path)
    if len(loaded) > 1:
        raise ValueError(f"plot_run takes the segments of one run, got {len(loaded)} recording ids")
    if not loaded:
        return []
    run = loaded[0]
    df = run.members
    evolutions = evolution_steps(run.events, x)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    names = list(dict.fromkeys(df["metric"])) if metrics is None else list(metrics)
    with matplotlib.rc_context(PAPER_STYLE):
        for metric in names:
            sub = df[df["metric"] == metric]
            fig, ax = _figure()
            members = sorted(sub["member"].unique())
            for m in members:
                xs, ys = member_series(sub[sub["member"] == m], x)[0]
                color = _COLORS[m % len(_COLORS)]
                ax.plot(xs, ys, color=color, linewidth=1.2, alpha=0.85, label=f"m{m:02d}")
            grid, curves = aligned_member_curves(member_series(sub, x))
            if curves.size and len(members) > 1:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    ax.plot(grid, np.nanmean(curves, axis=0), color="black", linestyle="--", label="mean")
            marked = _mark_evolutions_on_axis(ax, evolutions, sub[x])
            ax.set_xlabel(_label_x(x))
            ax.set_ylabel(metric.replace("_", " "))
            ax.set_title(f"{metric}: {len(members)} members")
            if len(members) <= 16:
                handles, labels = ax.get_legend_handles_labels()
                if marked:
                    handles.append(_evolution_handle())
                    labels.append("evolution")
                ax.legend(handles, labels, loc="best", ncol=2 if len(members) > 6 else 1, fontsize=8)
            fig.tight_layout()
            target = out_dir / f"{_file_stem(metric)}.png"
            fig.savefig(target)
            written.append(target)
    return written
