"""The PBRL training loop: collect -> update every member -> PBT step -> log -> checkpoint.

Readable top to bottom on purpose (CleanRL-style); every building block it calls is importable
on its own for a custom loop. ``train(cfg)`` starts a run; ``resume(run_dir)`` continues one from
its newest verified checkpoint.
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector

from pbrl_torchrl.checkpoint import CheckpointError, CheckpointManager, to_plain
from pbrl_torchrl.errors import PbrlError
from pbrl_torchrl.logging.base import RunLog, open_run_log
from pbrl_torchrl.logging.metrics import env_metrics, episode_stats
from pbrl_torchrl.logging.readback import segment_paths
from pbrl_torchrl.population import PopulationTrainer
from pbrl_torchrl.population.distributed import DistributedPopulationTrainer, PopulationGroup
from pbrl_torchrl.recipes.algorithms import build_algorithm
from pbrl_torchrl.recipes.builders import (
    build_env,
    build_mutation,
    env_dims,
)
from pbrl_torchrl.recipes.config import (
    ConfigError,
    RunConfig,
    config_to_dict,
    dump_config,
    load_run_config,
)
from pbrl_torchrl.recipes.distributed import (
    assign_population_hyperparameters,
    describe_world,
    elastic_marker,
    gather_member_scalars,
    init_group,
    load_rank_state,
    rank_config,
    rank_seed,
    restart_count,
)
from pbrl_torchrl.recipes.evaluation import DeterministicFitness
from pbrl_torchrl.recipes.hooks import LoopHook, RolloutViewHook, base_env
from pbrl_torchrl.recipes.memory import check_env_memory, check_population_memory
from pbrl_torchrl.recipes.plugins import remember as remember_plugins
from pbrl_torchrl.recipes.rng import rng_state, set_rng_state
from pbrl_torchrl.recipes.run_dir import RunLock, check_writable_root, claim_run_dir

CHECKPOINT_FORMAT = "pbrl_torchrl.run.v1"
RESUMABLE_KEYS = ("train.total_env_steps", "train.progress", "train.checkpoint_every", "train.keep_checkpoints",
                  "train.log_flush_every", "train.threads", "train.rollout_view", "train.view_every", "train.view_steps",
                 "dist.nproc", "dist.backend", "dist.timeout_s", "dist.max_restarts")


class PopulationFailedError(PbrlError, RuntimeError):
    """Every member of the population failed; training cannot continue."""


@dataclass
class RunSummary:
    run_dir: Path
    env_steps_per_member: int
    iterations: int
    fitness: list[float]
    best_member: int
    best_hyperparameters: dict[str, float]
    evolutions: int
    wall_time_s: float
    env_steps_per_s: float
    time_split: dict[str, float] = field(default_factory=dict)
    logger: str = "rerun"
    world_size: int = 1  # processes (torch.distributed ranks) the population was split over
    # seconds each rank spent inside collectives, per operation (empty in one process); the rank
    # that arrives last at a collective waits least, so its time is the communication's own cost
    collectives: list[dict[str, float]] = field(default_factory=list)

    def describe(self) -> str:
        hp = ", ".join(f"{k}={v:.4g}" for k, v in self.best_hyperparameters.items())
        split = ", ".join(f"{k} {100 * v:.1f}%" for k, v in self.time_split.items())
        best = self.fitness[self.best_member]
        fitness = f"fitness {best:.4g}" if math.isfinite(best) else "no finished episode yet"
        return (
            f"done: {self.iterations} iterations, {self.env_steps_per_member} env steps per member, "
            f"{self.evolutions} evolutions, {self.env_steps_per_s:.0f} env steps/s for the population ({split})\n"
            f"best member {self.best_member}: {fitness}; {hp}\n"
            + (f"files in {self.run_dir}: run.rrd, checkpoints/, lineage.jsonl, config.yaml, summary.json\n"
               f"view it: {rerun_command(self.run_dir)}" if self.logger == "rerun" else
               f"files in {self.run_dir}: the {self.logger} log, checkpoints/, lineage.jsonl, config.yaml, summary.json")
        )


def rerun_command(run_dir: Path) -> str:
    """The command that opens a run's segments in the Rerun viewer, as this Python can run it
    (``rerun`` is only on PATH when the venv is activated)."""
    import shlex
    import shutil
    import sys

    exe = Path(sys.executable).parent / "rerun"
    viewer = str(exe) if exe.exists() else ("rerun" if shutil.which("rerun") else f"{sys.executable} -m rerun")
    try:
        viewer = str(Path(viewer).relative_to(Path.cwd())) if Path(viewer).is_absolute() else viewer
    except ValueError:
        pass
    segments = [str(p) for p in segment_paths(Path(run_dir) / "run.rrd")] or [str(Path(run_dir) / "run.rrd")]
    return " ".join([viewer, *map(shlex.quote, segments)])


def _stateful_transforms(env) -> list:
    """Env transforms that carry state across steps (e.g. PLAI's integrated targets), in order."""
    transform = getattr(env, "transform", None)
    if transform is None:
        return []
    items = list(transform) if hasattr(transform, "__iter__") else [transform]
    return [t for t in items if hasattr(t, "transform_state")]


def _transform_states(env) -> dict:
    return {f"{i}:{type(t).__name__}": t.transform_state() for i, t in enumerate(_stateful_transforms(env))}


def _load_transform_states(env, states: dict) -> None:
    for i, t in enumerate(_stateful_transforms(env)):
        key = f"{i}:{type(t).__name__}"
        if key in states:  # older checkpoints have none: that transform then restarts at its reset
            t.load_transform_state(states[key])


# -- the run ----------------------------------------------------------------------------------
class _Timings(dict):
    """Seconds spent per phase of the loop (checkpointed, so a resumed run reports its whole time)."""

    PHASES = ("collect", "update", "pbt", "logging", "checkpoint")

    def __init__(self) -> None:
        super().__init__({phase: 0.0 for phase in self.PHASES})

    @contextlib.contextmanager
    def __call__(self, phase: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self[phase] += time.perf_counter() - start


class _Run:
    """Objects of one run and the loop over its iterations.

    Built in two steps so a run that fails to build leaves no folder behind: ``_Run(cfg)`` builds
    the envs, the population and the PBT hook; :meth:`open` then attaches the run folder (logger,
    checkpoints).

    With ``group`` (a population over torch.distributed ranks) this process builds and trains its
    slice of the members; ``cfg`` stays the whole run's recipe. Only rank 0 logs, holds the run
    folder's lock and writes run-level files; every rank writes its checkpoint slice."""

    def __init__(self, cfg: RunConfig, group: PopulationGroup | None = None) -> None:
        self.cfg = cfg
        self.group = group
        self.is_main = group is None or group.rank == 0
        local = rank_config(cfg, group) if group is not None else cfg
        n, k = local.population.size, cfg.env.envs_per_member
        check_env_memory(local)
        self.env = build_env(local)
        check_population_memory(local, *env_dims(self.env))
        self.algo = build_algorithm(local, self.env)
        if group is not None:
            assign_population_hyperparameters(self.algo, cfg, group)
        self.logger: RunLog | None = None
        self.recording_id: str | None = None
        self.last_checkpoint_iteration: int | None = None
        trainer, extra = (PopulationTrainer, {}) if group is None else (DistributedPopulationTrainer, {"group": group})
        fitness_cfg = cfg.population.fitness
        self.fitness_evaluation = DeterministicFitness(
            self.algo, local, fitness_cfg.episodes, env_seed=cfg.env_seed,
            evolution=lambda: self.pbt.num_evolutions,
        ) if fitness_cfg.source == "evaluation" else None
        self.pbt = trainer(
            self.algo, self.algo.space, build_mutation(cfg.population),
            n_start=cfg.population.n_start, n_evo=cfg.population.n_evo, quantile=cfg.population.quantile,
            seed=cfg.seed, enabled=cfg.population.evolve, on_event=self._event,
            fitness_window=fitness_cfg.window, fitness_size=fitness_cfg.last, evaluator=self._evaluate_fitness
            if self.fitness_evaluation is not None else None, **extra,
        )
        self.frames_per_member = k * cfg.horizon
        self.total_iterations = math.ceil(cfg.train.total_env_steps / self.frames_per_member)
        self.timings = _Timings()
        self._rng_to_restore = None
        self.num_members = n  # this process's members (the whole population without a group)
        self.population_size = cfg.population.size
        self.pending_warnings: list[str] = []  # found before the log is open; logged once it is
        # between iterations, after the checkpoint: what the loop does that is not the algorithm
        # (over ranks: rank 0's, from its own slice's best member; docs/distributed.md)
        self.hooks: list[LoopHook] = [RolloutViewHook(cfg.train.view_every, cfg.train.view_steps)] if cfg.train.rollout_view and self.is_main else []

    def open(self, run_dir: Path, recording_id: str | None = None, resume_from: int | None = None) -> list[str]:
        """Attaches the run folder: the logger chosen by ``train.logger`` and the checkpoints.
        Returns the logger's notes about files it repaired (a resumed run)."""
        self.run_dir = run_dir
        notes: list[str] = []
        if self.is_main:
            self.logger, notes = open_run_log(self.cfg.train.logger, run_dir, self.population_size, flush_every=self.cfg.train.log_flush_every,
                                              resume_from=resume_from, recording_id=recording_id)
            self.recording_id = self.logger.recording_id
        if self.group is not None:
            self.recording_id = self.group.broadcast_object(self.recording_id, what="sharing the recording id")
        self.checkpoints = CheckpointManager(run_dir / "checkpoints", keep_last=self.cfg.train.keep_checkpoints)
        return notes

    def _evaluate_fitness(self) -> torch.Tensor:
        """The evolution's fitness from deterministic episodes, logged as an event (with its cost)."""
        evaluation = self.fitness_evaluation
        returns = evaluation()
        pbt = self.pbt
        whose = f" of members {self.group.lo}-{self.group.hi - 1}" if self.group is not None else ""
        scores = ", ".join(f"{float(r):.4g}" for r in returns)
        self._event(pbt.iteration, pbt.env_steps, f"fitness evaluation: {evaluation.episodes} deterministic episode(s) per "
                    f"member in {evaluation.last_seconds:.2f} s, mean returns{whose} {scores}")
        return returns

    def _event(self, iteration: int, env_steps: int, text: str, level: str = "INFO") -> None:
        if self.logger is not None:  # over ranks: rank 0's (every rank has the same global events)
            self.logger.log_event(iteration, env_steps, text, level=level)

    # state
    def state(self) -> dict:
        env = base_env(self.env)
        return {
            "format": CHECKPOINT_FORMAT,
            "algorithm_name": self.cfg.algorithm,
            "config": config_to_dict(self.cfg),
            "recording_id": self.recording_id,
            "members": [self.group.lo, self.group.hi] if self.group is not None else [0, self.num_members],
            "algorithm": self.algo.state_dict(),
            "pbt": to_plain(self.pbt.state_dict()),
            "rng": rng_state(),
            "env": env.env_state() if hasattr(env, "env_state") else None,
            "env_transforms": _transform_states(self.env),
            "timings": dict(self.timings),
        }

    def load(self, state: dict) -> None:
        if state.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"not a pbrl_torchrl run checkpoint (format {state.get('format')!r}, expected {CHECKPOINT_FORMAT!r})")
        _check_compatible(self.cfg, state["config"])
        try:
            self.algo.load_state_dict(state["algorithm"])
        except (KeyError, ValueError) as err:
            raise CheckpointError(f"checkpoint does not fit this run's {self.cfg.algorithm} population: {err}") from None
        self.pbt.load_state_dict(state["pbt"])
        self.timings.update(state.get("timings", {}))
        self.last_checkpoint_iteration = self.pbt.iteration
        env = base_env(self.env)
        if state.get("resliced_from") is not None:
            self.pending_warnings.append(
                f"resumed on {self.group.world_size if self.group is not None else 1} process(es) from a checkpoint of "
                f"{state['resliced_from']} slice(s): weights, optimizers, normalizers, replay, hyperparameters, fitness "
                "and lineage continue exactly; episodes and random streams restart (docs/distributed.md)")
        elif state.get("env") is not None and hasattr(env, "load_env_state"):
            env.load_env_state(state["env"])
            _load_transform_states(self.env, state.get("env_transforms") or {})
        else:
            self.pending_warnings.append("resumed: this env cannot save its state, so every episode restarts "
                                         "(weights, optimizers and PBT state continue exactly)")
        self._rng_to_restore = state["rng"]

    def save_checkpoint(self) -> Path:
        """Makes the log durable up to this iteration, then writes and lists the checkpoint: a
        resume from it finds every logged row and event up to it exactly once."""
        with self.timings("checkpoint"):
            if self.logger is not None:
                self.logger.sync()
            self.last_checkpoint_iteration = self.pbt.iteration
            if self.group is None:
                return self.checkpoints.save(self.state(), iteration=self.pbt.iteration, env_steps=self.pbt.env_steps)
            return self._save_slices()

    def _save_slices(self) -> Path:
        """Every rank writes its slice; rank 0 lists them once all are durable; then all go on
        (nobody writes the next slice before the manifest that prunes unlisted files is written)."""
        group, pbt = self.group, self.pbt
        record, error = None, None
        try:
            record = self.checkpoints.save_slice(self.state(), iteration=pbt.iteration, rank=group.rank,
                                                 world_size=group.world_size, members=(group.lo, group.hi))
        except CheckpointError as err:
            error = str(err)
        results = group.all_gather_object((record, error), "collecting checkpoint slices")
        errors = [e for _, e in results if e]
        if errors:
            raise CheckpointError("; ".join(errors) + "; the previous complete checkpoint is intact")
        if self.is_main:
            self.checkpoints.commit_slices([r for r, _ in results], iteration=pbt.iteration, env_steps=pbt.env_steps)
        group.barrier("waiting for the checkpoint manifest")
        return self.checkpoints.directory / record["file"]

    # loop
    def run(self) -> RunSummary:
        cfg, algo, pbt, timings = self.cfg, self.algo, self.pbt, self.timings
        remaining = self.total_iterations - pbt.iteration
        frames_per_batch = self.num_members * self.frames_per_member
        collector = Collector(
            self.env, algo.policy(), frames_per_batch=frames_per_batch, total_frames=frames_per_batch * max(remaining, 1),
            auto_register_policy_transforms=False,
        )
        if self._rng_to_restore is not None:
            set_rng_state(self._rng_to_restore)  # after the collector's construction, before its first step
        progress = self._progress_bar() if cfg.train.progress and remaining > 0 and self.is_main else None
        start = last = time.perf_counter()
        elapsed_before = sum(timings.values())
        batches = iter(collector) if remaining > 0 else iter(())
        while pbt.iteration < self.total_iterations:
            with timings("collect"):
                batch = next(batches, None)
            if batch is None:
                break
            with timings("update"):
                failed_before = algo.failed.clone()
                metrics = algo.update(batch)
                self._report_failures(failed_before, collector)
            with timings("pbt"):
                pbt.step(batch)
            with timings("logging"):
                fitness = self._log(batch, metrics, elapsed_before + (time.perf_counter() - start))
                if progress is not None:
                    self._update_progress(progress, time.perf_counter() - last, fitness)
            last = time.perf_counter()
            if cfg.train.checkpoint_every and pbt.iteration % cfg.train.checkpoint_every == 0:
                self.save_checkpoint()
            for hook in self.hooks:
                hook.after_iteration(self)
        collector.shutdown()
        if progress is not None:
            progress.close()
        if self.last_checkpoint_iteration != pbt.iteration:
            self.save_checkpoint()
        if remaining > 0:  # a segment that trained; a resume of a finished run adds nothing
            for hook in self.hooks:
                hook.at_end(self)
        summary = self._summary()
        if self.is_main:
            self.logger.close(compact=True)  # merges the run's small chunks: several times smaller on disk
            pbt.lineage.write_jsonl(self.run_dir / "lineage.jsonl")  # global, the same on every rank
        return summary

    def _progress_bar(self):
        from tqdm.auto import tqdm

        # one rate, labelled, in the postfix: tqdm's own rate would be a second (per-member) one
        return tqdm(total=self.total_iterations * self.frames_per_member, initial=self.pbt.env_steps, mininterval=2.0,
                    desc=f"{self.run_dir.name} (env steps per member)",
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}{postfix}]")

    def _update_progress(self, progress, seconds: float, fitness: torch.Tensor) -> None:
        finite = fitness[torch.isfinite(fitness)]
        progress.update(self.frames_per_member)
        progress.set_postfix_str(
            f"population {self.population_size * self.frames_per_member / max(seconds, 1e-9):.0f} env steps/s, "
            + (f"fitness best {float(finite.max()):.1f} mean {float(finite.mean()):.1f}" if finite.numel() else "no finished episode yet")
            + f", evolutions {self.pbt.num_evolutions}", refresh=False)

    def _population(self, local: torch.Tensor, what: str) -> torch.Tensor:
        """Per-member values of the whole population (this process's own without a group)."""
        return local if self.group is None else self.group.all_gather_rows(local, what)

    def _report_failures(self, failed_before: torch.Tensor, collector) -> None:
        algo, pbt = self.algo, self.pbt
        both = self._population(torch.stack([failed_before, algo.failed], 1).cpu(), "gathering member faults")
        failed_before, failed = both[:, 0], both[:, 1]
        for member in torch.nonzero(failed & ~failed_before).flatten().tolist():
            self._event(pbt.iteration + 1, pbt.env_steps, f"member {member} failed: non-finite loss, gradient or "
                        "parameters; its updates stop and the next evolution replaces it", level="WARN")
        if bool(failed.all()):
            collector.shutdown()
            if self.logger is not None:
                self.logger.close()
            latest = self.checkpoints.entries()
            where = self.checkpoints.directory / latest[-1]["file"] if latest else "none (no checkpoint was written yet)"
            raise PopulationFailedError(
                f"every member of the population failed (non-finite loss, gradient or parameters) by iteration "
                f"{pbt.iteration + 1}; nothing was saved after the failure; the last good checkpoint is {where}"
            )

    def _log(self, batch, metrics, elapsed: float) -> torch.Tensor:
        """Logs this iteration (over ranks: rank 0 logs every member, gathered); returns the
        population's fitness."""
        algo, pbt, n = self.algo, self.pbt, self.num_members
        episode_return, episode_length = episode_stats(batch, n)
        fitness = pbt.fitness.fitness()
        scalars = {
            "episode_return": episode_return,
            "episode_length": episode_length,
            "fitness": fitness,
            **{key: metrics[key] for key in metrics.keys()},
            **env_metrics(batch, n),
            **{f"hp/{key}": algo.hyperparameters[key] for key in algo.space.names},
        }
        if self.group is not None:
            scalars = gather_member_scalars(self.group, scalars)
            fitness = scalars["fitness"]
        if self.logger is None:
            return fitness
        self.logger.log_member_scalars(pbt.iteration, pbt.env_steps, scalars)
        finite = fitness[torch.isfinite(fitness)]
        self.logger.log_population_scalars(pbt.iteration, pbt.env_steps, {
            "env_steps_per_s": self.population_size * pbt.env_steps / max(elapsed, 1e-9),
            "best_fitness": float(finite.max()) if finite.numel() else float("nan"),
            "mean_fitness": float(finite.mean()) if finite.numel() else float("nan"),
            **{f"time_fraction/{key}": value / max(elapsed, 1e-9) for key, value in self.timings.items()},
        })
        return fitness

    def _summary(self) -> RunSummary:
        """The run's outcome for the whole population (every rank returns it; rank 0 writes it)."""
        pbt, n = self.pbt, self.population_size
        wall = sum(self.timings.values())
        fitness = self._population(pbt.fitness.fitness(), "gathering fitness for the summary")
        hp = self.algo.hyperparameters if self.group is None else self.group.all_gather_members(self.algo.hyperparameters, "gathering hyperparameters")
        best = int(torch.nan_to_num(fitness, nan=float("-inf")).argmax())
        summary = RunSummary(
            run_dir=self.run_dir,
            env_steps_per_member=pbt.env_steps,
            iterations=pbt.iteration,
            fitness=[float(f) for f in fitness],
            best_member=best,
            best_hyperparameters={key: float(hp[key][best]) for key in self.algo.space.names},
            evolutions=pbt.num_evolutions,
            wall_time_s=wall,
            env_steps_per_s=n * pbt.env_steps / max(wall, 1e-9),
            time_split={key: value / max(wall, 1e-9) for key, value in self.timings.items()},
            logger=self.cfg.train.logger,
            world_size=1 if self.group is None else self.group.world_size,
            collectives=[] if self.group is None else self.group.all_gather_object(dict(self.group.seconds_by), "gathering collective times"),
        )
        from pbrl_torchrl.atomic import write_text_atomic

        if self.is_main:
            write_text_atomic(self.run_dir / "summary.json", json.dumps({**summary.__dict__, "run_dir": str(self.run_dir)}, indent=2))
        return summary


