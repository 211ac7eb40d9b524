"""Torch intra-op threads for a small-network run: wall time of the same short `pbrl train` with 1
and with 2 threads, interleaved, optionally with another process busy on one core (`--load`).

    python benchmarks/bench_threads.py --rounds 2 --load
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


def one_run(threads: int, steps: int, recipe: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "pbrl_torchrl.cli", "train", recipe, f"train.total_env_steps={steps}",
                        f"train.threads={threads}", f"train.run_dir={tmp}", "train.progress=false"],
                       check=True, capture_output=True)
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=30720)
    parser.add_argument("--recipe", default="ppo/pendulum")
    parser.add_argument("--load", action="store_true", help="keep one core busy with another process meanwhile")
    args = parser.parse_args()
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.load else None
    try:
        times: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(args.rounds):
            for threads in (1, 2):
                times[threads].append(one_run(threads, args.steps, args.recipe))
    finally:
        if hog is not None:
            hog.kill()
    load = os.getloadavg()[0]
    print(f"{args.recipe}, {args.steps} env steps per member, {'one core busy with another process' if args.load else 'idle machine'}; "
          f"{os.cpu_count()} CPUs ({platform.machine()}), load {load:.2f} at the end, {time.strftime('%Y-%m-%d %H:%M')}")
    print("| threads | wall time per run (s, median) | runs |")
    print("|---:|---:|---|")
    for threads, values in times.items():
        print(f"| {threads} | {statistics.median(values):.1f} | {', '.join(f'{v:.1f}' for v in values)} |")
    print(f"2 threads / 1 thread: {statistics.median(times[2]) / statistics.median(times[1]):.2f}x the wall time")


if __name__ == "__main__":
    main()
