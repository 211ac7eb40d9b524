"""``pbrl report DIR``: a campaign's results as ``DIR/report.md``, its PNGs and ``DIR/report.rrd``.

From the campaign index (``campaign.json``), each run's ``.rrd`` segments, ``lineage.jsonl`` and
``evaluation.json`` (the final deterministic evaluation every campaign worker writes):

- ``learning_curves.png``: per task, each variant's mean episode return over its agents (all
  members of all its runs) with a 95% bootstrap band over agents, evolutions marked;
- a run-level table per task (the comparison): each run's delivered policy, P(a run of the variant
  > a run of each baseline) bootstrapped over runs, the seed-paired count with its sign test, and
  how often the delivered member is the final evaluation's best;
- a member-level final-performance table per task (mean, IQM, best agent, each with a 95% stratified-bootstrap
  interval, and the probability of improvement over the task's baseline: :mod:`.statistics`),
  and a mutation-scheme table per population size where a task's PBRL variants of that size
  differ in their scheme;
- ``hyperparameters-<run>.png`` and ``lineage-<run>.png`` for every evolving run: each member's
  hyperparameters over time with its exploit events, and who copied whom, when. The same lineage
  is drawn in ``report.rrd`` (one ``Arrows2D`` per run: parent -> child at the event's env step).

The baselines of a task are its variants with evolution off (per algorithm): every variant gets a
probability-of-improvement column per baseline (e.g. default hyperparameters, and the same random
draws as the PBRL population without evolution). A replay variant (``replay_of``: fresh agents on a
PBT member's hyperparameter schedule) trains with evolution off too, but it is a compared variant,
never a baseline: it answers whether PBT's schedule alone beats random search.
"""

from __future__ import annotations

import json
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import numpy as np

from pbrl_torchrl.curves import aligned_member_curves, bootstrap_ci, member_series
from pbrl_torchrl.errors import PbrlError
from pbrl_torchrl.experiments.statistics import (
    PairedComparison,
    aggregate_estimates,
    improvement_probabilities,
    paired_comparison,
    run_improvement_probability,
)
from pbrl_torchrl.logging.readback import evolution_steps, load_runs
from pbrl_torchrl.plotting import PAPER_STYLE, agg_figure, fit_layout, metric_label, series_color

# the run figures (and the run record they read) live in pbrl_torchrl.run_figures, where pbrl plot
# and pbrl train draw them too; named here as well, where they were
from pbrl_torchrl.run_figures import (
    RunRecord,
    _save,
    hyperparameter_figure,
    lineage_figure,
    read_lineage,
    read_run_config,
    subpopulation_of,
)

__all__ = [
    "write_report",
    "load_campaign",
    "load_campaigns",
    "VariantData",
    "RunRecord",
    "hyperparameter_figure",
    "lineage_figure",
    "subpopulation_of",
]


class ReportError(PbrlError, ValueError):
    """The campaign folder cannot be reported (nothing finished, files missing)."""