def prepare_process(cfg: RunConfig, seed: int | None = None) -> None:
    """Process-wide settings of a run: checks the device, sets torch's threads, seeds the RNGs
    (with ``seed``, a rank's own, when given)."""
    cfg.validate()
    if cfg.env.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"env.device={cfg.env.device!r} but this torch has no CUDA device "
                          f"(torch {torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); use env.device=cpu")
    if cfg.env.device.startswith("cuda:") and int(cfg.env.device[5:]) >= torch.cuda.device_count():
        raise ConfigError(f"env.device={cfg.env.device!r}: only {torch.cuda.device_count()} CUDA device(s) are visible")
    if cfg.env.device == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("env.device='mps' but MPS is not available on this machine; use env.device=cpu")
    # 0 = auto: one intra-op thread per process. The recipes' networks are small; a second thread
    # only spin-waits, and on a shared 2-core machine 2 threads made the quick start 4x slower.
    torch.set_num_threads(cfg.train.threads or 1)
    seed = cfg.seed if seed is None else seed
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def _rank_seed(cfg: RunConfig, group: PopulationGroup | None) -> int | None:
    return None if group is None else rank_seed(cfg, group)


def _main_only(group: PopulationGroup | None, what: str, fn):
    """Runs ``fn()`` on rank 0 and shares its result (or its error, raised on every rank)."""
    if group is None:
        return fn()
    result, error = None, None
    if group.rank == 0:
        try:
            result = fn()
        except PbrlError as err:
            error = err
    shared = group.broadcast_object((result, None if error is None else (type(error).__name__, str(error))), what=what)
    if error is not None:
        raise error
    if shared[1] is not None:
        raise PbrlError(f"rank 0: {shared[1][1]}")
    return shared[0]


