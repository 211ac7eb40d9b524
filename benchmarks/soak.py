"""Long-run sanity: a small population through many evolutions, checking that memory and file
handles stay flat and measuring how fast the .rrd and checkpoints grow.

    python benchmarks/soak.py --evolutions 200
Every iteration is one evolution (n_evo = the per-member steps of one iteration); a checkpoint is
written every 10 iterations.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def main() -> None:
    import numpy as np
    import torch

    import pbrl_torchrl.recipes.train as train_mod
    from pbrl_torchrl.recipes.config import load_config

    parser = argparse.ArgumentParser()
    parser.add_argument("--evolutions", type=int, default=200)
    parser.add_argument("--members", type=int, default=4)
    parser.add_argument("--env", default="gym:Pendulum-v1")
    args = parser.parse_args()
    torch.set_num_threads(1)
    envs, horizon = 4, 32
    samples: list[tuple[int, float, int, float]] = []
    original_log = train_mod._log

    def sampling_log(run, batch, metrics, elapsed):
        fitness = original_log(run, batch, metrics, elapsed)
        samples.append((run.pbt.iteration, rss_mb(), open_fds(), time.perf_counter()))
        return fitness

    train_mod._log = sampling_log
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(
            None,
            [
                f"env.name={args.env}",
                f"env.envs_per_member={envs}",
                f"population.size={args.members}",
                "population.n_start=0",
                f"population.n_evo={envs * horizon}",
                f"ppo.horizon={horizon}",
                "ppo.hidden=[32,32]",
                f"ppo.minibatch_size={envs * horizon}",
                "ppo.epochs=2",
                f"train.total_env_steps={args.evolutions * envs * horizon}",
                f"train.run_dir={tmp}",
                "train.progress=false",
                "train.checkpoint_every=10",
                "name=soak",
            ],
        )
        start = time.perf_counter()
        summary = train_mod.train(cfg)
        wall = time.perf_counter() - start
        run = Path(summary.run_dir)
        rrd = sum(p.stat().st_size for p in run.glob("run*.rrd"))
        ckpt = sum(p.stat().st_size for p in (run / "checkpoints").glob("*.pt"))
        one_ckpt = max(p.stat().st_size for p in (run / "checkpoints").glob("*.pt"))
    its = np.array([s[0] for s in samples], dtype=float)
    rss = np.array([s[1] for s in samples])
    fds = np.array([s[2] for s in samples])
    half = len(its) // 2  # fit the second half: the first iterations allocate caches
    slope = np.polyfit(its[half:], rss[half:], 1)[0] * 1024
    hours = wall / 3600
    print(
        f"{summary.evolutions} evolutions, {summary.iterations} iterations, {args.members} members, {wall:.0f} s, "
        f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB\n"
    )
    print("| measure | value |")
    print("|---|---|")
    print(f"| RSS at iteration {int(its[half])} / {int(its[-1])} | {rss[half]:.1f} MB / {rss[-1]:.1f} MB |")
    print(f"| RSS growth per iteration (linear fit, 2nd half) | {slope:.1f} KB |")
    print(f"| open file descriptors first / last / max | {fds[0]} / {fds[-1]} / {fds.max()} |")
    print(
        f"| .rrd size | {rrd / 2**20:.2f} MB ({rrd / summary.iterations / 1024:.1f} KB per iteration, {rrd / 2**20 / hours:.0f} MB per hour) |"
    )
    print(f"| checkpoints kept (3) | {ckpt / 2**20:.2f} MB ({one_ckpt / 1024:.0f} KB each) |")
    print(
        f"| checkpoint bytes written per hour (every 10 iterations) | {one_ckpt * summary.iterations / 10 / 2**20 / hours:.0f} MB |"
    )


if __name__ == "__main__":
    main()
