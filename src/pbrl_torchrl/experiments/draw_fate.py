"""Where random search's best draw went in the PBT run of the same seed.

Runs of one seed share their prior draws and initial weights (member i of either run starts from
seed + i with the same hyperparameters), so the random-search run shows what each draw reaches
when it trains alone, and the PBT run's ``lineage.jsonl`` shows what PBT did with it. A PBT run
that overwrote the draw that would have won, and delivers a policy descending from another, ranked
too early: the greediness docs/pbt.md describes. A run that kept it and improved on it found the
same draw and added its schedule.
"""

from __future__ import annotations

from dataclasses import dataclass

from pbrl_torchrl.run_figures import RunRecord, read_run_config

__all__ = ["DrawFate", "draw_fate", "draw_fate_table", "same_draws"]


@dataclass(frozen=True)
class DrawFate:
    seed: int
    best_draw: int  # the random-search run's delivered member: a draw of the prior
    best_draw_alone: float  # its final score there, trained alone
    died_out_at: int | None  # env steps from which no PBT member descends from it (None: it survived)
    descendants: tuple[int, ...]  # the PBT run's members at its end whose weights descend from it
    delivered: int  # the PBT run's delivered member
    delivered_score: float
    delivered_origin: int  # the draw that member's weights descend from
    origin_alone: float  # what that draw reached in the random-search run


def _origins(run: RunRecord, n: int) -> tuple[list[int], dict[int, int]]:
    """Each member's originating draw at the run's end, and the env step from which each draw that
    died out has no descendant left (children and parents of one evolution are disjoint, so the
    order within an evolution does not matter)."""
    origin, died_out = list(range(n)), {}
    for e in sorted(run.lineage, key=lambda e: e["env_steps"]):
        origin[int(e["child"])] = origin[int(e["parent"])]
        for draw in set(range(n)) - set(origin) - set(died_out):
            died_out[draw] = int(e["env_steps"])
    return origin, died_out


def same_draws(a: RunRecord, b: RunRecord) -> bool:
    """Whether two runs start from the same draws: the same seed, algorithm, population size and
    search space (``population.hyperparameters``, the space's overrides), read from their config.yaml."""
    ca, cb = read_run_config(a.folder), read_run_config(b.folder)

    def key(c: dict, r: RunRecord):
        pop = c.get("population") or {}
        return (
            c.get("seed", r.info.get("seed")),
            c.get("algorithm"),
            pop.get("size"),
            pop.get("hyperparameters") or {},
        )

    return key(ca, a) == key(cb, b)


def draw_fate(pbt: RunRecord, random_search: RunRecord) -> DrawFate:
    """The fate of ``random_search``'s delivered draw in ``pbt`` (runs of one seed and population size)."""
    n = len(pbt.member_scores())
    if len(random_search.member_scores()) != n:
        raise ValueError(f"{pbt.name} has {n} members and {random_search.name} {len(random_search.member_scores())}")
    origin, died_out = _origins(pbt, n)
    best, alone = random_search.delivered_member, random_search.member_scores()
    return DrawFate(
        seed=int(pbt.info["seed"]),
        best_draw=best,
        best_draw_alone=float(alone[best]),
        died_out_at=died_out.get(best),
        descendants=tuple(i for i in range(n) if origin[i] == best),
        delivered=pbt.delivered_member,
        delivered_score=pbt.delivered_score,
        delivered_origin=origin[pbt.delivered_member],
        origin_alone=float(alone[origin[pbt.delivered_member]]),
    )


def draw_fate_table(pbt_runs: list[RunRecord], random_runs: list[RunRecord], fmt) -> list[str]:
    """Markdown rows, one per seed both variants ran from the same draws (``fmt(score)`` formats a
    score); empty if none."""
    by_seed = {r.info.get("seed"): r for r in random_runs if r.delivered_member is not None}
    fates = [
        draw_fate(p, by_seed[p.info.get("seed")])
        for p in pbt_runs
        if p.delivered_member is not None
        and p.info.get("seed") in by_seed
        and same_draws(p, by_seed[p.info.get("seed")])
    ]
    if not fates:
        return []
    lines = [
        "| seed | random search's best draw: member, score alone | in the PBT run: its descendants at the end, "
        "or when its line died out | PBT's delivered policy: member, score | "
        "it descends from draw | that draw's score alone |",
        "|---|---|---|---|---|---|",
    ]
    for f in sorted(fates, key=lambda f: f.seed):
        fate = (
            f"members {', '.join(map(str, f.descendants))}"
            if f.descendants
            else f"died out at {f.died_out_at:,} env steps"
        )
        lines.append(
            f"| {f.seed} | {f.best_draw}, {fmt(f.best_draw_alone)} | {fate} | "
            f"{f.delivered}, {fmt(f.delivered_score)} | {f.delivered_origin} | {fmt(f.origin_alone)} |"
        )
    kept = sum(f.delivered_origin == f.best_draw for f in fates)
    return lines + [
        "",
        f"PBT's delivered policy descends from random search's best draw at {kept} of {len(fates)} seeds.",
        "",
    ]