@dataclass
class VariantData:
    task: str
    name: str
    algorithm: str
    population: int
    evolve: bool
    mutation: str
    fitness: str = "training"  # population.fitness.source of its runs
    runs: list[RunRecord] = field(default_factory=list)
    init: str = "default"  # "sample": its members start from prior draws (random search when it does not evolve)
    replay_of: str | None = None  # a replay: the variant whose best member's schedule it follows
    halving: dict | None = None  # successive halving: its schedule (campaign.json); its runs are the final rungs

    @property
    def compared(self) -> bool:
        """Compared with the baselines (a PBT variant or a replay of one), rather than one of them."""
        return self.evolve or self.replay_of is not None

    @property
    def is_baseline(self) -> bool:
        """Evolution off and no replay: a reference (default hyperparameters, or random search)."""
        return not self.compared

    @property
    def reference_kind(self) -> str | None:
        """A baseline's kind: ``successive halving``, ``random search`` (prior draws, evolution off)
        or ``baseline`` (the defaults); None for a compared variant. A halving run's final rung
        starts from the rung before it (``init: from_run``), so ``init`` alone would call it a baseline."""
        if not self.is_baseline:
            return None
        if self.halving:
            return "successive halving"
        return "random search" if self.init == "sample" else "baseline"

    @property
    def scores(self) -> np.ndarray:
        """One score per agent (every member of every run; members of one run are not independent)."""
        return np.asarray([x for r in self.runs for x in r.member_scores()], dtype=np.float64)

    @property
    def ranked_runs(self) -> list[RunRecord]:
        """The runs that name a delivered member (the unit of the run-level statistics)."""
        return [r for r in self.runs if r.delivered_member is not None]

    @property
    def run_scores(self) -> np.ndarray:
        """One score per run: its delivered policy's final deterministic score."""
        return np.asarray([r.delivered_score for r in self.ranked_runs], dtype=np.float64)

    @property
    def seed_scores(self) -> dict[int, float]:
        """``{seed: delivered score}`` over the ranked runs (the blocks of the seed-paired comparison)."""
        return {int(r.info["seed"]): r.delivered_score for r in self.ranked_runs if r.info.get("seed") is not None}

    @property
    def delivered_best_count(self) -> int:
        """In how many runs the delivered member is also the final evaluation's best (or tied with
        it): a check on the selection signal, not a choice a user could make."""
        return sum(r.delivered_score >= max(r.member_scores()) for r in self.ranked_runs)

    @property
    def run_means(self) -> np.ndarray:
        """One score per run: the mean over its final population (the second column of the run-level table)."""
        return np.asarray([np.mean(r.member_scores()) for r in self.ranked_runs], dtype=np.float64)

    @property
    def score_name(self) -> str:
        return "success rate" if self.runs and self.runs[0].evaluation.get("success_rate") is not None else "return"

    def label(self) -> str:
        algo = self.algorithm.upper()
        agents = self.population * len(self.runs)
        if self.halving:
            sizes = "/".join(map(str, self.halving["sizes"]))
            return f"{self.name} ({algo}, successive halving of {sizes} to |P|={self.population} compute x {len(self.runs)})"
        kind = "" if self.evolve else f", replay of {self.replay_of}" if self.replay_of else ", no PBT"
        return f"{self.name} ({algo}, |P|={self.population} x {len(self.runs)}{kind}, {agents} agents)"


def _fitness_source(config: dict | None, info: dict) -> str:
    """What ranked the run's members: its config.yaml says (an index written before the field
    existed does not), else the index, else the default."""
    if config is not None:
        return str(((config.get("population") or {}).get("fitness") or {}).get("source", "training"))
    return info.get("fitness", "training")


def _init(config: dict, evolve: bool) -> str:
    """``sample`` when the run's members start from prior draws (population.init), else ``default``."""
    init = str((config.get("population") or {}).get("init", "auto"))
    return "sample" if init == "sample" or (init == "auto" and evolve) else "default"


def _replay_source(config: dict, info: dict, variant_of: dict[str, str]) -> str | None:
    """The variant a replay run follows: the index's ``after`` (the source run), else its
    config.yaml's ``replay.run``; mapped to the source run's variant where the index lists it."""
    if info.get("rung") is not None:  # a halving rung's ``after`` is the rung before it, not a replay's source
        return None
    source = info.get("after") or (config.get("replay") or {}).get("run") or None
    if not source:
        return None
    source = Path(str(source)).name  # replay.run may be a path
    return variant_of.get(source, source)


