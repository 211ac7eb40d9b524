"""Iteration time of PBRL-PPO for several population sizes at fixed envs per member, with the split
between collection, update, PBT (evolution) and logging, and the PBT + logging overhead fraction.

    python benchmarks/bench_iteration.py --env gym:Pendulum-v1 --members 1 4 8 16 --iterations 6
Evolution is forced every iteration (n_start=0, n_evo=1 step) so its cost is measured at its worst.
"""

from __future__ import annotations

import argparse
import tempfile
import warnings

warnings.filterwarnings("ignore")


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
    args = parser.parse_args()
    print(f"env {args.env}, {args.envs_per_member} envs/member, horizon {args.horizon}, hidden {args.hidden}, "
          f"4 epochs, minibatch {args.envs_per_member * args.horizon // 4}/member, torch threads {args.threads}\n")
    print("| members | iteration (s) | env frames/s (all members) | collect | update | PBT (evolve every iteration) | logging | PBT + logging |")
    print("|---|---|---|---|---|---|---|---|")
    for n in args.members:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = load_config(None, [
                f"env.name={args.env}", f"env.envs_per_member={args.envs_per_member}", f"population.size={n}",
                "population.n_start=0", "population.n_evo=1", f"ppo.horizon={args.horizon}", f"ppo.hidden={args.hidden}",
                f"ppo.minibatch_size={args.envs_per_member * args.horizon // 4}", "ppo.epochs=4",
                f"train.total_env_steps={args.iterations * args.envs_per_member * args.horizon}", f"train.run_dir={tmp}",
                "train.progress=false", "train.checkpoint_every=0", f"train.threads={args.threads}", "name=bench",
            ])
            s = train(cfg)
        t = s.time_split
        it = s.wall_time_s / s.iterations
        print(f"| {n} | {it:.3f} | {s.env_steps_per_s:.0f} | {100 * t['collect']:.1f}% | {100 * t['update']:.1f}% | "
              f"{100 * t['pbt']:.2f}% | {100 * t['logging']:.2f}% | {100 * (t['pbt'] + t['logging']):.2f}% |")
        torch.set_num_threads(args.threads)


if __name__ == "__main__":
    main()
