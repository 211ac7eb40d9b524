"""One run's figures: each member's hyperparameter schedule with its exploits, the lineage (who
copied whom, when, at what fitness), and the summary figure ``pbrl train`` writes at its end.

``pbrl report`` draws the first two for every evolving run of a campaign, ``pbrl plot RUN`` for
every run it plots, and the summary figure composes them with the members' learning curve: they
live here, below the CLI and the report (``experiments`` is the top layer, which nothing but the
CLI imports), so the training loop can draw them too. They read a :class:`RunRecord`: the run's
logged scalars and events (its ``.rrd`` segments), ``lineage.jsonl`` and ``summary.json``;
:func:`load_run_record` builds one from a run folder. Everything draws on an Agg canvas (no
display) and is written atomically, never through a symlink (:mod:`pbrl_torchrl.safe_io`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from pbrl_torchrl.logging.readback import RunData, evolution_steps, load_runs, segment_paths
from pbrl_torchrl.plotting import (
    PAPER_STYLE,
    agg_figure,
    draw_member_metric,
    fit_layout,
    legend_outside,
    save_png,
    series_color,
)

__all__ = [
    "FITNESS_GID",
    "RunRecord",
    "draw_hyperparameter",
    "draw_lineage",
    "hyperparameter_figure",
    "lineage_figure",
    "load_run_record",
    "read_lineage",
    "subpopulation_of",
    "summary_figure",
    "write_run_figures",
    "write_summary_figure",
]

#: ``gid`` of the fitness labels at the lineage's arrows (lets tests and callers find them).
FITNESS_GID = "exploit-fitness"
_X_LABEL = "environment steps per member"
#: The summary figure is drawn at the end of every run, so it is kept cheap: screen resolution, and
#: tick labels without mathtext (parsing it took most of the figure's time).
_SUMMARY_STYLE = {**PAPER_STYLE, "axes.formatter.use_mathtext": False, "figure.dpi": 100}


@dataclass
class RunRecord:
    """One run as its figures and the report read it."""

    name: str
    folder: Path
    info: dict  # the campaign index's entry; at least {"population": n}
    evaluation: dict
    summary: dict
    lineage: list[dict]
    members: object  # pandas DataFrame of per-member scalars
    events: object

    def member_scores(self) -> list[float]:
        """Every member's final deterministic score: success rate where the task has one, else mean return."""
        ev = self.evaluation
        return ev["success_rate"] if ev.get("success_rate") is not None else ev["mean_return"]

    @property
    def delivered_member(self) -> int | None:
        """The member the run delivers: the best by the run's own fitness at its end
        (``summary.json``'s ``best_member``), never by the final evaluation; None if unknown."""
        best = self.summary.get("best_member")
        return None if best is None else int(best)

    @property
    def delivered_score(self) -> float:
        """The delivered member's final deterministic score (fresh episodes, the same seeds for every run)."""
        return float(self.member_scores()[self.delivered_member])

    @property
    def ranked_by(self) -> str:
        """What chose the delivered member (``summary.json``; runs from before the end-of-run
        ranking were ranked by their training window)."""
        return self.summary.get("ranked_by", "training window")


# -- reading a run folder ---------------------------------------------------------------------------
def read_lineage(folder: Path) -> list[dict]:
    """The rows of ``folder/lineage.jsonl`` (none when the run has not written it)."""
    path = Path(folder) / "lineage.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def read_run_config(folder: Path) -> dict:
    """The run's config.yaml as a dict (empty when it is missing or not a mapping)."""
    import yaml

    path = Path(folder) / "config.yaml"
    data = yaml.safe_load(path.read_text()) if path.is_file() else None
    return data if isinstance(data, dict) else {}


def _population_size(folder: Path, summary: dict, members: pd.DataFrame | None, lineage: list[dict]) -> int:
    """The run's member count: summary.json's fitness list, else config.yaml's population.size,
    and never fewer than the members its logs and lineage name (an unfinished run has no summary)."""
    size = len(summary.get("fitness") or [])
    if not size:
        size = int((read_run_config(folder).get("population") or {}).get("size") or 0)
    seen = [int(members["member"].max()) + 1] if members is not None and len(members) else []
    seen += [max(int(e["child"]), int(e["parent"])) + 1 for e in lineage]
    return max([size, *seen])


def load_run_record(folder: Path | str, data: RunData | None = None) -> RunRecord | None:
    """The run in ``folder`` (a ``pbrl train`` run folder) as its figures read it, or None when
    nothing readable is logged. ``data``: the recording already read from its segments (a folder
    can hold several recording ids), else every segment of ``run.rrd`` is read."""
    folder = Path(folder)
    if data is None:
        runs, _ = load_runs(segment_paths(folder / "run.rrd"))
        if not runs:
            return None
        data = runs[0]
    summary_path = folder / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    lineage = read_lineage(folder)
    info = {"population": _population_size(folder, summary, data.members, lineage)}
    return RunRecord(folder.name, folder, info, {}, summary, lineage, data.members, data.events)


