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
    load_config,
)
from pbrl_torchrl.recipes.hooks import LoopHook, RolloutViewHook, base_env
from pbrl_torchrl.recipes.memory import check_env_memory, check_population_memory
from pbrl_torchrl.recipes.rng import rng_state, set_rng_state
from pbrl_torchrl.recipes.run_dir import RunLock, check_writable_root, claim_run_dir

CHECKPOINT_FORMAT = "pbrl_torchrl.run.v1"
RESUMABLE_KEYS = ("train.total_env_steps", "train.progress", "train.checkpoint_every", "train.keep_checkpoints",
                  "train.log_flush_every", "train.threads", "train.rollout_view", "train.view_every", "train.view_steps")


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
    checkpoints)."""

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        n, k = cfg.population.size, cfg.env.envs_per_member
        check_env_memory(cfg)
        self.env = build_env(cfg)
        check_population_memory(cfg, *env_dims(self.env))
        self.algo = build_algorithm(cfg, self.env)
        self.logger: RunLog | None = None
        self.pbt = PopulationTrainer(
            self.algo, self.algo.space, build_mutation(cfg.population),
            n_start=cfg.population.n_start, n_evo=cfg.population.n_evo, quantile=cfg.population.quantile,
            seed=cfg.seed, enabled=cfg.population.evolve, on_event=self._event,
            fitness_window=cfg.population.fitness.window, fitness_size=cfg.population.fitness.last,
        )
        self.frames_per_member = k * cfg.horizon
        self.total_iterations = math.ceil(cfg.train.total_env_steps / self.frames_per_member)
        self.timings = _Timings()
        self._rng_to_restore = None
        self.num_members = n
        self.pending_warnings: list[str] = []  # found before the log is open; logged once it is
        # between iterations, after the checkpoint: what the loop does that is not the algorithm
        self.hooks: list[LoopHook] = [RolloutViewHook(cfg.train.view_every, cfg.train.view_steps)] if cfg.train.rollout_view else []

    def open(self, run_dir: Path, recording_id: str | None = None, resume_from: int | None = None) -> list[str]:
        """Attaches the run folder: the logger chosen by ``train.logger`` and the checkpoints.
        Returns the logger's notes about files it repaired (a resumed run)."""
        self.run_dir = run_dir
        self.logger, notes = open_run_log(self.cfg.train.logger, run_dir, self.num_members, flush_every=self.cfg.train.log_flush_every,
                                          resume_from=resume_from, recording_id=recording_id)
        self.checkpoints = CheckpointManager(run_dir / "checkpoints", keep_last=self.cfg.train.keep_checkpoints)
        return notes

    def _event(self, iteration: int, env_steps: int, text: str, level: str = "INFO") -> None:
        self.logger.log_event(iteration, env_steps, text, level=level)

    # state
    def state(self) -> dict:
        env = base_env(self.env)
        return {
            "format": CHECKPOINT_FORMAT,
            "algorithm_name": self.cfg.algorithm,
            "config": config_to_dict(self.cfg),
            "recording_id": self.logger.recording_id,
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
        env = base_env(self.env)
        if state.get("env") is not None and hasattr(env, "load_env_state"):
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
            self.logger.sync()
            return self.checkpoints.save(self.state(), iteration=self.pbt.iteration, env_steps=self.pbt.env_steps)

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
        progress = self._progress_bar() if cfg.train.progress and remaining > 0 else None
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
                self._log(batch, metrics, elapsed_before + (time.perf_counter() - start))
                if progress is not None:
                    self._update_progress(progress, time.perf_counter() - last)
            last = time.perf_counter()
            if cfg.train.checkpoint_every and pbt.iteration % cfg.train.checkpoint_every == 0:
                self.save_checkpoint()
            for hook in self.hooks:
                hook.after_iteration(self)
        collector.shutdown()
        if progress is not None:
            progress.close()
        listed = self.checkpoints.entries()
        if not listed or listed[-1]["iteration"] != pbt.iteration:
            self.save_checkpoint()
        if remaining > 0:  # a segment that trained; a resume of a finished run adds nothing
            for hook in self.hooks:
                hook.at_end(self)
        self.logger.close(compact=True)  # merges the run's small chunks: several times smaller on disk
        pbt.lineage.write_jsonl(self.run_dir / "lineage.jsonl")
        return self._summary()

    def _progress_bar(self):
        from tqdm.auto import tqdm

        # one rate, labelled, in the postfix: tqdm's own rate would be a second (per-member) one
        return tqdm(total=self.total_iterations * self.frames_per_member, initial=self.pbt.env_steps, mininterval=2.0,
                    desc=f"{self.run_dir.name} (env steps per member)",
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}{postfix}]")

    def _update_progress(self, progress, seconds: float) -> None:
        fitness = self.pbt.fitness.fitness()
        finite = fitness[torch.isfinite(fitness)]
        progress.update(self.frames_per_member)
        progress.set_postfix_str(
            f"population {self.num_members * self.frames_per_member / max(seconds, 1e-9):.0f} env steps/s, "
            + (f"fitness best {float(finite.max()):.1f} mean {float(finite.mean()):.1f}" if finite.numel() else "no finished episode yet")
            + f", evolutions {self.pbt.num_evolutions}", refresh=False)

    def _report_failures(self, failed_before: torch.Tensor, collector) -> None:
        algo, pbt = self.algo, self.pbt
        for member in torch.nonzero(algo.failed & ~failed_before).flatten().tolist():
            self.logger.log_event(pbt.iteration + 1, pbt.env_steps, f"member {member} failed: non-finite loss, gradient or "
                                  "parameters; its updates stop and the next evolution replaces it", level="WARN")
        if bool(algo.failed.all()):
            collector.shutdown()
            self.logger.close()
            latest = self.checkpoints.entries()
            where = self.checkpoints.directory / latest[-1]["file"] if latest else "none (no checkpoint was written yet)"
            raise PopulationFailedError(
                f"every member of the population failed (non-finite loss, gradient or parameters) by iteration "
                f"{pbt.iteration + 1}; nothing was saved after the failure; the last good checkpoint is {where}"
            )

    def _log(self, batch, metrics, elapsed: float) -> None:
        algo, pbt, n = self.algo, self.pbt, self.num_members
        episode_return, episode_length = episode_stats(batch, n)
        fitness = pbt.fitness.fitness()
        self.logger.log_member_scalars(pbt.iteration, pbt.env_steps, {
            "episode_return": episode_return,
            "episode_length": episode_length,
            "fitness": fitness,
            **{key: metrics[key] for key in metrics.keys()},
            **env_metrics(batch, n),
            **{f"hp/{key}": algo.hyperparameters[key] for key in algo.space.names},
        })
        finite = fitness[torch.isfinite(fitness)]
        self.logger.log_population_scalars(pbt.iteration, pbt.env_steps, {
            "env_steps_per_s": n * pbt.env_steps / max(elapsed, 1e-9),
            "best_fitness": float(finite.max()) if finite.numel() else float("nan"),
            "mean_fitness": float(finite.mean()) if finite.numel() else float("nan"),
            **{f"time_fraction/{key}": value / max(elapsed, 1e-9) for key, value in self.timings.items()},
        })

    def _summary(self) -> RunSummary:
        algo, pbt, n = self.algo, self.pbt, self.num_members
        wall = sum(self.timings.values())
        fitness = pbt.fitness.fitness()
        best = int(torch.nan_to_num(fitness, nan=float("-inf")).argmax())
        summary = RunSummary(
            run_dir=self.run_dir,
            env_steps_per_member=pbt.env_steps,
            iterations=pbt.iteration,
            fitness=[float(f) for f in fitness],
            best_member=best,
            best_hyperparameters={key: float(algo.hyperparameters[key][best]) for key in algo.space.names},
            evolutions=pbt.num_evolutions,
            wall_time_s=wall,
            env_steps_per_s=n * pbt.env_steps / max(wall, 1e-9),
            time_split={key: value / max(wall, 1e-9) for key, value in self.timings.items()},
            logger=self.cfg.train.logger,
        )
        from pbrl_torchrl.atomic import write_text_atomic

        write_text_atomic(self.run_dir / "summary.json", json.dumps({**summary.__dict__, "run_dir": str(self.run_dir)}, indent=2))
        return summary


