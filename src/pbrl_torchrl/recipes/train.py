"""The PBRL training loop: collect -> update every member -> PBT step -> log -> checkpoint.

Readable top to bottom on purpose (CleanRL-style); every building block it calls is importable
on its own for a custom loop. ``train(cfg)`` starts a run; ``resume(run_dir)`` continues one from
its newest verified checkpoint.
"""

from __future__ import annotations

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
from pbrl_torchrl.logging import RunLogger
from pbrl_torchrl.logging.readback import segment_paths
from pbrl_torchrl.logging.rerun_logger import next_segment_path, rollout_paths
from pbrl_torchrl.population import PopulationTrainer, as_member_major
from pbrl_torchrl.recipes.algorithms import build_algorithm
from pbrl_torchrl.recipes.builders import build_env, build_mutation, env_kwargs
from pbrl_torchrl.recipes.config import ConfigError, RunConfig, config_to_dict, dump_config, load_config

CHECKPOINT_FORMAT = "pbrl_torchrl.run.v1"
RESUMABLE_KEYS = ("train.total_env_steps", "train.progress", "train.checkpoint_every", "train.keep_checkpoints",
                  "train.log_flush_every", "train.threads", "train.rollout_view", "train.view_every", "train.view_steps")


class PopulationFailedError(RuntimeError):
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

    def describe(self) -> str:
        hp = ", ".join(f"{k}={v:.4g}" for k, v in self.best_hyperparameters.items())
        split = ", ".join(f"{k} {100 * v:.1f}%" for k, v in self.time_split.items())
        return (
            f"done: {self.iterations} iterations, {self.env_steps_per_member} env steps per member, "
            f"{self.evolutions} evolutions, {self.env_steps_per_s:.0f} env steps/s ({split})\n"
            f"best member {self.best_member}: fitness {self.fitness[self.best_member]:.4g}; {hp}\n"
            f"files in {self.run_dir}: run.rrd (open with `rerun {self.run_dir}/run*.rrd`), "
            f"checkpoints/, lineage.jsonl, config.yaml, summary.json"
        )


def unique_run_dir(root: str | Path, name: str) -> Path:
    """``root/name``, or ``root/name-1``, ``-2``... so an earlier run is never overwritten."""
    root = Path(root)
    candidate, i = root / name, 0
    while candidate.exists() and any(candidate.iterdir()):
        i += 1
        candidate = root / f"{name}-{i}"
    candidate.mkdir(parents=True, exist_ok=True)
    return candidate


def _env_metrics(batch, n: int) -> dict[str, torch.Tensor]:
    """Per-member batch means of every env-provided ``("next", "reward_terms" | "info", name)``
    entry (e.g. a task's named reward terms, the quadruped's terrain level), for logging; for
    ``info`` entries also ``episode_end/<name>``: the mean over the episodes that ended in the
    batch (NaN if none), e.g. Franka's success rate or Shadow Hand's consecutive successes."""
    data = as_member_major(batch, n)
    out = {}
    done = data.get(("next", "done")).reshape(n, -1)
    count = done.sum(1)
    for group in ("reward_terms", "info"):
        sub = data.get(("next", group), None)
        if sub is None:
            continue
        for name, value in sub.items():
            if isinstance(value, torch.Tensor) and (value.is_floating_point() or value.dtype == torch.bool):
                value = value.reshape(n, -1).float()
                out[f"{group}/{name}"] = value.mean(1)
                if group == "info" and value.shape == done.shape:
                    end = (value * done).sum(1) / count.clamp_min(1)
                    out[f"episode_end/{name}"] = torch.where(count > 0, end, torch.full_like(end, float("nan")))
    return out


