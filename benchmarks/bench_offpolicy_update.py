"""Gradient updates per second: the vmapped population vs a loop of n separate TorchRL losses.

One "update" is one full off-policy gradient step of the whole population: loss, backward, the
actor/critic(/alpha) Adam steps and the soft target update (PBRL-SAC: ``PopulationSAC.gradient_step``;
PBRL-DDPG: ``PopulationDDPG.gradient_step``). The baseline runs the same step as ``n`` independent
TorchRL agents: ``n`` ``SACLoss``/``TD3Loss`` modules, each with its own ``torch.optim.Adam``s
(``foreach=True``) and ``SoftUpdate``, stepped one after the other. Both get identical prepared
batches (``[n, batch]`` n-step transitions), so the table measures the update only.

    .venv/bin/python benchmarks/bench_offpolicy_update.py --algo sac --members 1 4 8 16
    .venv/bin/python benchmarks/bench_offpolicy_update.py --algo ddpg --preset paper --members 1 4 --steps 3

Presets: ``pendulum`` (obs 3, act 1, ReLU MLP [64, 64], batch 256: configs/*/pendulum.yaml),
``cpu`` (obs 17, act 6, ELU MLP [256, 256], batch 256: a CPU-sized locomotion task) and ``paper``
(Humanoid obs 348 / act 17, ELU MLP [512, 256, 128], batch 4096: Table II). Each row is the median
of ``--rounds`` interleaved (vectorized, loop) measurements, so a burst of load from another
process hits both columns alike.

On a CPU the vectorized step does the same FLOPs as the loop (batched matmuls instead of n
matmuls); it wins by removing n - 1 copies of the per-step Python/TorchRL/dispatch overhead, so
the speedup is largest for small networks and batches and shrinks as compute dominates.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
import warnings

import torch
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate

warnings.filterwarnings("ignore")

PRESETS = {
    "pendulum": dict(obs=3, act=1, hidden=[64, 64], batch=256, activation="relu"),
    "cpu": dict(obs=17, act=6, hidden=[256, 256], batch=256, activation="elu"),
    "paper": dict(obs=348, act=17, hidden=[512, 256, 128], batch=4096, activation="elu"),
}


def make_batch(n: int, batch: int, obs: int, act: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    term = torch.rand(n, batch, 1, generator=g) < 0.05
    return TensorDict(
        {
            "observation": torch.randn(n, batch, obs, generator=g),
            "action": torch.rand(n, batch, act, generator=g) * 2 - 1,
            "steps_to_next_obs": torch.full((n, batch, 1), 3, dtype=torch.int64),
            "next": {
                "observation": torch.randn(n, batch, obs, generator=g),
                "reward": torch.randn(n, batch, 1, generator=g),
                "done": term,
                "terminated": term,
                "truncated": torch.zeros(n, batch, 1, dtype=torch.bool),
            },
        },
        [n, batch],
    )


def build(algo: str, n: int, p: dict):
    if algo == "sac":
        from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, sac_hyperparameter_space

        space = sac_hyperparameter_space()
        settings = SACSettings(hidden=p["hidden"], activation=p["activation"], batch_size=p["batch"], buffer_size=1000)
        return PopulationSAC(n, p["obs"], p["act"], 1, settings, space.defaults(n), space=space)
    from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space

    space = ddpg_hyperparameter_space()
    settings = DDPGSettings(hidden=p["hidden"], activation=p["activation"], batch_size=p["batch"], buffer_size=1000)
    return PopulationDDPG(n, p["obs"], p["act"], 1, settings, space.defaults(n), space=space)


def build_loop(algo: str, n: int, p: dict):
    """n independent TorchRL agents (loss + Adams + SoftUpdate), as without vectorization."""
    from pbrl_torchrl.objectives.ddpg import DDPGSettings, make_ddpg_loss, make_deterministic_actor
    from pbrl_torchrl.objectives.offpolicy import make_q_critic
    from pbrl_torchrl.objectives.sac import SACSettings, make_sac_loss, make_tanh_normal_actor

    agents = []
    for i in range(n):
        torch.manual_seed(i)
        critic = make_q_critic(p["obs"], p["act"], p["hidden"], p["activation"])
        if algo == "sac":
            s = SACSettings(hidden=p["hidden"])
            loss = make_sac_loss(make_tanh_normal_actor(p["obs"], p["act"], p["hidden"], p["activation"]), critic, -float(p["act"]), s, reduction="mean")
            groups = [loss.actor_network_params, loss.qvalue_network_params]
            opts = [torch.optim.Adam(list(g.values(True, True)), lr=1e-4, foreach=True) for g in groups]
            opts.append(torch.optim.Adam([loss.log_alpha], lr=s.alpha_lr))
            terms = ("loss_actor", "loss_qvalue", "loss_alpha")
        else:
            s = DDPGSettings(hidden=p["hidden"])
            loss = make_ddpg_loss(make_deterministic_actor(p["obs"], p["act"], p["hidden"], p["activation"]), critic, s, reduction="mean")
            groups = [loss.actor_network_params, loss.qvalue_network_params]
            opts = [torch.optim.Adam(list(g.values(True, True)), lr=1e-4, foreach=True) for g in groups]
            terms = ("loss_actor", "loss_qvalue")
        agents.append((loss, opts, SoftUpdate(loss, tau=s.tau), terms))
    return agents


def loop_step(agents, batch) -> None:
    for i, (loss, opts, updater, terms) in enumerate(agents):
        out = loss(batch[i])
        for opt in opts:
            opt.zero_grad()
        sum(out[t] for t in terms).backward()
        for opt in opts:
            opt.step()
        updater.step()


def timed(fn, steps: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["sac", "ddpg"], default="sac")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="pendulum")
    parser.add_argument("--members", type=int, nargs="+", default=[1, 4, 8, 16])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    p = PRESETS[args.preset]
    print(f"# {args.algo.upper()} gradient updates/s, preset {args.preset} {p}, torch {torch.__version__}, "
          f"{args.threads} threads, {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    print("| members | vectorized (updates/s) | loop of n TorchRL losses (updates/s) | speedup | member-updates/s (vectorized) |")
    print("|---:|---:|---:|---:|---:|")
    for n in args.members:
        batch = make_batch(n, p["batch"], p["obs"], p["act"])
        algo = build(args.algo, n, p)
        agents = build_loop(args.algo, n, p)
        vecs, loops = [], []
        for _ in range(args.rounds):
            vecs.append(timed(lambda: algo.gradient_step(batch.clone()), args.steps, args.warmup))
            loops.append(timed(lambda: loop_step(agents, batch.clone()), args.steps, args.warmup))
        vec, loop = statistics.median(vecs), statistics.median(loops)
        print(f"| {n} | {vec:.1f} | {loop:.1f} | {vec / loop:.2f}x | {n * vec:.1f} |", flush=True)


if __name__ == "__main__":
    main()
