"""Per-iteration cost of RerunRunLog.log_member_scalars (not a test; run by hand).

    .venv/bin/python benchmarks/bench_logging_cost.py [iterations] [flush_every]

16 members x 15 metrics per iteration (torch CPU tensors, one metric half NaN),
plus 4 population scalars; reports the mean cost per iteration including the
amortized flushes.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np
import torch

from pbrl_torchrl.logging import RerunRunLog, read_member_scalars

N, M = 16, 15
NAMES = [
    "episode_return", "loss_objective", "loss_critic", "loss_entropy", "kl", "lr", "entropy",
    "clip_fraction", "value_mean", "grad_norm", "hp/entropy_coeff", "hp/clip_epsilon", "hp/gamma",
    "hp/lambda", "fitness",
]  # fmt: skip


def run(iters: int, flush_every: int) -> None:
    data = torch.randn(iters, M, N)
    data[:, 0][torch.rand(iters, N) < 0.5] = float("nan")  # sparse episode returns
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "bench.rrd")
        lg = RerunRunLog(path, N, flush_every=flush_every)
        per = np.empty(iters)
        t0 = time.perf_counter()
        for it in range(iters):
            s = time.perf_counter()
            row = data[it]
            lg.log_member_scalars(it, it * 4096, {k: row[j] for j, k in enumerate(NAMES)})
            lg.log_population_scalars(it, it * 4096, {"best": 1.0, "mean": 0.5, "fps": 1e4, "t_train": 0.3})
            per[it] = time.perf_counter() - s
        total = time.perf_counter() - t0
        s = time.perf_counter()
        lg.close()
        t_close = time.perf_counter() - s
        size = os.path.getsize(path)
        s = time.perf_counter()
        rows = len(read_member_scalars(path))
        t_read = time.perf_counter() - s
    per *= 1e3
    print(
        f"RerunRunLog: {total / iters * 1e3:.3f} ms/iteration (incl. amortized flush) | "
        f"median call {np.median(per):.3f} ms, flush call max {per.max():.1f} ms | close {t_close * 1e3:.0f} ms | "
        f"file {size / 1e6:.1f} MB ({size / iters / 1e3:.1f} kB/it) | read {rows} rows in {t_read:.2f} s"
    )


if __name__ == "__main__":
    iters = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    flush_every = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    torch.set_num_threads(1)
    print(f"{N} members x {M} metrics, {iters} iterations, flush_every={flush_every}")
    run(iters, flush_every)