def load_campaign(out: Path) -> tuple[dict, list[VariantData], list[str]]:
    """The index, the variants with their finished runs (task order kept), and notes on runs left out."""
    from pbrl_torchrl.experiments.campaign import halving_run_of, read_index
    from pbrl_torchrl.logging import segment_paths

    index = read_index(out)
    variants: dict[tuple[str, str], VariantData] = {}
    notes = []
    from pbrl_torchrl.safe_io import plain_name

    for info in index["runs"]:  # names become file names (runs/<name>, lineage-<name>.png): no '/' or '..'
        plain_name(info.get("name") if isinstance(info, dict) else info, f"{out / 'campaign.json'}: run name")
    variant_of = {info["name"]: info["variant"] for info in index["runs"]}
    halving = index.get("successive_halving") or {}
    for info in index["runs"]:
        if info.get("rung") is not None and not info.get("final_rung"):
            continue  # an earlier rung of a successive-halving run: its final rung is the run it delivers
        folder = out / "runs" / info["name"]
        config = read_run_config(folder) if (folder / "config.yaml").is_file() else None  # read once per run
        key = (info["task"], info["variant"])
        schedule = halving.get(halving_run_of(info["name"])) if info.get("rung") is not None else None
        v = variants.setdefault(
            key,
            VariantData(
                info["task"],
                info["variant"],
                info["algorithm"],
                schedule["population"] if schedule else info["population"],
                info["evolve"],
                info["mutation"],
                _fitness_source(config, info),
                halving=schedule,
            ),
        )
        if not (folder / "evaluation.json").is_file():
            notes.append(f"{info['name']}: not finished (status {info.get('status')}), left out")
            continue
        summary = json.loads((folder / "summary.json").read_text())
        if summary.get("best_member") is None:
            notes.append(f"{info['name']}: its summary names no delivered member, left out of the run-level tables")
        v.init = _init(config or {}, info["evolve"])
        v.replay_of = _replay_source(config or {}, info, variant_of)
        runs, skipped = load_runs(segment_paths(folder / "run.rrd"))
        notes += [f"{info['name']}: unreadable segment {p} ({why})" for p, why in skipped]
        lineage = read_lineage(folder)
        v.runs.append(
            RunRecord(
                info["name"],
                folder,
                info,
                json.loads((folder / "evaluation.json").read_text()),
                summary,
                lineage,
                runs[0].members if runs else None,
                runs[0].events if runs else None,
            )
        )
    done = [v for v in variants.values() if v.runs]
    if not done:
        raise ReportError(
            f"no finished run in {out}: run `pbrl campaign` to the end first (finished runs hold evaluation.json)"
        )
    return index, done, notes


def load_campaigns(outs: list[Path]) -> tuple[list[dict], list[VariantData], list[str]]:
    """Several campaign folders as one (e.g. a campaign and its follow-ups): a variant name that two
    folders share is suffixed with its folder's name (``pbrl_p8@followup``), never pooled, since
    the two may differ in budget or settings."""
    indexes, variants, notes = [], [], []
    for out in outs:
        index, found, left = load_campaign(out)
        indexes.append(index)
        notes += [f"{out.name}: {n}" for n in left] if len(outs) > 1 else left
        taken = {(v.task, v.name) for v in variants}
        for v in found:
            if (v.task, v.name) in taken:
                v.name = f"{v.name}@{out.name}"
            variants.append(v)
    return indexes, variants, notes


def _baselines(group: list[VariantData]) -> dict[str, list[VariantData]]:
    """Per algorithm, its variants without PBT and not replaying PBT (what the others are compared against)."""
    out: dict[str, list[VariantData]] = {}
    for v in group:
        if v.is_baseline:
            out.setdefault(v.algorithm, []).append(v)
    return out


# -- figures ----------------------------------------------------------------------------------
def _variant_curve(v: VariantData, metric: str = "episode_return"):
    series = [
        s
        for r in v.runs
        if r.members is not None
        for s in member_series(r.members[r.members["metric"] == metric], "env_steps")
    ]
    return aligned_member_curves(series)