def train(cfg: RunConfig, *, run_dir: Path | None = None, on_start=None) -> RunSummary:
    """Trains the configured population to ``cfg.train.total_env_steps`` per member.

    The run folder (``<train.run_dir>/<name>``, or ``<name>-1``... if taken) is created only once
    the population is built; ``on_start(run_dir)`` is called then (the CLI says where the run goes).
    Launched by torchrun with several ranks, each trains its slice (recipes/distributed.py); a
    restarted torchrun attempt (``--max-restarts``) resumes the run its first attempt started."""
    cfg = cfg.validate().resolved()  # a config built in code may still hold a fractional n_start
    group = init_group(cfg)
    marker = elastic_marker(cfg.train.run_dir) if run_dir is None else None
    if marker is not None and restart_count() > 0 and marker.is_file():
        return resume(marker.read_text().strip(), on_start=on_start, group=group)
    prepare_process(cfg, _rank_seed(cfg, group))
    if group is None or group.rank == 0:
        check_writable_root(cfg.train.run_dir if run_dir is None else Path(run_dir).parent)
    run = _Run(cfg, group)
    with contextlib.ExitStack() as stack:

        def claim() -> str:
            if run_dir is not None:
                Path(run_dir).mkdir(parents=True, exist_ok=True)
                stack.enter_context(RunLock(run_dir))
                claimed = Path(run_dir)
            else:
                claimed, lock = claim_run_dir(cfg.train.run_dir, cfg.name)
                stack.enter_context(lock)
            dump_config(cfg, claimed / "config.yaml")
            remember_plugins(cfg.plugins)  # the run's own plugins: its resume needs no flag
            if marker is not None:
                from pbrl_torchrl.atomic import write_text_atomic

                marker.parent.mkdir(parents=True, exist_ok=True)
                write_text_atomic(marker, str(claimed.absolute()))
            return str(claimed)

        claimed = Path(_main_only(group, "sharing the run folder", claim))
        run.open(claimed)
        _write_world(run)
        if on_start is not None and run.is_main:
            on_start(claimed)
        return _finish(group, run.run())


