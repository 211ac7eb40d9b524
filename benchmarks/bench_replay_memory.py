"""Replay memory per member: the storage layout's bytes per transition, the paper-scale totals, and
a measured peak RSS for a smaller, fully written allocation.

    .venv/bin/python benchmarks/bench_replay_memory.py                      # Humanoid layout
    .venv/bin/python benchmarks/bench_replay_memory.py --measure-transitions 200000 --members 2

Layout (pbrl_torchrl.data.PopulationReplayBuffer): one TorchRL LazyTensorStorage of [C, n, k]
steps holding observation (float32), action (float32), reward (float32), terminated and truncated
(bool) once per step, plus a per-member side ring of final observations for truncated steps
(final_obs_fraction of the capacity). The paper's released layout stores obs and next_obs per
transition (float32) plus action, reward and done (float32 each).
"""

from __future__ import annotations

import argparse
import gc
import os
import resource
import time
import warnings

import torch

warnings.filterwarnings("ignore")

GIB = 1024**3


def rss_bytes() -> int:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def main() -> None:
    from pbrl_torchrl.data import PopulationReplayBuffer

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--obs", type=int, default=348)
    parser.add_argument("--act", type=int, default=17)
    parser.add_argument("--capacity", type=int, default=1_000_000, help="transitions per member (paper: 1e6)")
    parser.add_argument("--envs-per-member", type=int, default=2048)
    parser.add_argument("--final-obs-fraction", type=float, default=0.02)
    parser.add_argument("--measure-transitions", type=int, default=100_000, help="per member, for the RSS measurement")
    parser.add_argument("--members", type=int, default=2, help="members in the RSS measurement")
    args = parser.parse_args()

    # layout arithmetic from a real (tiny) buffer of the same shapes
    probe = PopulationReplayBuffer(
        1, 8, args.obs, args.act, capacity=8 * 1000, final_obs_fraction=args.final_obs_fraction
    )
    fields = {k: v.element_size() * v[0, 0, 0].numel() for k, v in probe.storage._storage.items(True, True)}
    main_bytes = sum(fields.values())
    side_bytes = args.final_obs_fraction * (args.obs * 4 + 8)
    ours = main_bytes + side_bytes
    paper = 2 * args.obs * 4 + args.act * 4 + 4 + 4
    cap = args.capacity
    print(f"# replay memory, obs {args.obs}, act {args.act}, {time.strftime('%Y-%m-%d %H:%M')}")
    print("| field | bytes per transition |")
    print("|---|---:|")
    for k, v in fields.items():
        print(f"| {k} | {v} |")
    print(
        f"| final-obs side ring ({args.final_obs_fraction:.0%} of capacity x (obs + 8-byte key)) | {side_bytes:.1f} |"
    )
    print(f"| **total (this layout)** | **{ours:.1f}** |")
    print(f"| paper layout: obs + next_obs + action + reward + done (float32) | {paper} |")
    print()
    print(
        f"per member, {cap:.0e} transitions: {ours * cap / GIB:.2f} GiB (paper layout {paper * cap / GIB:.2f} GiB); "
        f"ratio {ours / paper:.3f}"
    )
    for n in (4, 8, 16):
        print(f"  {n:2d} members: {n * ours * cap / GIB:6.2f} GiB (paper layout {n * paper * cap / GIB:6.2f} GiB)")
    obs_ours, obs_paper = args.obs * 4, 2 * args.obs * 4
    print(
        f"observations alone: 16 x {obs_ours} B = {16 * obs_ours} B = 8 x {obs_paper} B per transition index: "
        f"16 members' observations fit exactly in the paper's 8"
    )
    print(
        f"all fields: 16 x {ours:.0f} B = {16 * ours:.0f} B vs 8 x {paper} B = {8 * paper} B "
        f"({16 * ours / (8 * paper) - 1:+.1%}); the paper's 8-member budget holds {8 * paper / ours:.1f} members"
    )

    # measured: allocate and fully write a smaller buffer, compare the RSS growth with the layout
    n, k, per_member = args.members, min(args.envs_per_member, 256), args.measure_transitions
    gc.collect()
    before = rss_bytes()
    rb = PopulationReplayBuffer(
        n, k, args.obs, args.act, capacity=per_member, final_obs_fraction=args.final_obs_fraction
    )
    after_alloc = rss_bytes()
    steps = rb.steps_capacity
    from tensordict import TensorDict

    chunk = 16
    obs = torch.randn(n * k, chunk, args.obs)
    batch = TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n * k, chunk, args.act),
            "next": {
                "observation": obs,
                "reward": torch.randn(n * k, chunk, 1),
                "done": torch.zeros(n * k, chunk, 1, dtype=torch.bool),
                "terminated": torch.zeros(n * k, chunk, 1, dtype=torch.bool),
            },
        },
        [n * k, chunk],
    )
    batch["next", "done"][:, -1] = True  # truncations: exercise the side ring too
    for _ in range(0, steps, chunk):
        rb.extend(batch)
    del batch, obs
    gc.collect()
    after_fill = rss_bytes()
    expected = rb.bytes_per_transition() * len(rb) * n
    print()
    print(
        f"measured: {n} members x {len(rb)} transitions (k={k}, {steps} steps): RSS +{(after_alloc - before) / 2**20:.1f} MiB "
        f"after allocation (lazy pages), +{(after_fill - before) / 2**20:.1f} MiB after writing every slot; "
        f"layout predicts {expected / 2**20:.1f} MiB ({(after_fill - before) / expected:.3f}x); peak RSS {peak_rss_bytes() / 2**20:.0f} MiB"
    )


if __name__ == "__main__":
    main()