def learning_curves(variants: list[VariantData], path: Path, seed: int = 0) -> Path:
    tasks = list(dict.fromkeys(v.task for v in variants))
    with matplotlib.rc_context(PAPER_STYLE):
        fig = agg_figure((6.4 * len(tasks), 4.4))
        titles = []
        for t, task in enumerate(tasks):
            ax = fig.add_subplot(1, len(tasks), t + 1)
            for c, v in enumerate(x for x in variants if x.task == task):
                grid, values = _variant_curve(v)
                if not len(grid):
                    continue
                color = series_color(c)
                with np.errstate(all="ignore"):
                    mean = np.nanmean(values, axis=0)
                lo, hi = bootstrap_ci(values, axis=0, seed=seed)
                ax.plot(grid, mean, color=color, label=v.label(), marker="o" if len(grid) == 1 else None)
                ax.fill_between(grid, lo, hi, color=color, alpha=0.2, linewidth=0)
                marks = np.unique(
                    np.concatenate([evolution_steps(r.events) for r in v.runs if r.events is not None] or [np.zeros(0)])
                )
                if len(marks):
                    ax.plot(
                        marks,
                        np.interp(marks, grid, np.nan_to_num(mean)),
                        "|",
                        color=color,
                        markersize=10,
                        markeredgewidth=1.5,
                    )
            titles.append(f"{task}: mean episode return, 95% CI over agents")
            ax.set_xlabel("environment steps per member")
            ax.set_ylabel(metric_label("episode_return"))  # training episodes: the tables score deterministic ones
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8, loc="best")
            else:  # no run of this task logged an episode return (no run.rrd, or no episode ended)
                ax.text(0.5, 0.5, "no episode returns logged", ha="center", va="center", transform=ax.transAxes)
        fit_layout(fig, fig.axes, titles)
    return _save(fig, path)


def _log_rrd(variants: list[VariantData], path: Path) -> Path:
    """Curves per task and variant (timeline ``env_steps``) and each run's lineage as arrows."""
    import rerun as rr

    from pbrl_torchrl.safe_io import inside

    inside(path.parent, path)  # not a symlink: Rerun would write through it
    path.unlink(missing_ok=True)
    rec = rr.RecordingStream("pbrl_report", recording_id=f"report-{path.parent.name}")
    rec.save(str(path))
    for v in variants:
        grid, values = _variant_curve(v)
        with np.errstate(all="ignore"):
            mean = np.nanmean(values, axis=0) if len(grid) else np.zeros(0)
        ok = np.isfinite(mean)
        if ok.any():
            rec.send_columns(
                f"curves/{v.task}/{v.name}",
                indexes=[rr.TimeColumn("env_steps", sequence=grid[ok].astype(np.int64))],
                columns=rr.Scalars.columns(scalars=mean[ok]),
            )
        for r in v.runs:
            if r.lineage:
                origins = [[e["env_steps"], e["parent"]] for e in r.lineage]
                vectors = [[0.0, e["child"] - e["parent"]] for e in r.lineage]
                rec.log(
                    f"lineage/{r.name}",
                    rr.Arrows2D(
                        origins=origins, vectors=vectors, labels=[f"{e['parent']}->{e['child']}" for e in r.lineage]
                    ),
                    static=True,
                )
    rec.flush()
    rec.disconnect()
    return path


# -- the report -------------------------------------------------------------------------------
def _fmt(x: float, score_name: str) -> str:
    if not math.isfinite(x):
        return "nan"
    return f"{100 * x:.1f}%" if score_name == "success rate" else f"{x:.1f}"


def _interval(est: tuple[float, float, float], score_name: str) -> str:
    return f"{_fmt(est[0], score_name)} [{_fmt(est[1], score_name)}, {_fmt(est[2], score_name)}]"


def scheme_comparisons(group: list[VariantData]) -> dict[tuple[int, str], dict[str, list[VariantData]]]:
    """The PBRL variants of one task, by (population size, fitness source), then by mutation scheme:
    only where two or more schemes meet. Schemes are compared at one size and one fitness source at
    a time: pooling |P| = 4 with 8 (or two fitness sources) under one scheme would mix their effect
    into the scheme's."""
    out: dict[tuple[int, str], dict[str, list[VariantData]]] = {}
    for key in sorted({(v.population, v.fitness) for v in group if v.evolve}):
        alike = [v for v in group if v.evolve and (v.population, v.fitness) == key]
        schemes = {m: [v for v in alike if v.mutation == m] for m in sorted({v.mutation for v in alike})}
        if len(schemes) >= 2:
            out[key] = schemes
    return out