def prepare_process(cfg: RunConfig) -> None:
    """Process-wide settings of a run: checks the device, sets torch's threads, seeds the RNGs."""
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
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)


def train(cfg: RunConfig, *, run_dir: Path | None = None, on_start=None) -> RunSummary:
    """Trains the configured population to ``cfg.train.total_env_steps`` per member.

    The run folder (``<train.run_dir>/<name>``, or ``<name>-1``... if taken) is created only once
    the population is built; ``on_start(run_dir)`` is called then (the CLI says where the run goes)."""
    prepare_process(cfg)
    check_writable_root(cfg.train.run_dir if run_dir is None else Path(run_dir).parent)
    run = _Run(cfg)
    if run_dir is not None:
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = RunLock(run_dir)
    else:
        run_dir, lock = claim_run_dir(cfg.train.run_dir, cfg.name)
    with lock:
        dump_config(cfg, run_dir / "config.yaml")
        run.open(run_dir)
        if on_start is not None:
            on_start(run_dir)
        return run.run()


class RunAlreadyComplete(Exception):
    """``resume`` found the run at its budget already; ``summary`` is what it reported then."""

    def __init__(self, run_dir: Path, env_steps: int, total: int) -> None:
        super().__init__(f"{run_dir} is already complete ({env_steps} env steps per member of train.total_env_steps="
                         f"{total}); nothing was written. To train longer: pbrl train --resume {run_dir} "
                         f"train.total_env_steps=<more>")
        self.run_dir, self.env_steps, self.total = run_dir, env_steps, total


