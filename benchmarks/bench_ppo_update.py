"""One PPO optimisation step of a whole population: the fused path, the vmapped TorchRL path, a
loop over separate TorchRL losses, and the arithmetic floor.

Every side does the same work per member: the clipped-surrogate + value + entropy loss forward and
backward on one minibatch, per-member gradient-norm clipping, one Adam step.
- fused: PopulationPPO's default step (objectives/fused_ppo.py + PopulationAdam);
- vmapped: TorchRL's ClipPPOLoss under vmap (StackedLoss, ``ppo.fused_update: false``);
- user: the path of the user's own networks (``AlgorithmSpec(actor_network=..., critic_network=...)``,
  docs/own_code.md): the same-shaped networks written as plain ``nn.Sequential``s, trained by
  ``PopulationPPO.train_step`` (TorchRL's ClipPPOLoss under vmap inside the one update step);
- loop: n ClipPPOLoss modules with n torch.optim.Adam;
- floor: the same arithmetic hand-written here as batched matmuls over [n, out, in] weights with
  foreach clipping and Adam, nothing else: what the step cannot go below.
- compiled: the fused step under ``train.compile=update``: the algorithm's whole update step as one
  graph (objectives/update_step.py: forward, ``torch.func.grad``, the fault mask, clipping and
  Adam), timed after its first call, whose time (tracing and compiling) is printed apart;
  ``compiled_default``: the same with inductor's default settings (not
  ``objectives.compile.INDUCTOR_PATCHES``).
The sides are timed interleaved (round-robin blocks), so load drift hits them alike. Beside the
times: the step's FLOP count from the shapes (benchmarks/arithmetic.py), the GFLOP/s each side
achieves, and this machine's float32 matmul peak measured in the same process at 1 thread and at
the thread count used: how far each figure is from the arithmetic limit.

    python benchmarks/bench_ppo_update.py --members 8 --minibatch 64 --obs 17 --act 6
    python benchmarks/bench_ppo_update.py --members 8 --minibatch 64 --obs 17 --act 6 --hidden 64 64 --activation tanh  # end to end's shapes
    python benchmarks/bench_ppo_update.py --members 8 --minibatch 64 --obs 17 --act 6 --hidden 64 64 --activation tanh \
        --threads 1 --sides fused compiled compiled_default floor   # eager vs the compiled step
"""

from __future__ import annotations

import argparse
import time

import torch
from arithmetic import PER_PARAMETER, matmul_peak_gflops, mlp_flops, mlp_parameters
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from pbrl_torchrl.modules.policy import ACTIVATIONS, make_gaussian_actor, make_value_critic
from pbrl_torchrl.objectives import compile as compile_module
from pbrl_torchrl.objectives.compile import compile_population
from pbrl_torchrl.objectives.optim import clip_grad_norm_per_member_
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec

