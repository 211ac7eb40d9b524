"""Torch intra-op threads for a small-network run: wall time of the same short `pbrl train` with 1
and with 2 threads, interleaved, optionally with another process busy on one core (`--load`).

    python benchmarks/bench_threads.py --rounds 2 --load
    python benchmarks/bench_threads.py --rounds 1 --members 1 8 32 --steps 10240   # update vs collection, per size
The default of `train.threads` (0 = auto = 1 thread per process) comes from this measurement.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one_run(threads: int, steps: int, recipe: str, members: int | None = None) -> dict:
    """Wall time of one short run, and its collect / update seconds (the run's own timings)."""
    import json

    with tempfile.TemporaryDirectory() as tmp:
        extra = [f"population.size={members}"] if members else []
        start = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pbrl_torchrl.cli",
                "train",
                recipe,
                f"train.total_env_steps={steps}",
                f"train.threads={threads}",
                f"train.run_dir={tmp}",
                "train.progress=false",
                "train.rollout_view=false",
                "name=t",
                *extra,
            ],
            check=True,
            capture_output=True,
        )
        wall = time.perf_counter() - start
        summary = json.loads((Path(tmp) / "t" / "summary.json").read_text())
        split = {k: v * summary["wall_time_s"] for k, v in summary["time_split"].items()}
        return {"wall": wall, "collect": split["collect"], "update": split["update"]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=30720)
    parser.add_argument("--recipe", default="ppo/pendulum")
    parser.add_argument(
        "--members",
        type=int,
        nargs="*",
        default=[],
        help="population sizes to measure (default: the recipe's); e.g. --members 1 8 32",
    )
    parser.add_argument("--load", action="store_true", help="keep one core busy with another process meanwhile")
    args = parser.parse_args()
    sizes = args.members or [None]
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.load else None
    try:
        runs: dict[tuple, list[dict]] = {(n, t): [] for n in sizes for t in (1, 2)}
        for _ in range(args.rounds):  # interleaved: a burst of load hits both thread counts alike
            for n in sizes:
                for threads in (1, 2):
                    runs[n, threads].append(one_run(threads, args.steps, args.recipe, n))
    finally:
        if hog is not None:
            hog.kill()
    load = os.getloadavg()[0]
    print(
        f"{args.recipe}, {args.steps} env steps per member, {'one core busy with another process' if args.load else 'idle machine'}; "
        f"{os.cpu_count()} CPUs ({platform.machine()}), load {load:.2f} at the end, {time.strftime('%Y-%m-%d %H:%M')}"
    )
    print("| members | threads | wall per run (s) | collect (s) | update (s) | 2 threads / 1: wall, collect, update |")
    print("|---:|---:|---:|---:|---:|---|")
    for n in sizes:
        med = {
            t: {k: statistics.median(r[k] for r in runs[n, t]) for k in ("wall", "collect", "update")} for t in (1, 2)
        }
        for t in (1, 2):
            ratio = "" if t == 1 else ", ".join(f"{med[2][k] / med[1][k]:.2f}x" for k in ("wall", "collect", "update"))
            print(
                f"| {n or 'recipe'} | {t} | {med[t]['wall']:.1f} | {med[t]['collect']:.1f} | {med[t]['update']:.1f} | {ratio} |"
            )


if __name__ == "__main__":
    main()
