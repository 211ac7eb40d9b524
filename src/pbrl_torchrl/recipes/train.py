"""The PBRL training loop: collect -> update every member -> PBT step -> log.

Readable top to bottom on purpose (CleanRL-style); every building block it calls is importable
on its own for a custom loop.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torchrl.collectors import Collector

from pbrl_torchrl.checkpoint import save_atomic, to_plain
from pbrl_torchrl.logging import RunLogger
from pbrl_torchrl.population import PopulationTrainer, as_member_major
from pbrl_torchrl.recipes.algorithms import build_algorithm
from pbrl_torchrl.recipes.builders import build_env, build_mutation
from pbrl_torchrl.recipes.config import RunConfig, config_to_dict, dump_config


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
            f"files in {self.run_dir}: run.rrd (open with `rerun {self.run_dir / 'run.rrd'}`), "
            f"checkpoint.pt, lineage.jsonl, config.yaml, summary.json"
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


def train(cfg: RunConfig, *, run_dir: Path | None = None) -> RunSummary:
    """Trains the configured population to ``cfg.train.total_env_steps`` per member."""
    cfg.validate()
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    torch.manual_seed(cfg.seed)
    n, k, horizon = cfg.population.size, cfg.env.envs_per_member, cfg.horizon

    env = build_env(cfg)
    algo = build_algorithm(cfg, env)
    space = algo.space
    run_dir = run_dir or unique_run_dir(cfg.train.run_dir, cfg.name)
    dump_config(cfg, run_dir / "config.yaml")
    logger = RunLogger(run_dir / "run.rrd", num_members=n, flush_every=cfg.train.log_flush_every)
    pbt = PopulationTrainer(
        algo, space, build_mutation(cfg.population),
        n_start=cfg.population.n_start, n_evo=cfg.population.n_evo, quantile=cfg.population.quantile,
        seed=cfg.seed, enabled=cfg.population.evolve, on_event=logger.log_event,
    )
    frames_per_batch = n * k * horizon
    iterations = math.ceil(cfg.train.total_env_steps / (k * horizon))
    collector = Collector(
        env, algo.policy(), frames_per_batch=frames_per_batch, total_frames=frames_per_batch * iterations,
        auto_register_policy_transforms=False,
    )

    progress = None
    if cfg.train.progress:
        from tqdm.auto import tqdm

        progress = tqdm(total=iterations * k * horizon, unit="step", desc=f"{cfg.name} (per member)", mininterval=2.0)
    timings = {"collect": 0.0, "update": 0.0, "pbt": 0.0, "logging": 0.0}
    start = last = time.perf_counter()
    for batch in collector:
        now = time.perf_counter()
        timings["collect"] += now - last

        failed_before = algo.failed.clone() if hasattr(algo, "failed") else None
        metrics = algo.update(batch)
        t_update = time.perf_counter()
        if failed_before is not None:
            for member in torch.nonzero(algo.failed & ~failed_before).flatten().tolist():
                logger.log_event(pbt.iteration + 1, pbt.env_steps, f"member {member} failed: non-finite loss, gradient "
                                 "or parameters; its updates stop and the next evolution replaces it", level="WARN")
            if bool(algo.failed.all()):
                collector.shutdown()
                logger.close()
                raise PopulationFailedError(
                    f"every member of the population failed (non-finite loss, gradient or parameters) by iteration "
                    f"{pbt.iteration + 1}; nothing was saved after the failure, the last good checkpoint is "
                    f"{run_dir / 'checkpoint.pt'}"
                )
        timings["update"] += t_update - now

        pbt.step(batch)
        t_pbt = time.perf_counter()
        timings["pbt"] += t_pbt - t_update

        episode_return, episode_length = _episode_stats(batch, n)
        member_metrics = {
            "episode_return": episode_return,
            "episode_length": episode_length,
            "fitness": pbt.fitness.fitness(),
            **{key: metrics[key] for key in metrics.keys()},
            **{f"hp/{key}": algo.hyperparameters[key] for key in space.names},
        }
        logger.log_member_scalars(pbt.iteration, pbt.env_steps, member_metrics)
        elapsed = time.perf_counter() - start
        fitness = pbt.fitness.fitness()
        finite = fitness[torch.isfinite(fitness)]
        logger.log_population_scalars(
            pbt.iteration, pbt.env_steps,
            {
                "env_steps_per_s": n * pbt.env_steps / elapsed,
                "best_fitness": float(finite.max()) if finite.numel() else float("nan"),
                "mean_fitness": float(finite.mean()) if finite.numel() else float("nan"),
                **{f"time_fraction/{key}": value / elapsed for key, value in timings.items()},
            },
        )
        if cfg.train.checkpoint_every and pbt.iteration % cfg.train.checkpoint_every == 0:
            save_atomic(run_state(algo, pbt, cfg), run_dir / "checkpoint.pt")
        if progress is not None:
            progress.update(k * horizon)
            progress.set_postfix(
                steps_per_s=f"{n * pbt.env_steps / elapsed:.0f}",
                best=f"{float(finite.max()) if finite.numel() else float('nan'):.1f}",
                mean=f"{float(finite.mean()) if finite.numel() else float('nan'):.1f}",
                evolutions=pbt.num_evolutions,
            )
        last = time.perf_counter()
        timings["logging"] += last - t_pbt
    collector.shutdown()
    if progress is not None:
        progress.close()
    logger.close()

    wall = time.perf_counter() - start
    save_atomic(run_state(algo, pbt, cfg), run_dir / "checkpoint.pt")
    pbt.lineage.write_jsonl(run_dir / "lineage.jsonl")
    fitness = pbt.fitness.fitness()
    best = int(torch.nan_to_num(fitness, nan=float("-inf")).argmax())
    summary = RunSummary(
        run_dir=run_dir,
        env_steps_per_member=pbt.env_steps,
        iterations=pbt.iteration,
        fitness=[float(f) for f in fitness],
        best_member=best,
        best_hyperparameters={key: float(algo.hyperparameters[key][best]) for key in space.names},
        evolutions=pbt.num_evolutions,
        wall_time_s=wall,
        env_steps_per_s=n * pbt.env_steps / wall,
        time_split={key: value / wall for key, value in timings.items()},
    )
    (run_dir / "summary.json").write_text(json.dumps({**summary.__dict__, "run_dir": str(run_dir)}, indent=2))
    return summary


def run_state(algo, pbt: PopulationTrainer, cfg: RunConfig) -> dict:
    """Everything needed to inspect or reload the population (plain tensors, ``weights_only``-safe)."""
    return {
        "format": f"pbrl_torchrl.{cfg.algorithm}.v1",
        "config": config_to_dict(cfg),
        "algorithm": algo.state_dict(),
        "pbt": to_plain(pbt.state_dict()),
    }