#: every side, in the order the table lists them
SIDES = ("fused", "compiled", "compiled_default", "floor", "vmapped", "user", "loop")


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
    parser.add_argument("--activation", default="elu", choices=["elu", "relu", "tanh"])
    parser.add_argument(
        "--backend", default="inductor", help="torch.compile backend of the compiled side ('' to skip it)"
    )
    parser.add_argument(
        "--sides",
        nargs="+",
        default=list(SIDES),
        choices=SIDES,
        help="the sides to time (fused, the eager step, always runs: the ratios are to it)",
    )
    args = parser.parse_args()
    sides = set(args.sides) | {"fused"}
    if args.threads:
        torch.set_num_threads(args.threads)
    n, b = args.members, args.minibatch
    data = minibatch(n, b, args.obs, args.act)
    space = ppo_hyperparameter_space()
    settings = PPOSettings(hidden=args.hidden, activation=args.activation)
    ppo = PopulationPPO(AlgorithmSpec(n, args.obs, args.act, settings, space.defaults(n), space=space))
    population_step = population_step_of(ppo, ppo.loss, data)  # the vmapped TorchRL path

    losses = [
        ClipPPOLoss(
            make_gaussian_actor(args.obs, args.act, args.hidden, args.activation, 1.0),
            make_value_critic(args.obs, args.hidden, args.activation),
            entropy_bonus=True,
            entropy_coeff=1e-3,
            loss_critic_type="l2",
            normalize_advantage=True,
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

    fused = PopulationPPO(AlgorithmSpec(n, args.obs, args.act, settings, space.defaults(n), space=space))
    fused_step = lambda: fused.train_step(data)  # noqa: E731 - the step PopulationPPO.update runs

    floor_step = make_floor_step(n, args.obs, args.act, args.hidden, data, activation=args.activation)
    user = PopulationPPO(
        AlgorithmSpec(
            n,
            args.obs,
            args.act,
            settings,
            space.defaults(n),
            space=space,
            actor_network=lambda: user_network(args.obs, args.hidden, args.act, args.activation),
            critic_network=lambda: user_network(args.obs, args.hidden, 1, args.activation),
        )
    )
    steps = {
        "fused": fused_step,
        "vmapped": population_step,
        "user": lambda: user.train_step(data),
        "loop": loop_step,
        "floor": floor_step,
    }
    steps = {k: v for k, v in steps.items() if k in sides}
    first_call_s, graphs = {}, {}
    for side in ("compiled", "compiled_default"):
        if args.backend and side in sides:
            compiled = PopulationPPO(AlgorithmSpec(n, args.obs, args.act, settings, space.defaults(n), space=space))
            patches = compile_module.INDUCTOR_PATCHES
            if side == "compiled_default":
                compile_module.INDUCTOR_PATCHES = {}
            try:
                stats = compile_population(compiled, "update", backend=args.backend)
            finally:
                compile_module.INDUCTOR_PATCHES = patches
            start = time.perf_counter()
            compiled.train_step(data)
            first_call_s[side], graphs[side] = time.perf_counter() - start, stats.graphs
            assert stats.fallback is None, stats.fallback
            steps[side] = compiled.train_step
    steps = {k: (lambda fn=fn: fn(data)) if k.startswith("compiled") else fn for k, fn in steps.items()}
    totals = {k: 0.0 for k in steps}
    blocks = 5
    for _ in range(blocks):  # interleaved
        for name, fn in steps.items():
            totals[name] += time_it(fn, max(args.repeats // blocks, 1), warmup=2) / blocks
    ms = {k: 1e3 * v for k, v in totals.items()}
    if {"vmapped", "loop", "floor"} <= sides:
        print(
            f"| members | minibatch/member | hidden | threads | fused (ms) | vmapped TorchRL (ms) | loop of {n} TorchRL losses (ms) "
            "| floor (ms) | fused / floor | vmapped / fused | loop / fused |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        print(
            f"| {n} | {b} | {args.hidden} | {torch.get_num_threads()} | {ms['fused']:.2f} | {ms['vmapped']:.2f} | {ms['loop']:.2f} | "
            f"{ms['floor']:.2f} | {ms['fused'] / ms['floor']:.2f}x | {ms['vmapped'] / ms['fused']:.2f}x | {ms['loop'] / ms['fused']:.2f}x |"
        )
    else:
        print(
            f"| members | minibatch/member | hidden | threads |\n|---|---|---|---|\n| {n} | {b} | {args.hidden} | {torch.get_num_threads()} |"
        )
    # the arithmetic limit: FLOPs of the step, achieved rates, this machine's matmul peak
    actor, critic = [args.obs, *args.hidden, args.act], [args.obs, *args.hidden, 1]
    flops = n * (
        mlp_flops(b, actor) + mlp_flops(b, critic) + PER_PARAMETER * (mlp_parameters(actor) + mlp_parameters(critic))
    )
    threads = torch.get_num_threads()
    peak1 = matmul_peak_gflops(1)
    peak = peak1 if threads == 1 else matmul_peak_gflops(threads)  # the limit uses the thread count the sides ran with
    limit_ms = 1e3 * flops / (peak * 1e9)
    print()
    print(
        f"step: {flops / 1e6:.2f} MFLOP; float32 matmul peak {peak1:.1f} GFLOP/s at 1 thread, {peak:.1f} at {threads}: "
        f"the step's arithmetic takes {limit_ms:.3f} ms at the peak"
    )
    for side, seconds in first_call_s.items():
        print(f"{side} ({args.backend}): first call (trace + compile + run) {seconds:.1f} s, {graphs[side]} graph(s)")
    print("| side | ms/step | GFLOP/s | share of the peak | time / arithmetic limit | / fused (eager) |")
    print("|---|---:|---:|---:|---:|---:|")
    for side in [k for k in SIDES if k in ms]:
        rate = flops / (ms[side] * 1e-3) / 1e9
        print(
            f"| {side} | {ms[side]:.3f} | {rate:.2f} | {100 * rate / peak:.1f}% | {ms[side] / limit_ms:.1f}x "
            f"| {ms[side] / ms['fused']:.2f}x |"
        )


def user_network(inputs: int, hidden: list[int], outputs: int, activation: str) -> torch.nn.Module:
    """The MLP a user would write by hand: ``nn.Sequential`` of ``Linear`` and the activation."""
    layers, width = [], inputs
    for h in hidden:
        layers += [torch.nn.Linear(width, h), ACTIVATIONS[activation]()]
        width = h
    return torch.nn.Sequential(*layers, torch.nn.Linear(width, outputs))


def population_step_of(algo, loss, data):
    """One optimisation step of a PopulationPPO with ``loss`` (its fused or its vmapped loss)."""
    params = algo.optimizer.params

    def step():
        out = loss(data)
        total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
        algo.optimizer.zero_grad()
        total.sum().backward()
        clip_grad_norm_per_member_(params, 1.0)
        algo.optimizer.step()

    return step


def make_floor_step(n, obs_dim, act_dim, hidden, data, lr=5e-4, clip=1.0, eps_clip=0.2, activation="elu"):
    """The step's arithmetic and nothing else: stacked [n, out, in] weights, baddbmm MLPs, the PPO
    loss in closed form, per-member norm clipping and Adam with torch._foreach ops."""
    import math

    def mlp_params(sizes):
        ws = []
        for i, o in zip(sizes[:-1], sizes[1:]):
            ws += [(torch.randn(n, o, i) / math.sqrt(i)).requires_grad_(), torch.zeros(n, o, requires_grad=True)]
        return ws

    actor, critic = mlp_params([obs_dim, *hidden, act_dim]), mlp_params([obs_dim, *hidden, 1])
    params = actor + critic
    m = [torch.zeros_like(p) for p in params]
    v = [torch.zeros_like(p) for p in params]
    step = [0]
    obs, action, prev = data["observation"], data["action"], data["action_log_prob"]
    adv, target = data["advantage"], data["value_target"]
    var, coeff = torch.ones(n, 1, 1), torch.full((n,), 1e-3)

    act_fn = {"elu": torch.nn.functional.elu, "relu": torch.relu, "tanh": torch.tanh}[activation]

    def forward(ws, x):
        for j in range(0, len(ws), 2):
            x = torch.baddbmm(ws[j + 1].unsqueeze(1), x, ws[j].transpose(1, 2))
            if j < len(ws) - 2:
                x = act_fn(x)
        return x

    def floor_step():
        loc = forward(actor, obs)
        log_prob = (-((action - loc) ** 2) / (2 * var) - 0.5 * torch.log(var) - 0.5 * math.log(2 * math.pi)).sum(-1)
        lw = (log_prob - prev).unsqueeze(-1)
        a = (adv - adv.mean((1, 2), keepdim=True)) / adv.std((1, 2), keepdim=True)
        gain = torch.minimum(lw.exp() * a, lw.clamp(math.log1p(-eps_clip), math.log1p(eps_clip)).exp() * a)
        value = forward(critic, obs)
        entropy = act_dim * 0.5 * (1 + torch.log(2 * math.pi * var.view(-1)))
        loss = (-gain.mean((1, 2)) + ((value - target) ** 2).mean((1, 2)) - coeff * entropy).sum()
        for p in params:
            p.grad = None
        loss.backward()
        grads = [p.grad for p in params]
        norms = torch.stack([g.reshape(n, -1).pow(2).sum(1) for g in grads]).sum(0).sqrt()
        scale = (clip / (norms + 1e-6)).clamp(max=1.0)
        torch._foreach_mul_(grads, [scale.view(-1, *[1] * (g.dim() - 1)) for g in grads])
        step[0] += 1
        b1, b2 = 0.9, 0.999
        torch._foreach_lerp_(m, grads, 1 - b1)
        torch._foreach_mul_(v, b2)
        torch._foreach_addcmul_(v, grads, grads, 1 - b2)
        denom = torch._foreach_sqrt(v)
        torch._foreach_div_(denom, math.sqrt(1 - b2 ** step[0]))
        torch._foreach_add_(denom, 1e-8)
        with torch.no_grad():
            torch._foreach_addcdiv_(params, m, denom, -lr / (1 - b1 ** step[0]))

    return floor_step


if __name__ == "__main__":
    main()