def _episode_stats(batch, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean return and length of the episodes each member finished in ``batch`` (NaN if none)."""
    data = as_member_major(batch, n)
    done = data.get(("next", "done")).reshape(n, -1)
    ret = data.get(("next", "episode_reward")).reshape(n, -1)
    length = data.get(("next", "step_count"), None)
    length = torch.full_like(ret, float("nan")) if length is None else length.reshape(n, -1).to(ret.dtype)
    count = done.sum(1)
    nan = torch.tensor(float("nan"))
    mean_ret = torch.where(count > 0, (ret * done).sum(1) / count.clamp_min(1), nan)
    mean_len = torch.where(count > 0, (length * done).sum(1) / count.clamp_min(1), nan)
    return mean_ret, mean_len


# -- process-wide RNG state -------------------------------------------------------------------
def rng_state() -> dict:
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
        "python": random.getstate(),
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def _base_env(env):
    return getattr(env, "base_env", env)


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
class _Run:
    """Objects of one run and the loop over its iterations."""

    def __init__(self, cfg: RunConfig, run_dir: Path, recording_id: str | None = None) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        n, k = cfg.population.size, cfg.env.envs_per_member
        self.env = build_env(cfg)
        self.algo = build_algorithm(cfg, self.env)
        self.logger = RunLogger(next_segment_path(run_dir / "run.rrd"), num_members=n, recording_id=recording_id,
                                flush_every=cfg.train.log_flush_every)
        self.pbt = PopulationTrainer(
            self.algo, self.algo.space, build_mutation(cfg.population),
            n_start=cfg.population.n_start, n_evo=cfg.population.n_evo, quantile=cfg.population.quantile,
            seed=cfg.seed, enabled=cfg.population.evolve, on_event=self.logger.log_event,
        )
        self.checkpoints = CheckpointManager(run_dir / "checkpoints", keep_last=cfg.train.keep_checkpoints)
        self.frames_per_member = k * cfg.horizon
        self.total_iterations = math.ceil(cfg.train.total_env_steps / self.frames_per_member)
        self.timings = {"collect": 0.0, "update": 0.0, "pbt": 0.0, "logging": 0.0, "checkpoint": 0.0}

    # state
    def state(self) -> dict:
        env = _base_env(self.env)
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
        env = _base_env(self.env)
        if state.get("env") is not None and hasattr(env, "load_env_state"):
            env.load_env_state(state["env"])
            _load_transform_states(self.env, state.get("env_transforms") or {})
        else:
            self.logger.log_event(self.pbt.iteration + 1, self.pbt.env_steps, "resumed: this env cannot save its state, so every "
                                  "episode restarts (weights, optimizers and PBT state continue exactly)", level="WARN")
        self._rng_to_restore = state["rng"]

    def save_checkpoint(self) -> Path:
        start = time.perf_counter()
        path = self.checkpoints.save(self.state(), iteration=self.pbt.iteration, env_steps=self.pbt.env_steps)
        self.timings["checkpoint"] += time.perf_counter() - start
        return path

    # loop
    def run(self) -> RunSummary:
        cfg, algo, pbt, logger = self.cfg, self.algo, self.pbt, self.logger
        n = cfg.population.size
        remaining = self.total_iterations - pbt.iteration
        frames_per_batch = n * self.frames_per_member
        collector = Collector(
            self.env, algo.policy(), frames_per_batch=frames_per_batch, total_frames=frames_per_batch * max(remaining, 1),
            auto_register_policy_transforms=False,
        )
        if getattr(self, "_rng_to_restore", None) is not None:
            set_rng_state(self._rng_to_restore)  # after the collector's construction, before its first step
        progress = None
        if cfg.train.progress and remaining > 0:
            from tqdm.auto import tqdm

            progress = tqdm(total=self.total_iterations * self.frames_per_member, initial=pbt.env_steps, unit="step",
                            desc=f"{cfg.name} (per member)", mininterval=2.0)
        timings = self.timings
        start = last = time.perf_counter()
        elapsed_before = sum(timings.values())
        iterator = iter(collector) if remaining > 0 else iter(())
        for batch in iterator:
            now = time.perf_counter()
            timings["collect"] += now - last

            failed_before = algo.failed.clone() if hasattr(algo, "failed") else None
            metrics = algo.update(batch)
            t_update = time.perf_counter()
            timings["update"] += t_update - now
            if failed_before is not None:
                self._report_failures(failed_before, collector)

            pbt.step(batch)
            t_pbt = time.perf_counter()
            timings["pbt"] += t_pbt - t_update

            self._log(batch, metrics, elapsed_before + (t_pbt - start))
            if progress is not None:
                fitness = pbt.fitness.fitness()
                finite = fitness[torch.isfinite(fitness)]
                progress.update(self.frames_per_member)
                progress.set_postfix(
                    steps_per_s=f"{n * self.frames_per_member / max(t_pbt - last, 1e-9):.0f}",
                    best=f"{float(finite.max()) if finite.numel() else float('nan'):.1f}",
                    mean=f"{float(finite.mean()) if finite.numel() else float('nan'):.1f}",
                    evolutions=pbt.num_evolutions,
                )
            t_log = time.perf_counter()
            timings["logging"] += t_log - t_pbt
            if cfg.train.checkpoint_every and pbt.iteration % cfg.train.checkpoint_every == 0:
                self.save_checkpoint()
            if (cfg.train.rollout_view and cfg.train.view_every and pbt.iteration % cfg.train.view_every == 0
                    and pbt.iteration < self.total_iterations):
                self.log_rollout_view()
            last = time.perf_counter()
            if pbt.iteration >= self.total_iterations:
                break
        collector.shutdown()
        if progress is not None:
            progress.close()
        self.save_checkpoint()
        if cfg.train.rollout_view and remaining > 0:
            self.log_rollout_view()
        logger.close(compact=True)  # merges the run's small chunks: several times smaller on disk
        pbt.lineage.write_jsonl(self.run_dir / "lineage.jsonl")
        return self._summary()

    def log_rollout_view(self) -> None:
        """One episode of the current best member in a fresh single env of the task, drawn into the
        run's ``.rrd`` under ``rollout/it<iteration>`` (robot, objects, reward and info per step).

        A view never changes the run (the process RNGs are restored) and never stops it: a
        failure is logged as a WARN event and training goes on."""
        from pbrl_torchrl.deploy.export import member_module
        from pbrl_torchrl.envs import make_env
        from pbrl_torchrl.logging.rollout import log_rollout, supports_rollout_view

        if not self.logger.enabled or not supports_rollout_view(_base_env(self.env)):
            return
        start = time.perf_counter()
        fitness = torch.nan_to_num(self.pbt.fitness.fitness(), nan=float("-inf"))
        best = int(fitness.argmax())
        it = self.pbt.iteration
        rng = rng_state()
        env = None
        try:
            env = make_env(self.cfg.env.name, num_envs=1, seed=self.cfg.seed + 1000 + it, **{**env_kwargs(self.cfg), "nthread": 1})
            summary = log_rollout(self.logger, member_module(self.algo, best), env, path=f"rollout/it{it}",
                                  steps=self.cfg.train.view_steps or None, iteration=it)
        except Exception as err:  # a view is a convenience: report it, keep training
            self.logger.log_event(it, self.pbt.env_steps, f"rollout view failed: {type(err).__name__}: {err}", level="WARN")
            return
        finally:
            set_rng_state(rng)
            if env is not None:
                env.close()
        self.logger.add_rollout(summary.path)
        info = ", ".join(f"{k} {v:.3g}" for k, v in summary.info.items())
        self.logger.log_event(it, self.pbt.env_steps, f"rollout view of member {best} ({summary.steps} steps, return "
                              f"{summary.episode_return:.4g}{', ' + info if info else ''}) in {summary.path}")
        self.timings["logging"] += time.perf_counter() - start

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
        algo, pbt, n = self.algo, self.pbt, self.cfg.population.size
        episode_return, episode_length = _episode_stats(batch, n)
        fitness = pbt.fitness.fitness()
        self.logger.log_member_scalars(pbt.iteration, pbt.env_steps, {
            "episode_return": episode_return,
            "episode_length": episode_length,
            "fitness": fitness,
            **{key: metrics[key] for key in metrics.keys()},
            **_env_metrics(batch, n),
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
        algo, pbt, n = self.algo, self.pbt, self.cfg.population.size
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
        )
        (self.run_dir / "summary.json").write_text(json.dumps({**summary.__dict__, "run_dir": str(self.run_dir)}, indent=2))
        return summary


def _prepare(cfg: RunConfig) -> None:
    cfg.validate()
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)


def train(cfg: RunConfig, *, run_dir: Path | None = None) -> RunSummary:
    """Trains the configured population to ``cfg.train.total_env_steps`` per member."""
    _prepare(cfg)
    run_dir = Path(run_dir) if run_dir is not None else unique_run_dir(cfg.train.run_dir, cfg.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, run_dir / "config.yaml")
    return _Run(cfg, run_dir).run()


def resume(run_dir: str | Path, overrides: list[str] | None = None) -> RunSummary:
    """Continues ``run_dir`` from its newest verified checkpoint.

    Only ``train.*`` run-length and logging keys may be overridden (e.g. a larger
    ``train.total_env_steps``); everything that defines the population comes from the run itself.
    """
    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise CheckpointError(f"{run_dir} is not a run directory (no config.yaml)")
    for item in overrides or []:
        key = item.split("=", 1)[0].strip()
        if key not in RESUMABLE_KEYS:
            raise ConfigError(f"cannot change {key!r} when resuming; allowed: {', '.join(RESUMABLE_KEYS)}")
    cfg = load_config(run_dir / "config.yaml", overrides)
    manager = CheckpointManager(run_dir / "checkpoints", keep_last=cfg.train.keep_checkpoints)
    manager.remove_partial_files()
    _, state = manager.load_latest()
    _prepare(cfg)
    run = _Run(cfg, run_dir, recording_id=state.get("recording_id"))
    run.load(state)
    for segment in segment_paths(run_dir / "run.rrd"):  # keep the earlier segments' views in the layout
        if segment != run.logger.path:
            for path in rollout_paths(segment):
                run.logger.add_rollout(path)
    # logged on the first iteration this segment trains (readback drops rows an earlier segment
    # wrote at or after a later segment's first iteration)
    run.logger.log_event(run.pbt.iteration + 1, run.pbt.env_steps, f"resumed from the checkpoint of iteration {run.pbt.iteration}")
    dump_config(cfg, run_dir / "config.yaml")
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