def _finish(group: PopulationGroup | None, summary: RunSummary) -> RunSummary:
    """Over ranks: wait for every rank, then destroy the process group before the interpreter
    exits. Left to the interpreter's teardown, a rank that finished first sometimes died of a
    C++ abort ("terminate called without an active exception", exit -6) in gloo's destructor,
    and torchrun counted the finished run as failed."""
    if group is not None:
        group.barrier("finishing the run")
        torch.distributed.destroy_process_group()
    return summary


def _write_world(run: "_Run") -> None:
    """``<run>/dist.json``: which rank (host, pid, device) holds which members; rank 0 writes it."""
    if run.group is None:
        return
    world = describe_world(run.group, str(torch.distributed.get_backend()))
    if run.is_main:
        from pbrl_torchrl.atomic import write_text_atomic

        write_text_atomic(run.run_dir / "dist.json", json.dumps(world, indent=1))


class RunAlreadyComplete(Exception):
    """``resume`` found the run at its budget already; ``summary`` is what it reported then."""

    def __init__(self, run_dir: Path, env_steps: int, total: int) -> None:
        super().__init__(f"{run_dir} is already complete ({env_steps} env steps per member of train.total_env_steps="
                         f"{total}); nothing was written. To train longer: pbrl train --resume {run_dir} "
                         f"train.total_env_steps=<more>")
        self.run_dir, self.env_steps, self.total = run_dir, env_steps, total


