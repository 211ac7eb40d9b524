"""Per-member fitness: "how good is this member now", as the mean return of recent episodes.

Three windows (``population.fitness.window``):

- ``episodes`` (default, K = ``size``): the rolling mean of the member's last K finished episodes,
  rl_games' ``games_to_track`` (K = 100) that DexPBT and the paper's IsaacGymEnvs fork build on;
- ``env_steps`` (W = ``size``): the mean of the episodes the member finished in its last W env steps;
- ``evolution``: the mean of every episode since the last evolution (the paper's released code).
  Before the first evolution this is every episode since step 0, dominated by the short early
  episodes: the member that learnt fastest late can rank last.

Two sources (``population.fitness.source``):

- ``evaluation`` (the recipes' default): at each evolution the recipe plays E deterministic
  episodes per member (:meth:`close_window` gets their mean returns) and those rank. Between
  evolutions a member's fitness is its last evaluation; before the first, its training window.
- ``training`` (the paper's choice, and this class's default: a :class:`PopulationTrainer` given no
  evaluator has nothing else): the window over the member's *training* episodes, which are played
  with its exploration noise, so ranking on them selects for less noise (docs/results.md found
  this in three campaigns).

A member with no episode in its window keeps its previous fitness (the paper's code scored it 0,
which ranks a slow-episode task's best member arbitrarily). Before any episode it is NaN, which
ranks last. A failed member is -inf until an evolution replaces it.

A replaced member (a child) starts, by ``child_window`` (``population.fitness.child_window``):

- ``inherit`` (default): with its parent's window, so it starts ranked where its weights came from
  and its own episodes replace the parent's one by one;
- ``empty``: with an empty window and its parent's fitness as the fallback value, so its fitness
  is its parent's until its first own episode, then the mean of its own episodes only.

The ready window (``population.ready_after_episodes`` / ``ready_after_env_steps``, DexPBT's and Ray Tune's protection of fresh
members): a child is *not ready* until it has finished ``ready_episodes`` episodes and trained
``ready_env_steps`` env steps under its new hyperparameters; :meth:`FitnessTracker.ready` says who
is, and the exploit plan neither replaces nor copies a member that is not (population/selection.py).
"""

from __future__ import annotations

from typing import Literal

import torch

FitnessWindow = Literal["episodes", "env_steps", "evolution"]
WINDOWS: tuple[str, ...] = ("episodes", "env_steps", "evolution")
FitnessSource = Literal["training", "evaluation"]
SOURCES: tuple[str, ...] = ("training", "evaluation")
ChildWindow = Literal["inherit", "empty"]
CHILD_WINDOWS: tuple[str, ...] = ("inherit", "empty")


