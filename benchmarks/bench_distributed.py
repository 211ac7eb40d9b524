"""Populations over torch.distributed ranks (issue 11): what one cross-rank exploit costs, and what
the collectives cost a run.

    python benchmarks/bench_distributed.py exploit      # one member rank 0 -> rank 1 (gloo) vs save + load through a file
    python benchmarks/bench_distributed.py throughput   # pbrl train, n = 8: one process vs 2 ranks (1 thread each)

``exploit`` sizes: a PPO member with Humanoid's networks ([512, 256, 128], 348 observations,
17 actions) and a SAC member holding 1e5 transitions of Humanoid replay. The file path is what
Ray Tune does to move a trial's state (``torch.save`` a checkpoint, ``torch.load`` it in the other
trial, copy it in); it is timed without fsync, which favours it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import timedelta
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from pbrl_torchrl.objectives.spec import AlgorithmSpec

OBS, ACT, HIDDEN, REPLAY = 348, 17, [512, 256, 128], 100_000


def _member(kind: str):
    from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
    from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, sac_hyperparameter_space

    if kind == "ppo":
        space = ppo_hyperparameter_space()
        return PopulationPPO(AlgorithmSpec(1, OBS, ACT, PPOSettings(hidden=HIDDEN), space.defaults(1), space=space))
    space = sac_hyperparameter_space()
    sac = PopulationSAC(
        AlgorithmSpec(
            1,
            OBS,
            ACT,
            SACSettings(hidden=HIDDEN, buffer_size=REPLAY, warmup_steps=REPLAY),
            space.defaults(1),
            envs_per_member=1,
            space=space,
        )
    )
    from tensordict import TensorDict

    obs = torch.randn(1, 1, OBS)
    sac.replay.extend(
        TensorDict(
            {
                "observation": obs,
                "action": torch.zeros(1, 1, ACT),
                "next": {
                    "observation": obs,
                    "reward": torch.zeros(1, 1, 1),
                    "done": torch.zeros(1, 1, 1, dtype=torch.bool),
                    "terminated": torch.zeros(1, 1, 1, dtype=torch.bool),
                },
            },
            [1, 1],
        )
    )
    # a full buffer without 1e5 extends: the storage is allocated at full size on the first
    # extend; only the fill counters decide how much of it member_state() exposes
    sac.replay.written = REPLAY
    sac.replay.storage._len = REPLAY
    return sac


def _exploit_worker(rank: int, world: int, store: str, kind: str, reps: int, out: str) -> None:
    from pbrl_torchrl.population.distributed import MemberSlices, PopulationGroup, _leaves, packed_size

    torch.set_num_threads(1)
    dist.init_process_group(
        "gloo", init_method=f"file://{store}", rank=rank, world_size=world, timeout=timedelta(seconds=600)
    )
    group = PopulationGroup(MemberSlices(2, 2), rank)
    algo = _member(kind)
    states = algo.member_state()
    times = []
    for _ in range(reps):
        group.barrier()
        start = time.perf_counter()
        group.exchange_members_(states, torch.tensor([1]), torch.tensor([0]))  # rank 0's member -> rank 1's
        group.barrier()
        times.append(time.perf_counter() - start)
    if rank == 0:
        leaves = dict(_leaves(states))
        file_times = []
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "member.pt"
            for _ in range(max(3, reps // 4)):
                start = time.perf_counter()
                torch.save({k: v[0].clone() for k, v in leaves.items()}, path)  # the trial's checkpoint
                loaded = torch.load(path, weights_only=True)  # restored by the other trial
                for k, v in leaves.items():
                    v.data[0] = loaded[k]
                file_times.append(time.perf_counter() - start)
            nbytes = path.stat().st_size
            durable = []
            for _ in range(3):  # the same with the checkpoint made durable (fsync), as a run's own checkpoints are
                start = time.perf_counter()
                with open(path, "wb") as f:
                    torch.save({k: v[0].clone() for k, v in leaves.items()}, f)
                    f.flush()
                    os.fsync(f.fileno())
                loaded = torch.load(path, weights_only=True)
                for k, v in leaves.items():
                    v.data[0] = loaded[k]
                durable.append(time.perf_counter() - start)
        Path(out).write_text(
            json.dumps(
                {
                    "kind": kind,
                    "bytes": packed_size(states, 1),
                    "file_bytes": nbytes,
                    "gloo_ms": 1000 * statistics.median(times),
                    "file_ms": 1000 * statistics.median(file_times),
                    "fsync_ms": 1000 * statistics.median(durable),
                }
            )
        )
    dist.destroy_process_group()


def bench_exploit(reps: int) -> list[dict]:
    rows = []
    for kind in ("ppo", "sac"):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "out.json"
            mp.start_processes(
                _exploit_worker,
                args=(2, str(Path(tmp) / "store"), kind, reps, str(out)),
                nprocs=2,
                start_method="spawn",
                join=True,
            )
            rows.append(json.loads(out.read_text()))
    return rows


RECIPE = [
    "env.name=halfcheetah",
    "env.envs_per_member=16",
    "population.size=8",
    "population.n_start=0.2",
    "population.n_evo=0.1",
    "ppo.horizon=64",
    "ppo.hidden=[64,64]",
    "ppo.minibatch_size=256",
    "train.progress=false",
    "train.rollout_view=false",
    "train.checkpoint_every=0",
]


def bench_throughput(iterations: int) -> list[dict]:
    rows = []
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for ranks in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            args = ["train", *RECIPE, f"train.total_env_steps={iterations * 16 * 64}", f"train.run_dir={tmp}", "name=b"]
            cmd = [sys.executable, "-m", "pbrl_torchrl.cli", *args]
            if ranks > 1:
                cmd = [
                    sys.executable,
                    "-m",
                    "torch.distributed.run",
                    "--standalone",
                    f"--nproc-per-node={ranks}",
                    "-m",
                    "pbrl_torchrl.cli",
                    *args,
                ]
            start = time.perf_counter()
            subprocess.run(cmd, check=True, env=env, capture_output=True)
            summary = json.loads((Path(tmp) / "b" / "summary.json").read_text())
            per_rank = summary["collectives"] or [{}]
            pbt_ops = (
                "gathering fitness",
                "the exploit plan (agreement)",
                "the exploit plan",
                "gathering hyperparameters",
                "the exploit's member transfer",
            )
            rows.append(
                {
                    "ranks": ranks,
                    "env_steps_per_s": summary["env_steps_per_s"],
                    "wall_s": summary["wall_time_s"],
                    "launch_s": time.perf_counter() - start,
                    "evolutions": summary["evolutions"],
                    "collective_s": [sum(r.values()) for r in per_rank],
                    "pbt_step_s": [sum(v for k, v in r.items() if k in pbt_ops) for r in per_rank],
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["exploit", "throughput"])
    parser.add_argument("--reps", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=60)
    args = parser.parse_args()
    if args.what == "exploit":
        print(
            "| member | bytes | gloo rank->rank (ms) | save + load through a file (ms) | ratio | the file fsync'ed (ms) | ratio |"
        )
        print("|---|---|---|---|---|---|---|")
        for r in bench_exploit(args.reps):
            print(
                f"| {r['kind']} | {r['bytes'] / 1e6:.1f} MB | {r['gloo_ms']:.1f} | {r['file_ms']:.1f} | {r['file_ms'] / r['gloo_ms']:.1f}x "
                f"| {r['fsync_ms']:.1f} | {r['fsync_ms'] / r['gloo_ms']:.1f}x |"
            )
    else:
        rows = bench_throughput(args.iterations)
        print(
            "| ranks | population env steps/s | training wall (s) | in all collectives, per rank (s) | in the PBT step's collectives, per rank (s) | evolutions |"
        )
        print("|---|---|---|---|---|---|")
        for r in rows:
            all_s = ", ".join(f"{x:.2f}" for x in r["collective_s"])
            pbt_s = ", ".join(f"{x:.3f} ({100 * x / r['wall_s']:.2f}%)" for x in r["pbt_step_s"])
            print(
                f"| {r['ranks']} | {r['env_steps_per_s']:.0f} | {r['wall_s']:.1f} | {all_s} | {pbt_s} | {r['evolutions']} |"
            )
        print(f"R=2 / R=1 throughput: {rows[1]['env_steps_per_s'] / rows[0]['env_steps_per_s']:.2f}x")


if __name__ == "__main__":
    main()
