"""The PBT outer loop as a TorchRL trainer hook (also callable from a hand-written loop).

``PopulationTrainer.step(batch)`` after every collection: it counts env steps per member, adds
finished episodes to each member's fitness window, and once ``env_steps > n_start`` evolves every
time the per-member step count crosses a multiple of ``n_evo`` (Algorithm 1 of the paper, with
counts per member as in its released code). An evolution ranks members, copies each bottom member
from a random top member (all per-member state), mutates the copied hyperparameters, writes them
where they take effect, and records a :class:`~pbrl_torchrl.population.lineage.LineageEvent`.

Given the run's length (``total_env_steps``), an evolution whose children could not train for a
whole ``n_evo`` before the end is skipped and announced (``final_evolution=True`` keeps it): an
exploit in the last interval puts untrained copies of the best members into the final population,
so a final evaluation would score clones made by copying, not by training. At the end,
:meth:`PopulationTrainer.rank_at_end` ranks every member once more, by the same fitness signal
(deterministic episodes where an evaluator is given, evolution on or off), and names the member
the run delivers: a user picks by the run's own fitness, never by a final evaluation.

With ``subpopulations`` (frequencies, MF-PBT: :mod:`.subpopulations`) the population is split into
contiguous sub-populations; the schedule of due points is the same, and the ``t``-th due point
evolves the sub-populations whose frequency divides ``t`` (internal exploit, then the paper's
asymmetric migration). Without them (or with one sub-population of frequency 1) a run is today's
PBT, draw for draw.

One class for every world size: ``group`` (a :class:`~pbrl_torchrl.population.group.PopulationGroup`)
says which members this process holds; a one-process population is the world of one (the default).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.trainers import TrainerHookBase

from pbrl_torchrl.population.fitness import FitnessTracker
from pbrl_torchrl.population.group import PopulationGroup
from pbrl_torchrl.population.hyperparameters import HyperparameterSpace
from pbrl_torchrl.population.layout import as_member_major
from pbrl_torchrl.population.lineage import LineageEvent, LineageTable
from pbrl_torchrl.population.members import PopulationMembers
from pbrl_torchrl.population.mutation import Mutation
from pbrl_torchrl.population.selection import ExploitPlan, plan_exploit, quantile_size
from pbrl_torchrl.population.subpopulations import Subpopulations

EventSink = Callable[[int, int, str], None]


class PopulationTrainer(TrainerHookBase):
    """Exploit-and-explore over a :class:`PopulationMembers` population.

    Args:
        members: the algorithm's population (stacked state + hyperparameters).
        space: declares the mutable hyperparameters.
        mutation: the explore operator.
        n_start: per-member env steps before the first evolution.
        n_evo: per-member env steps between evolutions.
        quantile: size of the top and bottom groups (0.25 in the paper).
        seed: seeds the generator that ranks ties, picks parents and mutates.
        enabled: ``False`` gives the baseline (n independent seeds, no evolution).
        on_event: optional ``(iteration, env_steps, text)`` callback, e.g. a Rerun logger.
        fitness_window: ``episodes`` (rolling mean of the last ``fitness_size`` episodes, the
            default), ``env_steps`` (episodes of the last ``fitness_size`` env steps) or
            ``evolution`` (every episode since the last evolution); see :mod:`.fitness`.
        evaluator: optional ``() -> [n] mean returns`` of this process's members, called at each
            evolution; given, those deterministic-episode returns rank the members instead of
            the training window (``population.fitness.source: evaluation``). It must not change
            the training (the recipe's restores the RNG streams).
        group: this process's place in a population spread over torch.distributed ranks
            (default: the world of one, :meth:`PopulationGroup.single`). ``members`` is then this
            rank's slice (``n_r`` members, local indices); ranking, the plan, the mutation and the
            lineage are global (indices ``0..n-1``) and identical on every rank, because every rank
            draws from the same seeded generator on the same gathered values. Pass ``on_event``
            on rank 0 only, so events are logged once.
        child_window, ready_episodes, ready_env_steps: what a replaced member's fitness window
            starts with, and its ready window (see :mod:`.fitness`).
        total_env_steps: per-member env steps the run will train (None: unknown). Known, an
            evolution due with fewer than ``n_evo`` steps left is skipped, unless ``final_evolution``.
        final_evolution: keep the evolutions of the last interval (their children never train a
            whole ``n_evo``); off by default.
        subpopulations: MF-PBT's frequencies, one per sub-population (``population.subpopulations.
            frequencies``): sub-population ``i`` evolves at every ``subpopulations[i]``-th due point.
            None or empty: one population evolving at every due point.
    """

    def __init__(
        self,
        members: PopulationMembers,
        space: HyperparameterSpace,
        mutation: Mutation,
        *,
        n_start: int,
        n_evo: int,
        quantile: float = 0.25,
        seed: int = 0,
        enabled: bool = True,
        on_event: EventSink | None = None,
        episode_return_key: tuple[str, ...] = ("next", "episode_reward"),
        done_key: tuple[str, ...] = ("next", "done"),
        fitness_window: str = "episodes",
        fitness_size: int = 100,
        evaluator: Callable[[], torch.Tensor] | None = None,
        group: PopulationGroup | None = None,
        child_window: str = "inherit",
        ready_episodes: int = 0,
        ready_env_steps: int = 0,
        total_env_steps: int | None = None,
        final_evolution: bool = False,
        subpopulations: Sequence[int] | None = None,
    ) -> None:
        self.group = group if group is not None else PopulationGroup.single(members.num_members)
        if members.num_members != self.group.num_local:
            raise ValueError(
                f"rank {self.group.rank} holds {self.group.num_local} members, the algorithm has {members.num_members}"
            )
        if n_start < 0:
            raise ValueError(f"n_start must be >= 0, got {n_start}")
        if n_evo <= 0:
            raise ValueError(f"n_evo must be > 0, got {n_evo}")
        quantile_size(members.num_members, quantile)  # validates the quantile
        #: the sub-populations (None: one population)
        self.subpopulations = Subpopulations(tuple(subpopulations), self.group.num_members) if subpopulations else None
        self.tick = 0  # due points so far: the sub-populations' clock
        space.check(members.hyperparameters)
        self.members = members
        self.space = space
        self.mutation = mutation
        self.n_start = int(n_start)
        self.n_evo = int(n_evo)
        self.quantile = quantile
        if total_env_steps is not None and total_env_steps < 0:
            raise ValueError(f"total_env_steps must be >= 0 or None, got {total_env_steps}")
        self.total_env_steps = None if total_env_steps is None else int(total_env_steps)
        self.final_evolution = bool(final_evolution)
        self.enabled = enabled and self.group.num_members > 1
        self.on_event = on_event
        self.episode_return_key = episode_return_key
        self.done_key = done_key
        self.generator = torch.Generator().manual_seed(seed)
        self.evaluator = evaluator
        self.fitness = FitnessTracker(
            members.num_members,
            fitness_window,
            fitness_size,
            source="training" if evaluator is None else "evaluation",
            child_window=child_window,
            ready_episodes=ready_episodes,
            ready_env_steps=ready_env_steps,
        )
        self.lineage = LineageTable()
        self.env_steps = 0  # per member
        self.iteration = 0
        self.num_evolutions = 0
        self.last_episode_returns = torch.full((members.num_members,), float("nan"), dtype=torch.float64)
        self.last_transfer = {"bytes_sent": 0, "bytes_received": 0}  # of the last exploit, on this rank
        self.num_skipped = 0  # evolutions skipped in the last interval
        #: the whole population's fitness at the end of the run (rank_at_end), None before
        self.end_fitness: torch.Tensor | None = None

    @property
    def num_members(self) -> int:
        """This process's members."""
        return self.members.num_members

    @property
    def global_size(self) -> int:
        """The whole population's members (every rank's)."""
        return self.group.num_members

    # -- observing data ---------------------------------------------------------------------
    def observe(self, batch: TensorDictBase) -> None:
        """Counts the batch's env steps per member and records its finished episodes."""
        batch = as_member_major(batch, self.num_members)
        self.end_fitness = (
            None  # training goes on (a finished run resumed with a larger budget): ranked again at its end
        )
        self.env_steps += batch[0].numel()
        self.fitness.env_steps = self.env_steps  # an env_steps window slides with every batch
        self.iteration += 1
        failed = getattr(self.members, "failed", None)
        if failed is not None:
            self.mark_failed(failed)
        done = batch.get(self.done_key, None)
        returns = batch.get(self.episode_return_key, None)
        if returns is None and done is not None and self.evaluator is None:
            # without it every fitness would stay NaN, no plan would ever be made, and nothing would say why
            raise KeyError(
                f"PopulationTrainer ranks members by their training episodes' returns, {self.episode_return_key!r}, "
                "which the batch lacks: add torchrl.envs.RewardSum() to the env (TransformedEnv(env, RewardSum())), "
                "name another key with episode_return_key=, or pass an evaluator="
            )
        if done is None or returns is None:
            return
        done = done.reshape(*batch.batch_size, -1).any(-1)
        returns = returns.reshape(*batch.batch_size, -1).sum(-1)
        if done.any():
            # time (the last batch dim) second, so the episodes reach the window in the order they ended
            order = done.movedim(-1, 1) if done.ndim > 2 else done
            member = (
                torch.arange(self.num_members, device=done.device).view(-1, *[1] * (done.ndim - 1)).expand_as(order)
            )
            chrono = returns.movedim(-1, 1) if returns.ndim > 2 else returns
            self.fitness.observe(member[order], chrono[order])
            # last finished return per member, for logging
            flat_done = done.reshape(self.num_members, -1)
            flat_ret = returns.reshape(self.num_members, -1).double().cpu()
            mean = (flat_ret * flat_done.cpu()).sum(1) / flat_done.cpu().sum(1).clamp_min(1)
            self.last_episode_returns = torch.where(
                flat_done.cpu().any(1), mean, torch.tensor(float("nan"), dtype=torch.float64)
            )
        else:
            self.last_episode_returns = torch.full((self.num_members,), float("nan"), dtype=torch.float64)

    def mark_failed(self, failed: torch.Tensor) -> None:
        """Members flagged ``True`` get fitness -inf until the next evolution replaces them."""
        self.fitness.failed |= failed.cpu().bool()

    # -- evolving ---------------------------------------------------------------------------
    def due(self, previous_steps: int) -> bool:
        """True if the last batch crossed a multiple of ``n_evo`` after ``n_start``."""
        return (
            self.enabled
            and self.env_steps > self.n_start
            and self.env_steps // self.n_evo > previous_steps // self.n_evo
        )

    def too_late(self) -> bool:
        """True where an evolution now would leave its children less than ``n_evo`` env steps of
        training before ``total_env_steps`` (and ``final_evolution`` is off)."""
        return (
            not self.final_evolution
            and self.total_env_steps is not None
            and self.env_steps + self.n_evo > self.total_env_steps
        )

    def on_due(self) -> ExploitPlan | None:
        """What a due point (:meth:`due`) does: counts it (the sub-populations' clock), then skips
        the evolution where it comes too late (:meth:`too_late`), else evolves. Returns the plan of
        an evolution, None where nothing evolved."""
        self.tick += 1
        if self.subpopulations is not None and not self.subpopulations.due(self.tick):
            return None
        if self.too_late():
            self.skip()
            return None
        return self.evolve()

    def skip(self) -> None:
        """Records an evolution skipped because it came too late (:meth:`too_late`)."""
        self.num_skipped += 1
        if self.on_event is not None:
            left = max(self.total_env_steps - self.env_steps, 0)
            which = (
                ""
                if self.subpopulations is None
                else f" of sub-population(s) {', '.join(map(str, self.subpopulations.due(self.tick)))}"
            )
            self.on_event(
                self.iteration,
                self.env_steps,
                f"evolution{which} skipped: its children would train {left:,} env steps before the end, less than "
                f"n_evo ({self.n_evo:,}); population.final_evolution=true keeps it",
            )

    def rank_at_end(self, evaluated: torch.Tensor | None = None) -> torch.Tensor:
        """The whole population's fitness at the end of the run, by the signal that ranks its
        evolutions: ``evaluated`` (this process's members' deterministic mean returns; computed
        with ``evaluator`` where one is given and ``evaluated`` is not), else the training window.
        Failed members rank last. Stored as :attr:`end_fitness` (checkpointed); see
        :attr:`delivered_member`."""
        if evaluated is None and self.evaluator is not None:
            evaluated = self.evaluator()
        fitness = self.fitness.fitness()
        if evaluated is not None:
            evaluated = evaluated.detach().reshape(-1).double().cpu()
            fitness = torch.where(evaluated.isnan(), fitness, evaluated)
            fitness = torch.where(self.fitness.failed, torch.tensor(float("-inf"), dtype=torch.float64), fitness)
        self.end_fitness = self._ranking_fitness(fitness)
        return self.end_fitness

    @property
    def delivered_member(self) -> int | None:
        """The member this run delivers: the best by :attr:`end_fitness` (the lowest index among
        equals), None before :meth:`rank_at_end`."""
        if self.end_fitness is None:
            return None
        return int(torch.nan_to_num(self.end_fitness, nan=float("-inf")).argmax())

    def evolve(self) -> ExploitPlan:
        """Ranks, exploits and explores now (regardless of the schedule of due points). With
        sub-populations: those due at the current :attr:`tick` (every one at tick 0); none due,
        nothing happens (an empty plan)."""
        evolving = None if self.subpopulations is None else self.subpopulations.due(self.tick)
        if evolving is not None and not evolving:
            empty = torch.zeros(0, dtype=torch.long)
            return ExploitPlan(ranking=empty, top=empty, bottom=empty, children=empty, parents=empty)
        evaluated = self.evaluator() if self.evaluator is not None else None
        fitness = self._ranking_fitness(self.fitness.close_window(evaluated))
        # the ready mask is gathered like fitness (one value per member) where a ready window is set
        ready = self._ranking_fitness(self.fitness.ready().double()).bool() if self.fitness.has_ready_window else None
        if evolving is None:
            plan = plan_exploit(fitness, self.quantile, self.generator, ready=ready)
        else:
            plan = self.subpopulations.plan(fitness, self.quantile, self.generator, evolving, ready=ready)
            if self.on_event is not None:
                migrations = int(plan.migration.sum())
                self.on_event(
                    self.iteration,
                    self.env_steps,
                    f"sub-population(s) {', '.join(map(str, evolving))} evolve (due point {self.tick}): "
                    f"{len(plan) - migrations} exploit(s), {migrations} migration(s)",
                )
        self._check_plan(plan)
        if len(plan) == 0:
            return plan
        population_hp = self._population_hyperparameters()
        old = population_hp[plan.children].clone()
        # a scheme with a memory (pb2) sees every evolution; a plugin's duck-typed scheme may lack these
        if hasattr(self.mutation, "observe"):
            self.mutation.observe(self.env_steps, population_hp, fitness, plan, self.space)
        new = self._explore(plan, population_hp)
        for note in self.mutation.pop_notes() if hasattr(self.mutation, "pop_notes") else []:
            if self.on_event is not None:
                self.on_event(self.iteration, self.env_steps, note)
        self._exploit(plan, new)
        self.num_evolutions += 1
        for j in range(len(plan)):
            child, parent = int(plan.children[j]), int(plan.parents[j])
            event = LineageEvent(
                iteration=self.iteration,
                env_steps=self.env_steps,
                child=child,
                parent=parent,
                child_fitness=float(fitness[child]),
                parent_fitness=float(fitness[parent]),
                old_hyperparameters={k: float(old.get(k)[j]) for k in self.space.names},
                new_hyperparameters={k: float(new.get(k)[j]) for k in self.space.names},
                **self._subpopulation_fields(plan, j),
            )
            self.lineage.append(event)
            if self.on_event is not None:
                self.on_event(self.iteration, self.env_steps, event.describe())
        return plan

    def _explore(self, plan: ExploitPlan, population_hp: TensorDictBase) -> TensorDictBase:
        """The children's new hyperparameters: the explored parents' values for the pairs of an
        exploit, a migration's copied as they are (from its :attr:`ExploitPlan.hyperparameter_parents`)."""
        if plan.migration is None or not bool(plan.migration.any()):
            return self.mutation(population_hp[plan.parents].clone(), self.space, self.generator)
        internal = ~plan.migration
        copied = population_hp[plan.hyperparameter_parents].select(*self.space.names).clone()
        if not bool(internal.any()):
            return copied
        explored = self.mutation(population_hp[plan.parents[internal]].clone(), self.space, self.generator)
        out = {}
        for key in explored.keys():
            value = copied.get(key)
            value = value.to(torch.promote_types(value.dtype, explored.get(key).dtype))
            value[internal] = explored.get(key).to(value.dtype)
            out[key] = value
        return TensorDict(out, batch_size=[len(plan)])

    def _subpopulation_fields(self, plan: ExploitPlan, j: int) -> dict[str, Any]:
        """A lineage event's sub-population fields (none without sub-populations)."""
        if self.subpopulations is None or plan.migration is None:
            return {}
        return {
            "subpopulation": int(plan.subpopulation[j]),
            "parent_subpopulation": int(self.subpopulations.of(int(plan.parents[j]))),
            "migration": bool(plan.migration[j]),
            "hyperparameter_parent": int(plan.hyperparameter_parents[j]),
        }

    # the four places where the other ranks take part (a world of one answers them locally)
    def _ranking_fitness(self, fitness: torch.Tensor) -> torch.Tensor:
        """The whole population's fitness, from this process's members' fitness."""
        return self.group.all_gather_rows(fitness.double(), "gathering fitness")

    def _check_plan(self, plan: ExploitPlan) -> None:
        """Raises if the ranks disagree on the plan."""
        parts = [plan.ranking, plan.children, plan.parents]
        if plan.migration is not None:
            parts += [plan.hyperparameter_parents, plan.migration.long()]
        self.group.check_agreement(torch.cat(parts), "the exploit plan")

    def _population_hyperparameters(self) -> TensorDictBase:
        """The whole population's hyperparameters ``[n]``."""
        return self.group.all_gather_members(self.members.hyperparameters, "gathering hyperparameters")

    def _exploit(self, plan: ExploitPlan, new: TensorDictBase) -> None:
        """Applies the plan: children become copies of parents, with the ``new`` hyperparameters."""
        self.last_transfer = self.group.exploit_(self.members, self.fitness, plan.children, plan.parents, new)

    def step(self, batch: TensorDictBase) -> ExploitPlan | None:
        """``observe(batch)`` then evolve if due; returns the plan when an evolution happened."""
        previous = self.env_steps
        self.observe(batch)
        if self.due(previous):
            return self.on_due()
        return None

    # -- TorchRL Trainer integration --------------------------------------------------------
    def register(self, trainer, name: str = "population_trainer") -> None:
        """Observes every collected batch (``batch_process``) and evolves after the optimisation
        steps of that batch (``post_steps``), so an exploit never lands mid-update."""
        self._pending_previous: int | None = None

        def _batch_process(batch: TensorDictBase) -> TensorDictBase:
            self._pending_previous = self.env_steps
            self.observe(batch)
            return batch

        def _post_steps() -> None:
            if self._pending_previous is not None and self.due(self._pending_previous):
                self.on_due()
            self._pending_previous = None

        trainer.register_op("batch_process", _batch_process)
        trainer.register_op("post_steps", _post_steps)
        trainer.register_module(name, self)

    def state_dict(self) -> dict[str, Any]:
        return {
            "env_steps": self.env_steps,
            "iteration": self.iteration,
            "num_evolutions": self.num_evolutions,
            "generator": self.generator.get_state(),
            "fitness": self.fitness.state_dict(),
            "lineage": self.lineage.state_dict(),
            "num_skipped": self.num_skipped,
            **({"end_fitness": self.end_fitness.clone()} if self.end_fitness is not None else {}),
            **({"tick": self.tick} if self.subpopulations is not None else {}),
            **({"mutation": mutation} if (mutation := getattr(self.mutation, "state_dict", dict)()) else {}),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.env_steps = int(state_dict["env_steps"])
        self.iteration = int(state_dict["iteration"])
        self.num_evolutions = int(state_dict["num_evolutions"])
        self.generator.set_state(state_dict["generator"])
        self.fitness.load_state_dict(state_dict["fitness"])
        self.lineage.load_state_dict(state_dict["lineage"])
        self.num_skipped = int(state_dict.get("num_skipped", 0))
        self.tick = int(state_dict.get("tick", 0))
        end = state_dict.get("end_fitness")
        self.end_fitness = None if end is None else end.clone().double()
        if "mutation" in state_dict:  # pb2's history
            self.mutation.load_state_dict(state_dict["mutation"])