def subpopulation_of(run: RunRecord) -> list[int] | None:
    """Each member's sub-population (population.subpopulations: equal contiguous blocks), from the
    run's config.yaml; None for a run of one population."""
    from pbrl_torchrl.population.subpopulations import Subpopulations

    population = read_run_config(run.folder).get("population") or {}
    frequencies = (population.get("subpopulations") or {}).get("frequencies") or []
    n = run.info["population"]
    if len(frequencies) < 2:
        return None
    try:
        split = Subpopulations(tuple(frequencies), n)  # the population's own rule of the split
    except ValueError:
        return None
    return [split.of(m) for m in range(n)]


def _member_label(member: int, groups: list[int] | None) -> str:
    return f"member {member}" if groups is None else f"member {member} (sub-pop {groups[member]})"


def _save(fig: Figure, path: Path) -> Path:
    """Written atomically, whole (legends outside the axes kept), never through a symlink (a
    received campaign or run folder may hold one)."""
    return save_png(fig, path.parent, path)


def _hyperparameter_keys(run: RunRecord) -> list[str]:
    if run.members is None or not len(run.members):
        return []
    return sorted(k for k in run.members["metric"].unique() if str(k).startswith("hp/"))


# -- hyperparameter schedules ---------------------------------------------------------------------
def draw_hyperparameter(ax: Axes, run: RunRecord, key: str, groups: list[int] | None) -> str:
    """Every member's value of hyperparameter ``key`` (``hp/<name>``) over time, as steps (it changes
    only at an evolution), a dot where an exploit rewrote it (a cross for a migration); returns the
    panel's title (set by the caller once the layout is done)."""
    df = run.members[run.members["metric"] == key]
    for member, g in df.groupby("member"):
        g = g.sort_values("env_steps")
        color = series_color(int(member))
        ax.step(g["env_steps"], g["value"], where="post", color=color, label=_member_label(int(member), groups))
        for e in (e for e in run.lineage if e["child"] == member):  # the exploit that rewrote this member
            value = e["new_hyperparameters"].get(key[3:])
            if value is not None:
                ax.plot([e["env_steps"]], [value], "x" if e.get("migration") else "o", color=color, markersize=4)
    ax.set_xlabel(_X_LABEL)
    return f"{key[3:]} (dots: exploits{', crosses: migrations' if groups else ''})"