def _p_cell(p: tuple[float, float, float]) -> str:
    if not math.isfinite(p[1]):
        return f"{p[0]:.2f} (one run on a side: no interval)"
    return f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]"


def _paired_cell(c: PairedComparison, score_name: str) -> str:
    if not c.pairs:
        return "no seed in common"
    ties = f", {c.ties} tied" if c.ties else ""
    sign = "+" if c.mean_difference >= 0 else "-"
    diff = _fmt(abs(c.mean_difference), score_name)
    return f"{c.ahead} of {c.pairs}{ties} (p {c.p_value:.3f}, {sign}{diff})"


def _draw_fates(group: list[VariantData], score_name: str) -> list[str]:
    """Per PBT variant and random search (a baseline of prior draws) of one algorithm and size:
    where random search's best draw went in the PBT run of the same seed (:mod:`.draw_fate`)."""
    from pbrl_torchrl.experiments.draw_fate import draw_fate_table

    lines = []
    for rs in (b for b in group if b.reference_kind == "random search"):
        for v in group:
            if not v.evolve or v.init != "sample" or v.algorithm != rs.algorithm or v.population != rs.population:
                continue
            rows = draw_fate_table(v.ranked_runs, rs.ranked_runs, lambda x: _fmt(x, score_name))
            if rows:
                lines += [f"Random search's best draw in the {v.name} run of the same seed ({rs.name}):", "", *rows]
    return lines


def run_table(group: list[VariantData], bases: list[VariantData], score_name: str, reps: int, seed: int) -> list[str]:
    """The run-level table of one task: per variant, its runs' delivered policies (mean and 95%
    bootstrap interval over runs), the population mean per run, and P(a run of the variant > a
    run of each baseline)."""
    head = " | ".join(f"P(run > {b.name} run) [95% CI]" for b in bases)
    paired_head = " | ".join(f"seed-paired vs {b.name}: ahead (sign test p, mean difference)" for b in bases)
    lines = [
        f"| variant | algorithm | runs | \\|P\\| | mutation | fitness | delivered policy: mean over runs [95% CI] | "
        f"population mean per run: mean [95% CI] | {head} | {paired_head} | "
        "delivered = the final evaluation's best member | ranked by |",
        "|---|---|---|---|---|---|---|---|" + "---|" * (2 * len(bases)) + "---|---|",
    ]
    for v in group:
        if not v.ranked_runs:
            continue
        est = aggregate_estimates({"delivered": v.run_scores, "population": v.run_means}, reps=reps, seed=seed)
        cells, paired = [], []
        for b in bases:
            if v is b or b.algorithm != v.algorithm or not b.ranked_runs:
                cells.append("-")
                paired.append("-")
            else:
                cells.append(_p_cell(run_improvement_probability(v.run_scores, b.run_scores, reps=reps, seed=seed)))
                paired.append(_paired_cell(paired_comparison(v.seed_scores, b.seed_scores), score_name))
        scheme = v.mutation if v.evolve else f"replay of {v.replay_of}" if v.replay_of else "-"
        if v.halving:
            scheme = f"successive halving of {'/'.join(map(str, v.halving['sizes']))}"
        single = len(v.ranked_runs) == 1
        delivered = (
            _fmt(est["delivered"]["mean"][0], score_name) if single else _interval(est["delivered"]["mean"], score_name)
        )
        population = (
            _fmt(est["population"]["mean"][0], score_name)
            if single
            else _interval(est["population"]["mean"], score_name)
        )
        ranked = ", ".join(sorted({r.ranked_by for r in v.ranked_runs}))
        lines.append(
            f"| {v.name} | {v.algorithm.upper()} | {len(v.ranked_runs)} | {v.population} | {scheme} | "
            f"{v.fitness if v.evolve else '-'} | {delivered} | {population} | {' | '.join(cells)} | "
            f"{' | '.join(paired)} | {v.delivered_best_count} of {len(v.ranked_runs)} runs | {ranked} |"
        )
    return lines + [""]


