"""Peak memory and time of a checkpoint of a full replay: the zero-copy state (today) vs the copy
the checkpoint used to make (``to_plain(...).clone()``), vs no checkpoint at all.

Each mode runs in a fresh process: build a PopulationReplayBuffer with Humanoid's layout (obs 348,
act 17), write every slot, then (unless ``none``) save ``state_dict(include_data=True)`` with the
run's CheckpointManager (atomic write, SHA-256 manifest). Reports the process's peak RSS.

    .venv/bin/python benchmarks/bench_checkpoint_memory.py                  # n = 8, 1e5 transitions per member
    .venv/bin/python benchmarks/bench_checkpoint_memory.py --members 2 --transitions 20000
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time

MODES = ("none", "copy", "zero_copy")


def child(mode: str, members: int, transitions: int, envs: int) -> None:
    import torch
    from tensordict import TensorDict

    from pbrl_torchrl.checkpoint import CheckpointManager, to_plain
    from pbrl_torchrl.data import PopulationReplayBuffer

    torch.set_num_threads(1)
    n, k = members, envs
    rb = PopulationReplayBuffer(n, k, 348, 17, capacity=transitions)
    chunk = 16
    obs = torch.randn(n * k, chunk, 348)
    batch = TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n * k, chunk, 17),
            "next": {
                "observation": obs,
                "reward": torch.randn(n * k, chunk, 1),
                "done": torch.zeros(n * k, chunk, 1, dtype=torch.bool),
                "terminated": torch.zeros(n * k, chunk, 1, dtype=torch.bool),
            },
        },
        [n * k, chunk],
    )
    for _ in range(0, rb.steps_capacity, chunk):
        rb.extend(batch)
    del batch, obs
    filled = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    seconds, size = 0.0, 0
    if mode != "none":
        state = rb.state_dict(include_data=True)
        if mode == "copy":  # what the checkpoint did before: a full clone of the stored transitions
            state["data"] = to_plain(rb._data[: rb.size], copy=True)
        with tempfile.TemporaryDirectory(dir=".") as d:
            start = time.perf_counter()
            path = CheckpointManager(__import__("pathlib").Path(d)).save(state, iteration=1, env_steps=1)
            seconds = time.perf_counter() - start
            size = path.stat().st_size
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(
        json.dumps(
            {
                "mode": mode,
                "replay_bytes": rb.bytes_per_transition() * len(rb) * n,
                "rss_after_fill": filled,
                "peak_rss": peak,
                "checkpoint_s": seconds,
                "checkpoint_bytes": size,
            }
        )
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--members", type=int, default=8)
    p.add_argument("--transitions", type=int, default=100_000, help="per member")
    p.add_argument("--envs-per-member", type=int, default=64)
    p.add_argument("--child", choices=MODES, default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        return child(a.child, a.members, a.transitions, a.envs_per_member)
    gib = 1024**3
    print(
        f"# checkpoint of a full replay, {a.members} members x {a.transitions} transitions (Humanoid layout), "
        f"{time.strftime('%Y-%m-%d %H:%M')}"
    )
    print("| mode | replay GiB | peak RSS GiB | peak / no checkpoint | checkpoint s | file GiB |")
    print("|---|---:|---:|---:|---:|---:|")
    results = {}
    for mode in MODES:
        out = subprocess.run(
            [
                sys.executable,
                __file__,
                "--child",
                mode,
                "--members",
                str(a.members),
                "--transitions",
                str(a.transitions),
                "--envs-per-member",
                str(a.envs_per_member),
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        results[mode] = r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"| {mode} | {r['replay_bytes'] / gib:.2f} | {r['peak_rss'] / gib:.2f} | "
            f"{r['peak_rss'] / results['none']['peak_rss']:.3f} | {r['checkpoint_s']:.2f} | {r['checkpoint_bytes'] / gib:.2f} |"
        )


if __name__ == "__main__":
    main()