def hyperparameter_figure(run: RunRecord, path: Path) -> Path | None:
    """``path``: one panel per hyperparameter, members' schedules with their exploits, the members'
    legend outside the last panel; None (nothing written) when the run logged no hyperparameter."""
    keys = _hyperparameter_keys(run)
    if not keys:
        return None
    groups = subpopulation_of(run)
    with matplotlib.rc_context(PAPER_STYLE):
        fig = agg_figure((5.0 * len(keys), 3.8))
        axes = [fig.add_subplot(1, len(keys), i + 1) for i in range(len(keys))]
        titles = [draw_hyperparameter(ax, run, key, groups) for ax, key in zip(axes, keys)]
        legend_outside(axes[-1], fontsize=7, ncol=1 + run.info["population"] // 17)
        fit_layout(fig, axes, titles)
    return _save(fig, path)


# -- lineage --------------------------------------------------------------------------------------
def _fitness_label(event: dict) -> str | None:
    """``"<parent's fitness> vs <replaced member's fitness>"`` at the evolution (lineage.jsonl's
    ``parent_fitness`` and ``child_fitness``): why that member was replaced. None without them."""
    parent, child = event.get("parent_fitness"), event.get("child_fitness")
    if parent is None or child is None:
        return None

    def fmt(x: float) -> str:
        return f"{x:.3g}" if math.isfinite(x) else "none"

    return f"{fmt(float(parent))} vs {fmt(float(child))}"


def draw_lineage(
    ax: Axes, run: RunRecord, groups: list[int] | None, max_labels: int | None = None, max_ticks: int | None = None
) -> str:
    """One line per member, an arrow parent -> replaced member at each exploit (dashed for a
    migration), labelled with the two members' fitness; returns the panel's title. In a panel of
    fixed height (the summary figure) ``max_labels`` leaves the labels out of a lineage with more
    exploits, and ``max_ticks`` names every k-th member only, so that neither turns into a smear."""
    n = run.info["population"]
    end = run.summary.get("env_steps_per_member", max(e["env_steps"] for e in run.lineage))
    for m in range(n):
        ax.hlines(m, 0, end, color=series_color(m), linewidth=1.5)
    for m in range(1, n) if groups else ():
        if groups[m] != groups[m - 1]:  # the boundary between two sub-populations
            ax.axhline(m - 0.5, color="0.6", linewidth=0.8, linestyle=":")
    labelled = False
    for e in run.lineage:
        ax.annotate(
            "",
            xy=(e["env_steps"], e["child"]),
            xytext=(e["env_steps"], e["parent"]),
            arrowprops={
                "arrowstyle": "->",
                "color": series_color(e["parent"]),
                "linewidth": 1.2,
                "linestyle": "--" if e.get("migration") else "-",
            },
        )
        label = _fitness_label(e) if max_labels is None or len(run.lineage) <= max_labels else None
        if label is not None:
            labelled = True
            ax.annotate(
                label,
                xy=(e["env_steps"], (e["parent"] + e["child"]) / 2),
                xytext=(4, 0),
                textcoords="offset points",
                fontsize=7,
                ha="left",
                va="center",
                gid=FITNESS_GID,
            )
    ticks = range(0, n, 1 if max_ticks is None else max(1, math.ceil(n / max_ticks)))
    ax.set_yticks(ticks, [_member_label(m, groups) for m in ticks])
    ax.set_xlabel(_X_LABEL)
    ax.grid(False)
    what = "parent -> replaced member" + (", labelled: fitness of parent vs replaced" if labelled else "")
    what += "; dashed: a migration between sub-populations" if groups else ""
    return f"{run.name}: lineage ({what})"


def lineage_figure(run: RunRecord, path: Path) -> Path | None:
    """``path``: who copied whom, when, at what fitness; None (nothing written) without exploits."""
    if not run.lineage:
        return None
    groups = subpopulation_of(run)
    with matplotlib.rc_context(PAPER_STYLE):
        fig = agg_figure((8.0, 0.5 * run.info["population"] + 1.8))
        ax = fig.add_subplot(1, 1, 1)
        title = draw_lineage(ax, run, groups)
        fit_layout(fig, [ax], [title])
    return _save(fig, path)


# -- the summary figure of pbrl train -------------------------------------------------------------
def summary_figure(run: RunRecord, x: str = "env_steps") -> Figure | None:
    """One figure of the run: the members' learning curve (episode return of the training episodes)
    and the lineage on top, one panel per hyperparameter schedule below; None when nothing is logged
    (no episode ended, no hyperparameter, no exploit)."""
    if run.members is None or not len(run.members):
        return None
    curve = run.members[run.members["metric"] == "episode_return"]
    keys = _hyperparameter_keys(run)
    top = (["curve"] if len(curve) else []) + (["lineage"] if run.lineage else [])
    if not top and not keys:
        return None
    groups = subpopulation_of(run)
    rows = [r for r in (top, keys) if r]
    cols = math.lcm(*(len(r) for r in rows))  # each row's panels share the width equally
    with matplotlib.rc_context(_SUMMARY_STYLE):
        fig = agg_figure((4.8 * max(len(r) for r in rows) + 1.2, 3.6 * len(rows)))
        grid = fig.add_gridspec(len(rows), cols)
        axes, titles = [], []
        for row, panels in enumerate(rows):
            span = cols // len(panels)
            for i, panel in enumerate(panels):
                ax = fig.add_subplot(grid[row, i * span : (i + 1) * span])
                if panel == "curve":
                    count = draw_member_metric(ax, curve, "episode_return", x, evolution_steps(run.events, x))
                    titles.append(f"episode return: {count} members (ticks: evolutions)")
                elif panel == "lineage":
                    titles.append(draw_lineage(ax, run, groups, max_labels=40, max_ticks=16))
                else:
                    titles.append(draw_hyperparameter(ax, run, panel, groups))
                axes.append(ax)
        fit_layout(fig, axes, titles)
    return fig


def write_summary_figure(folder: Path | str) -> Path | None:
    """``folder/summary.png`` (:func:`summary_figure`) from the run's own files; None (nothing
    written) when nothing readable is logged."""
    folder = Path(folder)
    run = load_run_record(folder)
    fig = summary_figure(run) if run is not None else None
    return save_png(fig, folder, folder / "summary.png", dpi="figure") if fig is not None else None


def write_run_figures(
    folder: Path | str, data: RunData, out_dir: Path | str, root: Path | str | None = None
) -> list[Path]:
    """``out_dir/hyperparameters.png`` and ``out_dir/lineage.png`` of the recording ``data`` of the
    run in ``folder`` (``pbrl plot``), each where there is something to draw. No symlink below
    ``root`` (default: ``out_dir``) is followed."""
    from pbrl_torchrl.safe_io import makedirs

    out_dir = Path(out_dir)
    makedirs(Path(root) if root is not None else out_dir, out_dir)
    run = load_run_record(folder, data)
    figures = (
        hyperparameter_figure(run, out_dir / "hyperparameters.png"),
        lineage_figure(run, out_dir / "lineage.png"),
    )
    return [f for f in figures if f is not None]
