"""Update steps/s of the fused population step eager, compiled, and compiled with CUDA graphs.

One step is PopulationPPO.train_step (loss, backward, per-member clipping, fault mask, Adam) at the
end-to-end benchmark's shapes (obs 17, act 6, MLP [64, 64] tanh, minibatch 64 per member), and
PopulationSAC.gradient_step (obs 17, act 6, [256, 256], batch 256). Sides, timed interleaved:
- eager: ``train.compile: false``;
- compiled: ``train.compile: update`` without CUDA graphs (inductor's default mode);
- graphed: the same with CUDA graphs (what ``train.compile`` picks on a CUDA device, as
  ``mode="reduce-overhead"``): one member-batched step replays as graphs. Only on a CUDA device.

    python benchmarks/bench_compile_modes.py --device cuda --members 8 32      # benchmarks/gpu_check.sh
    python benchmarks/bench_compile_modes.py --device cpu --members 4 --backend aot_eager --steps 3   # a quick check
"""

from __future__ import annotations

import argparse
import time
import warnings

import torch
from tensordict import TensorDict
from torch._dynamo.utils import counters

from pbrl_torchrl.objectives.compile import compile_population
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.sac import PopulationSAC, sac_hyperparameter_space
from pbrl_torchrl.objectives.settings import SACSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec

warnings.filterwarnings("ignore")
OBS, ACT = 17, 6


def ppo_case(n: int, device: str):
    space = ppo_hyperparameter_space()
    settings = PPOSettings(hidden=[64, 64], activation="tanh", minibatch_size=64, max_grad_norm=0.5)
    g = torch.Generator().manual_seed(0)
    data = TensorDict(
        {
            "observation": torch.randn(n, 64, OBS, generator=g),
            "action": torch.randn(n, 64, ACT, generator=g),
            "action_log_prob": torch.randn(n, 64, generator=g) - 3,
            "advantage": torch.randn(n, 64, 1, generator=g),
            "value_target": torch.randn(n, 64, 1, generator=g),
        },
        [n, 64],
    ).to(device)
    make = lambda: PopulationPPO(AlgorithmSpec(n, OBS, ACT, settings, space.defaults(n), space=space, device=device))  # noqa: E731
    return make, lambda algo: algo.train_step(data)


def sac_case(n: int, device: str):
    space = sac_hyperparameter_space()
    settings = SACSettings(hidden=[256, 256], batch_size=256)
    g = torch.Generator().manual_seed(0)
    b = 256
    data = TensorDict(
        {
            "observation": torch.randn(n, b, OBS, generator=g),
            "action": torch.rand(n, b, ACT, generator=g) * 2 - 1,
            "steps_to_next_obs": torch.full((n, b, 1), 3, dtype=torch.int64),
            "next": {
                "observation": torch.randn(n, b, OBS, generator=g),
                "reward": torch.randn(n, b, 1, generator=g),
                "done": torch.zeros(n, b, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, b, 1, dtype=torch.bool),
            },
        },
        [n, b],
    ).to(device)

    def make():
        return PopulationSAC(
            AlgorithmSpec(n, OBS, ACT, settings, space.defaults(n), envs_per_member=1, space=space, device=device)
        )  # noqa: E731

    return make, lambda algo: algo.gradient_step(data.clone())


def steps_per_s(fn, steps: int, sync) -> float:
    sync()
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    sync()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--members", type=int, nargs="+", default=[8, 32])
    parser.add_argument("--algos", nargs="+", default=["ppo", "sac"], choices=["ppo", "sac"])
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--backend", default="inductor")
    args = parser.parse_args()
    cuda = args.device.startswith("cuda")
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    name = torch.cuda.get_device_name() if cuda else "cpu"
    print(
        f"# fused update steps/s on {name}, torch {torch.__version__}, backend {args.backend}, {time.strftime('%Y-%m-%d %H:%M')}"
    )
    print(
        "| algorithm | members | eager (steps/s) | compiled | graphed | compiled / eager | graphed / eager | first call compiled, graphed (s) | CUDA-graph skips | fallback |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for algo_name in args.algos:
        for n in args.members:
            counters.clear()
            make, step = (ppo_case if algo_name == "ppo" else sac_case)(n, args.device)
            sides = {"eager": make(), "compiled": make()}
            first = {}
            stats = {
                "compiled": compile_population(sides["compiled"], "update", backend=args.backend, cuda_graphs=False)
            }
            if cuda:
                sides["graphed"] = make()
                stats["graphed"] = compile_population(
                    sides["graphed"], "update", backend=args.backend, cuda_graphs=True
                )
            for key in stats:
                start = time.perf_counter()
                for _ in range(3):  # CUDA graphs record on the first calls
                    step(sides[key])
                sync()
                first[key] = time.perf_counter() - start
            rates = {k: 0.0 for k in sides}
            for _ in range(args.rounds):
                for key, algo in sides.items():
                    step(algo)
                    rates[key] = max(rates[key], steps_per_s(lambda: step(algo), args.steps, sync))
            fallbacks = "; ".join(f"{k}: {s.fallback}" for k, s in stats.items() if s.fallback) or "-"
            graphed = rates.get("graphed", float("nan"))
            print(
                f"| {algo_name} | {n} | {rates['eager']:.0f} | {rates['compiled']:.0f} | {graphed:.0f} | "
                f"{rates['compiled'] / rates['eager']:.2f}x | {graphed / rates['eager']:.2f}x | "
                f"{first['compiled']:.1f}, {first.get('graphed', float('nan')):.1f} | "
                f"{counters['inductor'].get('cudagraph_skips', 0)} | {fallbacks} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
