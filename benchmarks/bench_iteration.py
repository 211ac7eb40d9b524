"""Iteration time of PBRL-PPO for several population sizes at fixed envs per member, with the split
between collection, update, PBT (evolution) and logging, and the PBT + logging overhead fraction.

    python benchmarks/bench_iteration.py --env gym:Pendulum-v1 --members 1 4 8 16 --iterations 6
    python benchmarks/bench_iteration.py --env halfcheetah --members 1 2 4 8 16 32   # the scaling curve
After the table it prints the log-log slope of iteration time against n (0: free members, 1: no
gain from batching) and the simulation-only rate at the largest n (what caps frames/s).
Evolution is forced every iteration (n_start=0, n_evo=1 step) so its cost is measured at its worst.
"""

from __future__ import annotations

import argparse
import tempfile
import warnings

warnings.filterwarnings("ignore")


def _time_simulation() -> list[float]:
    """Accumulates the wall time spent inside env steps/resets (the simulation share of collection)."""
    import time

    total = [0.0]
    for name in ("_step", "_reset"):
        for cls in _env_classes():
            original = getattr(cls, name)

            def timed(self, *a, _original=original, **k):
                start = time.perf_counter()
                try:
                    return _original(self, *a, **k)
                finally:
                    total[0] += time.perf_counter() - start

            setattr(cls, name, timed)
    return total


def _env_classes():
    from torchrl.envs import GymWrapper

    from pbrl_torchrl.envs.engine import MujocoBatchEnv

    return [GymWrapper, MujocoBatchEnv]


def main() -> None:
    import torch

    from pbrl_torchrl.recipes.config import load_config
    from pbrl_torchrl.recipes.train import train

    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="gym:Pendulum-v1")
    parser.add_argument("--members", type=int, nargs="+", default=[1, 4, 8, 16])
    parser.add_argument("--envs-per-member", type=int, default=16)
    parser.add_argument("--horizon", type=int, default=64)
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--hidden", default="[64,64]")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--reward-scale", type=float, default=1.0)
    args = parser.parse_args()
    sim_time = _time_simulation()
    print(
        f"env {args.env}, {args.envs_per_member} envs/member, horizon {args.horizon}, hidden {args.hidden}, "
        f"4 epochs, minibatch {args.envs_per_member * args.horizon // 4}/member, torch threads {args.threads}\n"
    )
    print(
        "| members | iteration (s) | env frames/s (all members) | collect: simulation | collect: policy + TorchRL | update | PBT (evolve every iteration) | logging | PBT + logging |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for n in args.members:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = load_config(
                None,
                [
                    f"env.name={args.env}",
                    f"env.envs_per_member={args.envs_per_member}",
                    f"population.size={n}",
                    "population.n_start=0",
                    "population.n_evo=1",
                    f"ppo.horizon={args.horizon}",
                    f"ppo.hidden={args.hidden}",
                    f"ppo.minibatch_size={args.envs_per_member * args.horizon // 4}",
                    "ppo.epochs=4",
                    f"ppo.reward_scale={args.reward_scale}",
                    f"train.total_env_steps={args.iterations * args.envs_per_member * args.horizon}",
                    f"train.run_dir={tmp}",
                    "train.progress=false",
                    "train.checkpoint_every=0",
                    "train.rollout_view=false",
                    f"train.threads={args.threads}",
                    "name=bench",
                ],
            )
            sim_time[0] = 0.0
            s = train(cfg)
        t = s.time_split
        it = s.wall_time_s / s.iterations
        sim = sim_time[0] / s.wall_time_s
        print(
            f"| {n} | {it:.3f} | {s.env_steps_per_s:.0f} | {100 * sim:.1f}% | {100 * (t['collect'] - sim):.1f}% | {100 * t['update']:.1f}% | "
            f"{100 * t['pbt']:.2f}% | {100 * t['logging']:.2f}% | {100 * (t['pbt'] + t['logging']):.2f}% |"
        )
        rows.append(
            (n, it, s.env_steps_per_s, s.env_steps_per_s * s.wall_time_s / sim_time[0])
        )  # last: frames / simulation seconds
        torch.set_num_threads(args.threads)
    if len(rows) > 1:
        import numpy as np

        ns, its = np.log([r[0] for r in rows]), np.log([r[1] for r in rows])
        slope = np.polyfit(ns, its, 1)[0]
        n, _, fps, sim_fps = rows[-1]
        print(
            f"\nlog-log slope of iteration time vs members: {slope:.2f}; at n = {n}: {fps:.0f} frames/s overall, "
            f"simulation alone would give {sim_fps:.0f} frames/s"
        )


if __name__ == "__main__":
    main()
