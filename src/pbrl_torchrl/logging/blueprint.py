"""The Rerun viewer layout of a run: one time-series panel per member metric (all members overlaid,
one stable color each), the population panel, the PBT event log and a tab per rollout view.

Its upkeep lives here too: :class:`BlueprintTracker` tells the writer when what it has logged
needs a new layout, and :func:`blueprint_for_store` rebuilds the layout of a file from its entity
paths (when a file is rewritten)."""

from __future__ import annotations

import colorsys
from collections.abc import Iterable
from typing import Any

import rerun.blueprint as rrb

from pbrl_torchrl.logging.paths import EVENTS_PATH, MEMBER_LEAF, MEMBERS_ROOT, POPULATION_ROOT, ROLLOUT_PREFIX

__all__ = ["make_blueprint", "member_colors", "BlueprintTracker", "blueprint_for_store", "rollout_paths_in"]


def member_colors(n: int) -> list[tuple[int, int, int]]:
    """Distinct, stable colors per member (same member -> same color in every view)."""
    tab10 = [
        (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
        (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
    ]  # fmt: skip
    if n <= len(tab10):
        return tab10[:n]
    return [
        tuple(int(255 * c) for c in colorsys.hsv_to_rgb(i / n, 0.75, 0.9))  # type: ignore[misc]
        for i in range(n)
    ]


def make_blueprint(
    member_metrics: list[str], member_names: list[str], has_population: bool = True, rollouts: list[str] | None = None
) -> rrb.Blueprint:
    """Grid of ``TimeSeriesView`` (one per member metric, all members overlaid; one for
    ``/population``) above a ``TextLogView`` of ``/events``; time panel on ``env_steps``.

    With ``rollouts`` (entity paths written by :func:`~pbrl_torchrl.logging.rollout.log_rollout`),
    a column of 3D views (one tab per rollout, the newest active) with the rollout's per-step
    scalars sits to the right; scrub them on the ``rollout_step`` timeline."""
    views: list[Any] = [
        rrb.TimeSeriesView(
            origin=f"{MEMBERS_ROOT}/{m}",
            # exact members only: a metric "a" must not swallow a nested metric "a/b"
            contents=[f"$origin/{mm}" for mm in member_names],
            name=m,
        )
        for m in member_metrics
    ]
    if has_population:
        views.append(rrb.TimeSeriesView(origin=POPULATION_ROOT, name="population"))
    events = rrb.TextLogView(origin=EVENTS_PATH, name="PBT events")
    root = rrb.Vertical(rrb.Grid(*views, name="metrics"), events, row_shares=[4, 1]) if views else rrb.Vertical(events)
    if rollouts:
        tabs = [
            rrb.Vertical(
                rrb.Spatial3DView(origin=f"/{r.strip('/')}", name=r.strip("/")),
                rrb.TimeSeriesView(
                    origin=f"/{r.strip('/')}",
                    name=f"{r.strip('/')} reward",
                    contents=["$origin/reward", "$origin/reward_terms/**", "$origin/info/**"],
                ),
                row_shares=[3, 1],
                name=r.strip("/"),
            )
            for r in rollouts
        ]
        root = rrb.Horizontal(root, rrb.Tabs(*tabs, active_tab=len(tabs) - 1), column_shares=[3, 2])
    return rrb.Blueprint(root, rrb.TimePanel(timeline="env_steps"), auto_views=False)


class BlueprintTracker:
    """Which layout a file was last sent, so a writer sends a new one only when a member metric,
    the population panel or a rollout view appears (the viewer shows the last one sent)."""

    def __init__(self, member_names: list[str]) -> None:
        self.member_names = member_names
        self._sent: tuple | None = None

    def update(self, member_metrics: Iterable[str], has_population: bool, rollouts: list[str]) -> rrb.Blueprint | None:
        """The layout to send for what is logged now, or None if the last one sent still covers it
        (or no member metric is logged yet: the file's default layout stands)."""
        key = (tuple(member_metrics), bool(has_population), tuple(rollouts))
        if key == self._sent or not key[0]:
            return None
        self._sent = key
        return make_blueprint(list(key[0]), self.member_names, key[1], list(key[2]))


def rollout_paths_in(store: Any) -> list[str]:
    """Entity paths of the rollout views (``/rollout/it<k>``) in a chunk store, in file order."""
    found: dict[str, None] = {}
    for chunk in store.stream():
        e = chunk.entity_path
        if e.startswith(ROLLOUT_PREFIX + "/") and "/robot/" in e:
            found.setdefault(e[: e.index("/robot/")], None)
    return list(found)


def blueprint_for_store(store: Any) -> rrb.Blueprint:
    """The layout of a file rebuilt from its entity paths: its member metrics and members, whether
    it has population scalars, and its rollout views."""
    metrics: dict[str, None] = {}
    members: dict[str, None] = {}
    has_pop = False
    for chunk in store.stream():
        e = chunk.entity_path
        if e.startswith(MEMBERS_ROOT + "/"):
            metric, _, leaf = e[len(MEMBERS_ROOT) + 1 :].rpartition("/")
            if metric and MEMBER_LEAF.match(leaf):
                metrics.setdefault(metric, None)
                members.setdefault(leaf, None)
        has_pop = has_pop or e.startswith(POPULATION_ROOT + "/")
    return make_blueprint(list(metrics), sorted(members), has_pop, rollout_paths_in(store))