class FitnessTracker:
    """Finished-episode returns per member, reduced to one fitness value per member.

    Args:
        num_members: population size.
        window: ``episodes``, ``env_steps`` or ``evolution`` (see the module docstring).
        size: K episodes or W per-member env steps (ignored for ``evolution``).
        source: ``training`` or ``evaluation`` (see the module docstring).
        child_window: ``inherit`` or ``empty``: what a replaced member's window starts with.
        ready_episodes, ready_env_steps: the ready window of a replaced member (0, 0: always ready).
    """

    def __init__(
        self,
        num_members: int,
        window: FitnessWindow = "episodes",
        size: int = 100,
        source: FitnessSource = "training",
        *,
        child_window: ChildWindow = "inherit",
        ready_episodes: int = 0,
        ready_env_steps: int = 0,
    ) -> None:
        if child_window not in CHILD_WINDOWS:
            raise ValueError(f"child_window must be one of {', '.join(map(repr, CHILD_WINDOWS))}; got {child_window!r}")
        for name, value in (("ready_episodes", ready_episodes), ("ready_env_steps", ready_env_steps)):
            if not (isinstance(value, int) and value >= 0):
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        if source not in SOURCES:
            raise ValueError(f"fitness source must be one of {', '.join(map(repr, SOURCES))}; got {source!r}")
        if window not in WINDOWS:
            raise ValueError(f"fitness window must be one of {', '.join(map(repr, WINDOWS))}; got {window!r}")
        if window != "evolution" and not (isinstance(size, int) and size > 0):
            raise ValueError(f"fitness window size must be a positive integer, got {size!r}")
        self.num_members = num_members
        self.window = window
        self.size = int(size)
        self.source = source
        # the last deterministic evaluation's mean return per member (NaN: not evaluated yet)
        self.evaluated = torch.full((num_members,), float("nan"), dtype=torch.float64)
        self.last_fitness = torch.full((num_members,), float("nan"), dtype=torch.float64)
        self.failed = torch.zeros(num_members, dtype=torch.bool)
        self.env_steps = 0  # per member, as told by observe()
        self.child_window = child_window
        self.ready_episodes, self.ready_env_steps = int(ready_episodes), int(ready_env_steps)
        # the ready window: who was replaced and has not served it yet, since when, episodes since
        self.fresh = torch.zeros(num_members, dtype=torch.bool)
        self.replaced_at = torch.zeros(num_members, dtype=torch.long)
        self.episodes_since = torch.zeros(num_members, dtype=torch.long)
        if window == "episodes":
            # NaN = empty slot; the newest episode is the last column
            self.recent = torch.full((num_members, self.size), float("nan"), dtype=torch.float64)
        else:
            # one row per observed batch: (per-member env step count, return sums, episode counts)
            self.batch_steps = torch.zeros(0, dtype=torch.long)
            self.batch_sums = torch.zeros(0, num_members, dtype=torch.float64)
            self.batch_counts = torch.zeros(0, num_members, dtype=torch.long)

    def observe(self, member: torch.Tensor, returns: torch.Tensor, env_steps: int | None = None) -> None:
        """Adds finished episodes in chronological order: ``member[j]`` finished one with return
        ``returns[j]``. ``env_steps`` is the per-member step count after the batch (``env_steps``
        windows need it; by default it advances by nothing)."""
        member = member.reshape(-1).long().cpu()
        returns = returns.reshape(-1).double().cpu()
        if env_steps is not None:
            self.env_steps = int(env_steps)
        self.episodes_since.index_add_(0, member, torch.ones_like(member))
        if self.window == "episodes":
            for m in member.unique().tolist():
                mine = returns[member == m]
                self.recent[m] = torch.cat([self.recent[m], mine])[-self.size :]
            self._remember()
            return
        sums = torch.zeros(1, self.num_members, dtype=torch.float64).index_add_(1, member, returns.view(1, -1))
        counts = torch.zeros(1, self.num_members, dtype=torch.long).index_add_(
            1, member, torch.ones_like(member).view(1, -1)
        )
        if self.window == "evolution" and len(self.batch_steps):  # one running sum is enough
            self.batch_sums += sums
            self.batch_counts += counts
            self._remember()
            return
        self.batch_steps = torch.cat([self.batch_steps, torch.tensor([self.env_steps])])
        self.batch_sums = torch.cat([self.batch_sums, sums])
        self.batch_counts = torch.cat([self.batch_counts, counts])
        if self.window == "env_steps":  # forget batches that left the window
            keep = self.batch_steps > self.env_steps - self.size
            self.batch_steps, self.batch_sums, self.batch_counts = (
                self.batch_steps[keep],
                self.batch_sums[keep],
                self.batch_counts[keep],
            )
        self._remember()

    def _remember(self) -> None:
        """The window mean of members that have episodes in it becomes their fallback value."""
        mean, has = self._window_mean()
        self.last_fitness = torch.where(has, mean, self.last_fitness)

    def _window_mean(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self.window == "episodes":
            filled = ~self.recent.isnan()
            total = torch.nan_to_num(self.recent, nan=0.0).sum(1)
            count = filled.sum(1)
        else:
            rows = self.batch_steps > self.env_steps - self.size if self.window == "env_steps" else slice(None)
            total, count = self.batch_sums[rows].sum(0), self.batch_counts[rows].sum(0)
        return total / count.clamp_min(1), count > 0

    def fitness(self) -> torch.Tensor:
        """Current fitness per member: the last evaluation where the source is ``evaluation`` and
        the member has one, else the window mean, else the previous value; -inf if failed."""
        mean, has = self._window_mean()
        fit = torch.where(has, mean, self.last_fitness)
        if self.source == "evaluation":
            fit = torch.where(self.evaluated.isnan(), fit, self.evaluated)
        return torch.where(self.failed, torch.tensor(float("-inf"), dtype=torch.float64), fit)

    def close_window(self, evaluated: torch.Tensor | None = None) -> torch.Tensor:
        """At an evolution: returns the fitness that ranks, and remembers it as the fallback value.
        ``evaluated``: this evolution's deterministic mean return per member (source
        ``evaluation``; a NaN entry falls back to the window). Only the ``evolution`` window starts
        empty again; the rolling windows roll on."""
        if (evaluated is not None) != (self.source == "evaluation"):
            raise ValueError(
                f"fitness source {self.source!r}: close_window needs evaluated returns exactly "
                "when the source is 'evaluation'"
            )
        if evaluated is not None:
            evaluated = evaluated.detach().reshape(-1).double().cpu()
            if evaluated.numel() != self.num_members:
                raise ValueError(
                    f"evaluated returns have {evaluated.numel()} entries, the population has {self.num_members} members"
                )
            self.evaluated.copy_(evaluated)
        fit = self.fitness()
        self.last_fitness = fit.clone()
        if self.window == "evolution":
            self.batch_steps = self.batch_steps[:0]
            self.batch_sums = self.batch_sums[:0]
            self.batch_counts = self.batch_counts[:0]
        return fit

    def inherit(self, children: torch.Tensor, parents: torch.Tensor) -> None:
        """A replaced member starts from its parent's fitness and window (then :meth:`restart`)."""
        self.last_fitness[children] = self.last_fitness[parents]
        self.evaluated[children] = self.evaluated[parents]
        if self.window == "episodes":
            self.recent[children] = self.recent[parents]
        elif self.window == "env_steps":
            self.batch_sums[:, children] = self.batch_sums[:, parents]
            self.batch_counts[:, children] = self.batch_counts[:, parents]
        self.restart(children)

    def restart(self, children: torch.Tensor) -> None:
        """After the parents' window state was copied into ``children`` (this process's rows): they
        are healthy again, start their ready window now, and with ``child_window: empty`` drop the
        copied episodes (the parent's fitness stays their fallback value until their own first)."""
        children = children.long().cpu()
        self.failed[children] = False
        self.fresh[children] = self.ready_episodes > 0 or self.ready_env_steps > 0
        self.replaced_at[children] = self.env_steps
        self.episodes_since[children] = 0
        if self.child_window == "empty":
            if self.window == "episodes":
                self.recent[children] = float("nan")
            else:
                self.batch_sums[:, children] = 0.0
                self.batch_counts[:, children] = 0

    def ready(self) -> torch.Tensor:
        """``[n]`` bool: members that may be replaced or copied (every member unless it is a child
        still inside its ready window)."""
        served = (self.episodes_since >= self.ready_episodes) & (
            self.env_steps - self.replaced_at >= self.ready_env_steps
        )
        self.fresh &= ~served
        return ~self.fresh

    @property
    def has_ready_window(self) -> bool:
        return self.ready_episodes > 0 or self.ready_env_steps > 0

    def member_state(self) -> dict[str, torch.Tensor]:
        """Member-major views of the per-member window state (``[n, ...]``, sharing memory), for an
        exploit that copies members row by row (across processes: population/distributed.py)."""
        state = {"last_fitness": self.last_fitness, "evaluated": self.evaluated}
        if self.window == "episodes":
            state["recent"] = self.recent
        else:  # one row per observed batch: every process observed the same batches
            state["batch_sums"] = self.batch_sums.t()
            state["batch_counts"] = self.batch_counts.t()
        return state

    #: member axis of each tensor of :meth:`state_dict` (None: population-level); re-slicing a
    #: population over a different number of processes uses it
    STATE_MEMBER_AXES = {
        "last_fitness": 0,
        "evaluated": 0,
        "failed": 0,
        "recent": 0,
        "batch_sums": 1,
        "batch_counts": 1,
        "batch_steps": None,
        "fresh": 0,
        "replaced_at": 0,
        "episodes_since": 0,
    }

    _STATE = {
        "episodes": ("recent",),
        "env_steps": ("batch_steps", "batch_sums", "batch_counts"),
        "evolution": ("batch_steps", "batch_sums", "batch_counts"),
    }

    def state_dict(self) -> dict:
        state = {
            k: getattr(self, k).clone() for k in ("last_fitness", "evaluated", "failed", *self._STATE[self.window])
        }
        if self.has_ready_window:  # absent otherwise: a run without one writes the checkpoints it always wrote
            state.update({k: getattr(self, k).clone() for k in ("fresh", "replaced_at", "episodes_since")})
        return {**state, "window": self.window, "size": self.size, "source": self.source, "env_steps": self.env_steps}

    def load_state_dict(self, state: dict) -> None:
        self.last_fitness.copy_(state["last_fitness"])
        self.failed.copy_(state["failed"])
        if state.get("source", "training") != self.source:
            raise ValueError(
                f"checkpoint's fitness source is {state.get('source', 'training')!r}, this run's is "
                f"{self.source!r}: resume with the run's own config"
            )
        if "evaluated" in state:  # absent from checkpoints written before the evaluation source
            self.evaluated.copy_(state["evaluated"])
        if "window" not in state:  # a checkpoint of 0.1.0: one "since the last evolution" sum
            if self.window == "evolution":
                self.batch_steps = torch.zeros(1, dtype=torch.long)
                self.batch_sums = state["window_sum"].view(1, -1).clone()
                self.batch_counts = state["window_count"].view(1, -1).clone()
            return  # a rolling window restarts empty; the fallback value carries the ranking
        if state["window"] != self.window or state["size"] != self.size:
            raise ValueError(
                f"checkpoint's fitness window is {state['window']!r} (size {state['size']}), "
                f"this run's is {self.window!r} (size {self.size}): resume with the run's own config"
            )
        self.env_steps = int(state["env_steps"])
        for k in self._STATE[self.window]:
            setattr(self, k, state[k].clone())
        for k in ("fresh", "replaced_at", "episodes_since"):
            if k in state:
                getattr(self, k).copy_(state[k])