def resume(run_dir: str | Path, overrides: list[str] | None = None, *, on_start=None, group: PopulationGroup | None = None) -> RunSummary:
    """Continues ``run_dir`` from its newest verified checkpoint.

    Only ``train.*`` run-length and logging keys (and ``dist.*``) may be overridden (e.g. a larger
    ``train.total_env_steps``); everything that defines the population comes from the run itself.
    A run already at its budget raises :class:`RunAlreadyComplete` and writes nothing. Any number
    of ranks resumes a run saved by any other number: members are rows, re-sliced on load.
    """
    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise CheckpointError(f"{run_dir} is not a run directory (no config.yaml)")
    for item in overrides or []:
        key = item.split("=", 1)[0].strip()
        if key not in RESUMABLE_KEYS:
            raise ConfigError(f"cannot change {key!r} when resuming; allowed: {', '.join(RESUMABLE_KEYS)}")
    cfg = load_run_config(run_dir / "config.yaml", overrides)
    group = group if group is not None else init_group(cfg)
    with contextlib.ExitStack() as stack:
        _main_only(group, "locking the run folder", lambda: stack.enter_context(RunLock(run_dir)) and None)
        manager = CheckpointManager(run_dir / "checkpoints", keep_last=cfg.train.keep_checkpoints)
        entries = manager.entries()
        if not entries and any(manager.directory.glob("ckpt-*.pt")):  # files but no manifest: never guess, never delete
            raise CheckpointError(f"no checkpoint in {manager.directory} is listed (missing or empty {manager.manifest_path.name}), "
                                  "but checkpoint files are there; restore the manifest or start a new run")
        prepare_process(cfg, _rank_seed(cfg, group))
        run = _Run(cfg, group)
        state = None
        if entries:  # else: killed before its first checkpoint, nothing was learned yet: start over in place
            try:
                state = load_rank_state(manager, entries[-1], group, getattr(run.algo, "STATE_MEMBER_AXES", {"generator": None}))
            except CheckpointError as err:
                older = [e["file"] for e in entries[:-1]]
                raise CheckpointError(f"{err}" + (f"; older checkpoints listed: {older}" if older else "")) from None
            run.load(state)  # checks the whole checkpoint against this run before anything is written
            if run.pbt.iteration >= run.total_iterations and (run_dir / "summary.json").is_file():
                raise RunAlreadyComplete(run_dir, run.pbt.env_steps, cfg.train.total_env_steps)
        else:
            run.pending_warnings.append("no checkpoint had been written: the run starts over from iteration 1")

        def prepare_folder() -> None:
            check_writable_root(run_dir)
            manager.remove_partial_files()
            dump_config(cfg, run_dir / "config.yaml")
            remember_plugins(cfg.plugins)  # allowed by the rule or by --trust-plugins: the next resume needs no flag

        _main_only(group, "preparing the run folder", prepare_folder)
        notes = run.open(run_dir, recording_id=state.get("recording_id") if state is not None else None,
                         resume_from=run.pbt.iteration) + run.pending_warnings
        _write_world(run)
        # logged on the first iteration this segment trains (readback drops rows an earlier segment
        # wrote at or after a later segment's first iteration)
        for note in notes:
            run._event(run.pbt.iteration + 1, run.pbt.env_steps, note, level="WARN")
        run._event(run.pbt.iteration + 1, run.pbt.env_steps, f"resumed from the checkpoint of iteration {run.pbt.iteration}")
        if on_start is not None and run.is_main:
            on_start(run_dir)
        return _finish(group, run.run())


def _check_compatible(cfg: RunConfig, saved: dict) -> None:
    """Raises naming every population-defining key where the checkpoint's config differs."""
    live = config_to_dict(cfg)
    defaults = config_to_dict(RunConfig(algorithm=cfg.algorithm))
    diffs = []
    for section in ("algorithm", "population", "env", cfg.algorithm):
        a, b = saved.get(section), live.get(section)
        if isinstance(a, dict) and isinstance(defaults.get(section), dict):
            # a key added since the checkpoint was written had its default then
            a = {**{k: v for k, v in defaults[section].items() if k not in a}, **a}
        if a != b:
            if isinstance(a, dict) and isinstance(b, dict):
                diffs += [f"{section}.{k}: checkpoint {a.get(k)!r} vs run {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
            else:
                diffs.append(f"{section}: checkpoint {a!r} vs run {b!r}")
    if diffs:
        raise CheckpointError("checkpoint is from an incompatible run: " + "; ".join(diffs))
