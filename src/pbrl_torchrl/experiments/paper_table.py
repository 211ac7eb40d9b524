"""The paper's result table from campaign variants: rows tasks, columns algorithms.

Each cell holds, for every PBRL (evolving) variant of that task and algorithm, the probability that
one of its runs delivers a better policy than one run of the no-PBT baseline (default
hyperparameters), of random search (prior draws, evolution off: ``population.init=sample``) and of
successive halving where the campaign has it, at equal compute (Agarwal et al. 2021;
:func:`.statistics.run_improvement_probability`: the unit is the run, each run's policy is the
member its own end-of-run fitness ranks best), with its 95% interval over runs and the seed-paired
count (:func:`.statistics.paired_comparison`: at how many shared seeds the variant's delivered
policy is ahead, with the sign test's p), and beside it the direction the paper reports for that
cell (Shahid et al., CASE 2025, Sect. IV-B; the paper compares members, and has no random-search
comparison). A replay variant (fresh agents on a PBT member's schedule, evolution off) is compared
like a PBRL variant.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pbrl_torchrl.experiments.statistics import paired_comparison, run_improvement_probability

# report.py's VariantData (task, name, algorithm, population, compared, is_baseline, reference_kind,
# ranked_runs, run_scores, seed_scores); not imported: report.py imports this module
VariantData = Any

__all__ = ["PAPER_TASKS", "PAPER_DIRECTIONS", "paper_table"]

#: the paper's tasks as this package names them (its "Anymal Terrain" is quadruped_terrain, on a Go1)
PAPER_TASKS = {
    "humanoid": "Humanoid",
    "quadruped_terrain": "Anymal Terrain (quadruped_terrain)",
    "shadow_hand": "Shadow Hand",
    "franka_nut_pick": "Franka Nut Pick",
}
ALGORITHMS = ("ppo", "sac", "ddpg")
#: what the paper reports, PBRL against its baseline, per (task, algorithm) (Sect. IV-B, Fig. 3)
PAPER_DIRECTIONS = {
    ("humanoid", "ppo"): "PBRL better",
    ("quadruped_terrain", "ppo"): "PBRL better (significant)",
    ("shadow_hand", "ppo"): "PBRL better",
    ("franka_nut_pick", "ppo"): "on par",
    ("humanoid", "sac"): "comparable (PBRL with 4 members below, 8 above)",
    ("quadruped_terrain", "sac"): "PBRL better",
    ("shadow_hand", "sac"): "PBRL better (remarkable)",
    ("franka_nut_pick", "sac"): "PBRL better (remarkable)",
    ("humanoid", "ddpg"): "PBRL better (significant)",
    ("quadruped_terrain", "ddpg"): "PBRL better (significant)",
    ("shadow_hand", "ddpg"): "PBRL better (significant)",
    ("franka_nut_pick", "ddpg"): "PBRL better (significant)",
}


def _p(value: tuple[float, float, float]) -> str:
    if value[1] != value[1]:  # NaN: one run on a side
        return f"{value[0]:.2f} (one run on a side: no interval)"
    return f"{value[0]:.2f} [{value[1]:.2f}, {value[2]:.2f}]"


def _paired(variant: VariantData, reference: VariantData) -> str:
    c = paired_comparison(variant.seed_scores, reference.seed_scores)
    if not c.pairs:
        return ""
    return f", ahead at {c.ahead} of {c.pairs} shared seed(s) (sign test p {c.p_value:.3f})"


def _cell(variants: Sequence[VariantData], reps: int, seed: int) -> str:
    pbrl = [v for v in variants if v.compared and v.ranked_runs]
    refs = [v for v in variants if v.is_baseline and v.ranked_runs]
    if not pbrl:
        return "no PBRL run"
    parts = []
    for v in pbrl:
        bits = [f"{v.name} ({len(v.ranked_runs)} run(s) of \\|P\\|={v.population})"]
        for label in ("baseline", "random search", "successive halving"):
            group = [ref for ref in refs if ref.reference_kind == label]
            for ref in group:
                p = run_improvement_probability(v.run_scores, ref.run_scores, reps=reps, seed=seed)
                bits.append(f"P(run > {label} {ref.name} run) {_p(p)}{_paired(v, ref)}")
            if not group and label != "successive halving":  # halving is an extra column a campaign may lack
                bits.append(f"no {label} run")
        parts.append("; ".join(bits))
    return "<br>".join(parts)


def paper_table(variants: Sequence[VariantData], reps: int = 2000, seed: int = 0) -> list[str]:
    """Markdown lines: the paper's 4 x 3 table filled where ``variants`` have runs, then any other
    task of the campaigns as extra rows (not in the paper)."""
    tasks = list(PAPER_TASKS) + [t for t in dict.fromkeys(v.task for v in variants) if t not in PAPER_TASKS]
    lines = [
        "## The paper's table",
        "",
        "Each cell: for every PBRL variant, the probability that one of its runs delivers a better policy than one "
        "run of the no-PBT baseline, of random search and of successive halving where the campaign has them, at "
        "equal compute (95% stratified bootstrap over runs; > 0.5: PBRL's runs tend to deliver better policies), "
        "with the seed-paired count, then what the paper reports for the cell. Scores and budgets are this "
        "report's, not the paper's.",
        "",
        "| task | " + " | ".join(a.upper() for a in ALGORITHMS) + " |",
        "|---|" + "---|" * len(ALGORITHMS),
    ]
    for task in tasks:
        cells = []
        for algo in ALGORITHMS:
            group = [v for v in variants if v.task == task and v.algorithm == algo]
            paper = PAPER_DIRECTIONS.get((task, algo), "not in the paper")
            ours = _cell(group, reps, seed) if group else "not run"
            cells.append(f"{ours}<br>*paper: {paper}*")
        lines.append(f"| {PAPER_TASKS.get(task, task + ' (not in the paper)')} | " + " | ".join(cells) + " |")
    return lines + [""]