def resume(run_dir: str | Path, overrides: list[str] | None = None, *, on_start=None) -> RunSummary:
    """Continues ``run_dir`` from its newest verified checkpoint.

    Only ``train.*`` run-length and logging keys may be overridden (e.g. a larger
    ``train.total_env_steps``); everything that defines the population comes from the run itself.
    A run already at its budget raises :class:`RunAlreadyComplete` and writes nothing.
    """
    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise CheckpointError(f"{run_dir} is not a run directory (no config.yaml)")
    for item in overrides or []:
        key = item.split("=", 1)[0].strip()
        if key not in RESUMABLE_KEYS:
            raise ConfigError(f"cannot change {key!r} when resuming; allowed: {', '.join(RESUMABLE_KEYS)}")
    cfg = load_config(run_dir / "config.yaml", overrides)
    with RunLock(run_dir):
        manager = CheckpointManager(run_dir / "checkpoints", keep_last=cfg.train.keep_checkpoints)
        if manager.entries():
            _, state = manager.load_latest()
        elif any(manager.directory.glob("ckpt-*.pt")):  # files but no manifest: never guess, never delete
            raise CheckpointError(f"no checkpoint in {manager.directory} is listed (missing or empty {manager.manifest_path.name}), "
                                  "but checkpoint files are there; restore the manifest or start a new run")
        else:  # killed before its first checkpoint: nothing was learned yet, so start it over in place
            state = None
        prepare_process(cfg)
        run = _Run(cfg)
        if state is not None:
            run.load(state)  # checks the whole checkpoint against this run before anything is written
            if run.pbt.iteration >= run.total_iterations and (run_dir / "summary.json").is_file():
                raise RunAlreadyComplete(run_dir, run.pbt.env_steps, cfg.train.total_env_steps)
        else:
            run.pending_warnings.append("no checkpoint had been written: the run starts over from iteration 1")
        check_writable_root(run_dir)
        manager.remove_partial_files()
        notes = run.open(run_dir, recording_id=state.get("recording_id") if state is not None else None,
                         resume_from=run.pbt.iteration) + run.pending_warnings
        # logged on the first iteration this segment trains (readback drops rows an earlier segment
        # wrote at or after a later segment's first iteration)
        for note in notes:
            run.logger.log_event(run.pbt.iteration + 1, run.pbt.env_steps, note, level="WARN")
        run.logger.log_event(run.pbt.iteration + 1, run.pbt.env_steps, f"resumed from the checkpoint of iteration {run.pbt.iteration}")
        dump_config(cfg, run_dir / "config.yaml")
        if on_start is not None:
            on_start(run_dir)
        return run.run()


def _check_compatible(cfg: RunConfig, saved: dict) -> None:
    """Raises naming every population-defining key where the checkpoint's config differs."""
    live = config_to_dict(cfg)
    diffs = []
    for section in ("algorithm", "population", "env", cfg.algorithm):
        a, b = saved.get(section), live.get(section)
        if a != b:
            if isinstance(a, dict) and isinstance(b, dict):
                diffs += [f"{section}.{k}: checkpoint {a.get(k)!r} vs run {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
            else:
                diffs.append(f"{section}: checkpoint {a!r} vs run {b!r}")
    if diffs:
        raise CheckpointError("checkpoint is from an incompatible run: " + "; ".join(diffs))