def write_report(campaigns: Path | list[Path], reps: int = 2000, seed: int = 0, dest: Path | None = None) -> Path:
    """Writes ``dest/report.md`` (plus PNGs and ``report.rrd``) over one or several campaign folders;
    returns its path. ``dest``: the campaign folder for one campaign; required for several."""
    outs = [Path(c) for c in campaigns] if isinstance(campaigns, (list, tuple)) else [Path(campaigns)]
    if dest is None and len(outs) > 1:
        raise ReportError("a report over several campaign folders needs --out (where report.md and its PNGs go)")
    out = Path(dest) if dest is not None else outs[0]
    out.mkdir(parents=True, exist_ok=True)
    indexes, variants, notes = load_campaigns(outs)
    protocols = ", ".join(f"`{i['protocol']}`" for i in indexes)
    lines = [
        f"# Campaign report: {' + '.join(o.name for o in outs)}",
        "",
        f"Protocol{'s' if len(indexes) > 1 else ''} {protocols}; written {time.strftime('%Y-%m-%d %H:%M')} on {platform.machine()} "
        f"({platform.processor() or 'cpu'}), Python {platform.python_version()}.",
        "",
    ]
    runs = [r for v in variants for r in v.runs]
    budget = sorted({r.summary["env_steps_per_member"] for r in runs})
    wall = sum(r.summary.get("wall_time_s", 0.0) for r in runs)
    ev = runs[0].evaluation
    lines += [
        f"- {len(runs)} finished runs, {budget} env steps per member, {wall / 60:.1f} min of training in all.",
        f"- Scores: every member's final deterministic evaluation, {ev['episodes_per_member']} episodes each "
        f"(evaluation seed {ev['seed']}, the same for every run): success rate where the task has one, else mean return.",
        "- The unit of comparison is the run: each run delivers one policy, the member its own fitness ranks best at "
        "its end (never the final evaluation), scored on the final evaluation's fresh episodes. P(run > B) is the "
        "probability that a run of the variant delivers a better policy than a run of the no-PBT variant B at equal "
        f"compute (Mann-Whitney over runs, ties one half), with a 95% stratified bootstrap over runs (rliable, {reps} "
        f"resamples, seed {seed}); one run on either side supports no interval. The population mean per run is "
        "the second column.",
        "- Seed-paired: runs of two variants of one population size at one seed share their prior draws and "
        "initial weights, so the seed is a block (a successive-halving run draws its own, larger sample: it "
        "shares the seed, the first hyperparameter's first draws and the first members' initial weights). For "
        "each baseline, in how many seeds the variant's delivered policy is ahead, the one-sided sign test's p "
        "(ties left out) and the mean difference. The last column checks the selection signal: in how many runs "
        "the delivered member is also the final evaluation's best.",
        "- The member-level tables pool the members of each variant's runs. Members of one PBT run are not "
        "independent (they copy each other's weights), so those intervals leave out the run-to-run spread; they are "
        "labelled as such and are not the comparison.",
    ]
    replays = [v for v in variants if v.replay_of]
    if replays:
        lines.append(
            f"- {', '.join(v.name for v in replays)}: fresh agents on the best member's hyperparameter schedule of "
            f"{', '.join(dict.fromkeys(v.replay_of for v in replays))} (evolution off), compared with the baselines "
            "like a PBT variant, never taken as one."
        )
    lines += ["", "![learning curves](learning_curves.png)", ""]
    learning_curves(variants, out / "learning_curves.png", seed=seed)
    from pbrl_torchrl.experiments.paper_table import paper_table

    lines += paper_table(variants, reps=reps, seed=seed)
    for task in dict.fromkeys(v.task for v in variants):
        group = [v for v in variants if v.task == task]
        score_name = group[0].score_name
        estimates = aggregate_estimates({v.name: v.scores for v in group}, reps=reps, seed=seed)
        bases = [b for bs in _baselines(group).values() for b in bs]
        probs: dict[str, dict[str, tuple[float, float, float]]] = {b.name: {} for b in bases}
        for b in bases:
            same = {v.name: v.scores for v in group if v.algorithm == b.algorithm and v.scores.size == b.scores.size}
            probs[b.name] = improvement_probabilities(same, b.name, reps=reps, seed=seed)
        lines += [f"## {task} (score: final {score_name})", ""]
        lines += run_table(group, bases, score_name, reps, seed)
        lines += _draw_fates(group, score_name)
        head = " | ".join(f"P(> {b.name}) [95% CI]" for b in bases)
        lines += [
            "Members of one run, not independent (each variant's members pooled over its runs):",
            "",
            f"| variant | algorithm | \\|P\\| x runs | mutation | fitness | mean [95% CI] | IQM [95% CI] | best agent [95% CI] | {head} | evolutions per run |",
            "|---|---|---|---|---|---|---|---|" + "---|" * len(bases) + "---|",
        ]
        for v in group:
            e = estimates[v.name]
            cells = []
            for b in bases:
                p = probs[b.name].get(v.name)
                cells.append("-" if v is b else f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]" if p is not None else "n/a")
            evos = sorted({r.summary.get("evolutions", 0) for r in v.runs})
            scheme = v.mutation if v.evolve else f"replay of {v.replay_of}" if v.replay_of else "-"
            lines.append(
                f"| {v.name} | {v.algorithm.upper()} | {v.population} x {len(v.runs)} | {scheme} | "
                f"{v.fitness if v.evolve else '-'} | "
                f"{_interval(e['mean'], score_name)} | {_interval(e['iqm'], score_name)} | {_interval(e['best'], score_name)} | "
                f"{' | '.join(cells)} | {', '.join(map(str, evos))} |"
            )
        for (size, source), schemes in scheme_comparisons(group).items():
            where = f"|P| = {size}" + (f", fitness from {source} episodes" if source != "training" else "")
            lines += [
                "",
                f"Mutation schemes on {task} at {where} (the variants of a scheme pooled):",
                "",
                "| mutation | variants | agents | mean [95% CI] | IQM [95% CI] | best agent [95% CI] |",
                "|---|---|---|---|---|---|",
            ]
            for scheme, members in schemes.items():
                pooled = np.concatenate([v.scores for v in members])
                est = aggregate_estimates({scheme: pooled}, reps=reps, seed=seed)[scheme]
                lines.append(
                    f"| {scheme} | {', '.join(v.name for v in members)} | {pooled.size} | {_interval(est['mean'], score_name)} | "
                    f"{_interval(est['iqm'], score_name)} | {_interval(est['best'], score_name)} |"
                )
        lines += [""]
        for v in group:
            for r in v.runs:
                figs = [
                    f
                    for f in (
                        hyperparameter_figure(r, out / f"hyperparameters-{r.name}.png") if v.compared else None,
                        lineage_figure(r, out / f"lineage-{r.name}.png"),
                    )
                    if f is not None
                ]
                if figs:
                    lines += [f"{r.name}: " + " ".join(f"![{f.stem}]({f.name})" for f in figs), ""]
    _log_rrd(variants, out / "report.rrd")
    lines += ["The curves and every run's lineage are also in `report.rrd` (`rerun report.rrd`)."]
    if notes:
        lines += ["", "Left out:", ""] + [f"- {n}" for n in notes]
    from pbrl_torchrl.safe_io import write_text_under

    path = out / "report.md"
    write_text_under(out, path, "\n".join(lines) + "\n")
    return path
