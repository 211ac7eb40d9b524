"""One PPO optimisation step of a whole population vs a loop over separate TorchRL losses.

Both sides do the same work per member: ClipPPOLoss forward + backward on one minibatch,
gradient-norm clipping, one Adam step. The vectorized side is PopulationPPO's vmapped
StackedLoss + PopulationAdam; the loop side is n ClipPPOLoss modules with n torch.optim.Adam.

    python benchmarks/bench_ppo_update.py --members 8 --minibatch 64 --obs 17 --act 6
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from pbrl_torchrl.modules.policy import make_gaussian_actor, make_value_critic
from pbrl_torchrl.objectives.optim import clip_grad_norm_per_member_
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space


def minibatch(n, b, obs, act, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, b, obs, generator=g),
            "action": torch.randn(n, b, act, generator=g),
            "action_log_prob": torch.randn(n, b, generator=g) - 3,
            "advantage": torch.randn(n, b, 1, generator=g),
            "value_target": torch.randn(n, b, 1, generator=g),
        },
        [n, b],
    )


def time_it(fn, repeats, warmup=5):
    for _ in range(warmup):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--members", type=int, default=8)
    parser.add_argument("--minibatch", type=int, default=64)
    parser.add_argument("--obs", type=int, default=17)
    parser.add_argument("--act", type=int, default=6)
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 128, 64])
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--threads", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    n, b = args.members, args.minibatch
    data = minibatch(n, b, args.obs, args.act)
    space = ppo_hyperparameter_space()
    ppo = PopulationPPO(n, args.obs, args.act, PPOSettings(hidden=args.hidden), space.defaults(n), space=space)
    params = ppo.optimizer.params

    def population_step():
        out = ppo.loss(data)
        total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
        ppo.optimizer.zero_grad()
        total.sum().backward()
        clip_grad_norm_per_member_(params, 1.0)
        ppo.optimizer.step()

    losses = [
        ClipPPOLoss(
            make_gaussian_actor(args.obs, args.act, args.hidden, "elu", 1.0),
            make_value_critic(args.obs, args.hidden, "elu"),
            entropy_bonus=True, entropy_coeff=1e-3, loss_critic_type="l2", normalize_advantage=True,
        )
        for _ in range(n)
    ]
    optims = [torch.optim.Adam(loss.parameters(), lr=5e-4) for loss in losses]
    member_data = [data[i] for i in range(n)]

    def loop_step():
        for loss, opt, d in zip(losses, optims, member_data):
            out = loss(d)
            total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            opt.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
            opt.step()

    t_pop = time_it(population_step, args.repeats)
    t_loop = time_it(loop_step, args.repeats)
    print(f"| members | minibatch/member | hidden | threads | population step (ms) | loop of {n} TorchRL losses (ms) | speed-up |")
    print("|---|---|---|---|---|---|---|")
    print(f"| {n} | {b} | {args.hidden} | {torch.get_num_threads()} | {1e3 * t_pop:.2f} | {1e3 * t_loop:.2f} | {t_loop / t_pop:.2f}x |")


if __name__ == "__main__":
    main()
