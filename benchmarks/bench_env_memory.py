"""Resident memory per env of each env family, for the memory estimate of recipes/memory.py:
RSS growth from building `num_envs` envs and stepping them 3 times, over `num_envs`.

    python benchmarks/bench_env_memory.py gym:Pendulum-v1 256
    python benchmarks/bench_env_memory.py gym:HalfCheetah-v5 64
    python benchmarks/bench_env_memory.py humanoid 256
"""

from __future__ import annotations

import sys

import torch


def rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def main() -> None:
    from pbrl_torchrl.envs import make_env

    torch.set_num_threads(1)
    name, n = sys.argv[1], int(sys.argv[2])
    kwargs = {} if name.startswith(("gym:", "dmc:")) else {"action_mode": "unit"}
    make_env(name, num_envs=1, seed=0, **kwargs).rollout(3)  # imports and one-off allocations first
    before = rss()
    make_env(name, num_envs=n, seed=0, **kwargs).rollout(3)
    print(f"{name}: {(rss() - before) / n / 1024:.1f} KiB per env ({n} envs)")


if __name__ == "__main__":
    main()
