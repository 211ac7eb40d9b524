"""Gradient updates per second: the vmapped population vs a loop of n separate TorchRL losses.

One "update" is one full off-policy gradient step of the whole population: loss, backward, the
actor/critic(/alpha) Adam steps and the soft target update (PBRL-SAC: ``PopulationSAC.gradient_step``;
PBRL-DDPG: ``PopulationDDPG.gradient_step``). The baseline runs the same step as ``n`` independent
TorchRL agents: ``n`` ``SACLoss``/``TD3Loss`` modules, each with its own ``torch.optim.Adam``s
(``foreach=True``) and ``SoftUpdate``, stepped one after the other. Both get identical prepared
batches (``[n, batch]`` n-step transitions), so the table measures the update only.

    .venv/bin/python benchmarks/bench_offpolicy_update.py --algo sac --members 1 4 8 16
    .venv/bin/python benchmarks/bench_offpolicy_update.py --algo ddpg --preset paper --members 1 4 --steps 3

The table has four columns per population size: the fused step (``*.fused_update``, the
default), the vmapped TorchRL loss step (``SACLoss``/``TD3Loss``, the reference), the loop, and a
floor written here (the same arithmetic and nothing else: ``SACFloor``, ``TD3Floor``). With
``--backend`` (default inductor; '' skips it) a second table adds the fused step under
``train.compile=update`` (objectives/compile.py; its first call, tracing and compiling, timed
apart) and the arithmetic limit: the step's FLOP count from the shapes (benchmarks/arithmetic.py),
the GFLOP/s each side achieves, and this machine's float32 matmul peak measured in the same
process at 1 thread and at ``--threads``.

Presets: ``pendulum`` (obs 3, act 1, ReLU MLP [64, 64], batch 256: configs/*/pendulum.yaml),
``halfcheetah_cpu`` (obs 17, act 6, ReLU MLP [128, 128], batch 256: configs/{sac,ddpg}/halfcheetah_cpu.yaml),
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
from arithmetic import PER_PARAMETER, matmul_peak_gflops, mlp_flops, mlp_parameters
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate

from pbrl_torchrl.objectives.compile import compile_population
from pbrl_torchrl.objectives.spec import AlgorithmSpec

warnings.filterwarnings("ignore")

PRESETS = {
    "pendulum": dict(obs=3, act=1, hidden=[64, 64], batch=256, activation="relu"),
    "cpu": dict(obs=17, act=6, hidden=[256, 256], batch=256, activation="elu"),
    # the sac/halfcheetah_cpu and ddpg/halfcheetah_cpu recipes' shapes
    "halfcheetah_cpu": dict(obs=17, act=6, hidden=[128, 128], batch=256, activation="relu"),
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


def build(algo: str, n: int, p: dict, fused: bool = True):
    if algo == "sac":
        from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, sac_hyperparameter_space

        space = sac_hyperparameter_space()
        settings = SACSettings(
            hidden=p["hidden"], activation=p["activation"], batch_size=p["batch"], buffer_size=1000, fused_update=fused
        )
        return PopulationSAC(
            AlgorithmSpec(n, p["obs"], p["act"], settings, space.defaults(n), envs_per_member=1, space=space)
        )
    from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space

    space = ddpg_hyperparameter_space()
    settings = DDPGSettings(
        hidden=p["hidden"], activation=p["activation"], batch_size=p["batch"], buffer_size=1000, fused_update=fused
    )
    return PopulationDDPG(
        AlgorithmSpec(n, p["obs"], p["act"], settings, space.defaults(n), envs_per_member=1, space=space)
    )


class TD3Floor:
    """The arithmetic of one PBRL-DDPG (TD3Loss) gradient step and nothing else, written out here:
    baddbmm MLPs over [n, out, in] weights (the two critics as one [2n] batch), the losses,
    backward, foreach Adam and the foreach soft update. No fault checks, metrics or masks."""

    target_actor = True

    def __init__(self, n: int, p: dict, actor_out: int | None = None) -> None:
        g = torch.Generator().manual_seed(0)

        def mlp(sizes, lead):
            return [
                (torch.randn(*lead, b, a, generator=g) / a**0.5, torch.zeros(*lead, b))
                for a, b in zip(sizes[:-1], sizes[1:])
            ]

        self.n, self.act = n, {"elu": torch.nn.functional.elu, "relu": torch.relu}[p["activation"]]
        self.actor = mlp([p["obs"], *p["hidden"], actor_out or p["act"]], (n,))
        self.critic = mlp([p["obs"] + p["act"], *p["hidden"], 1], (2 * n,))
        self.t_actor = [(w.clone(), b.clone()) for w, b in self.actor] if self.target_actor else []
        self.t_critic = [(w.clone(), b.clone()) for w, b in self.critic]
        self.params = [t.requires_grad_() for layer in self.actor + self.critic for t in layer]
        self.m = [torch.zeros_like(t) for t in self.params]
        self.v = [torch.zeros_like(t) for t in self.params]
        self.step_count = 0

    def _f(self, layers, x):
        for j, (w, b) in enumerate(layers):
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            if j < len(layers) - 1:
                x = self.act(x)
        return x

    def _q(self, layers, obs, action):
        n, batch = obs.shape[:2]
        x = torch.cat([obs, action], -1).unsqueeze(1).expand(n, 2, batch, -1).reshape(2 * n, batch, -1)
        return self._f(layers, x).reshape(n, 2, batch)

    def _target(self, data, next_value):
        nxt = data["next"]
        return (
            nxt["reward"].squeeze(-1)
            + 0.99 ** data["steps_to_next_obs"].squeeze(-1) * (~nxt["terminated"].squeeze(-1)) * next_value
        )

    def loss(self, data) -> torch.Tensor:
        obs, action, nxt = data["observation"], data["action"], data["next"]
        pi = torch.tanh(self._f(self.actor, obs))
        detached = [(w.detach(), b.detach()) for w, b in self.critic]
        loss_actor = -self._q(detached, obs, pi)[:, 0].mean()
        with torch.no_grad():
            next_q = (
                self._q(self.t_critic, nxt["observation"], torch.tanh(self._f(self.t_actor, nxt["observation"])))
                .min(1)
                .values
            )
            target = self._target(data, next_q)
        current = self._q(self.critic, obs, action)
        return loss_actor + (current - target.unsqueeze(1)).pow(2).sum(1).mean()

    def __call__(self, data) -> None:
        loss = self.loss(data)
        for t in self.params:
            t.grad = None
        loss.backward()
        with torch.no_grad():
            self.step_count += 1
            grads = [t.grad for t in self.params]
            torch._foreach_lerp_(self.m, grads, 0.1)
            torch._foreach_mul_(self.v, 0.999)
            torch._foreach_addcmul_(self.v, grads, grads, 0.001)
            denom = torch._foreach_add(torch._foreach_sqrt(self.v), 1e-8)
            torch._foreach_addcdiv_(self.params, self.m, denom, value=-1e-4 / (1 - 0.9**self.step_count))
            online = [t for layer in (self.actor if self.target_actor else []) + self.critic for t in layer]
            targets = [t for layer in self.t_actor + self.t_critic for t in layer]
            torch._foreach_lerp_(targets, online, 0.05)


class SACFloor(TD3Floor):
    """The arithmetic of one PBRL-SAC (SACLoss v2) gradient step and nothing else: TD3Floor's
    networks with a [loc, log_std] actor head and no target actor, two reparameterized TanhNormal
    draws (next state, then state), the entropy-regularized target, the three losses (the
    temperature's included), backward, foreach Adam and the soft update of the critics."""

    target_actor = False

    def __init__(self, n: int, p: dict) -> None:
        super().__init__(n, p, actor_out=2 * p["act"])
        self.log_alpha = torch.zeros(n, requires_grad=True)
        self.params.append(self.log_alpha)
        self.m.append(torch.zeros(n))
        self.v.append(torch.zeros(n))
        self.target_entropy = -float(p["act"])

    def _draw(self, obs):
        loc, raw = self._f(self.actor, obs).chunk(2, -1)
        log_std = -5.0 + 5.0 * (torch.tanh(raw) + 1)
        eps = torch.randn(loc.shape[1:])
        u = loc + eps * log_std.exp()
        log_prob = (
            -0.5 * eps**2 - log_std - 0.9189385 - 2.0 * (0.6931472 - u - torch.nn.functional.softplus(-2.0 * u))
        ).sum(-1)
        return torch.tanh(u), log_prob

    def loss(self, data) -> torch.Tensor:
        obs, action, nxt = data["observation"], data["action"], data["next"]
        alpha = self.log_alpha.detach().exp().unsqueeze(1)
        with torch.no_grad():
            next_action, next_log_prob = self._draw(nxt["observation"])
            next_q = self._q(self.t_critic, nxt["observation"], next_action)
            target = self._target(data, (next_q - alpha.unsqueeze(1) * next_log_prob.unsqueeze(1)).min(1).values)
        current = self._q(self.critic, obs, action)
        pi, log_prob = self._draw(obs)
        detached = [(w.detach(), b.detach()) for w, b in self.critic]
        loss_actor = (alpha * log_prob - self._q(detached, obs, pi).min(1).values).mean()
        loss_alpha = (-self.log_alpha.unsqueeze(1) * (log_prob.detach() + self.target_entropy)).mean()
        return loss_actor + (current - target.unsqueeze(1)).pow(2).sum(1).mean() + loss_alpha


FLOORS = {"ddpg": TD3Floor, "sac": SACFloor}
LOSS_NAMES = {"ddpg": "TD3Loss", "sac": "SACLoss"}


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
            loss = make_sac_loss(
                make_tanh_normal_actor(p["obs"], p["act"], p["hidden"], p["activation"]),
                critic,
                -float(p["act"]),
                s,
                reduction="mean",
            )
            groups = [loss.actor_network_params, loss.qvalue_network_params]
            opts = [torch.optim.Adam(list(g.values(True, True)), lr=1e-4, foreach=True) for g in groups]
            opts.append(torch.optim.Adam([loss.log_alpha], lr=s.alpha_lr))
            terms = ("loss_actor", "loss_qvalue", "loss_alpha")
        else:
            s = DDPGSettings(hidden=p["hidden"])
            loss = make_ddpg_loss(
                make_deterministic_actor(p["obs"], p["act"], p["hidden"], p["activation"]), critic, s, reduction="mean"
            )
            groups = [loss.actor_network_params, loss.qvalue_network_params]
            opts = [torch.optim.Adam(list(g.values(True, True)), lr=1e-4, foreach=True) for g in groups]
            terms = ("loss_actor", "loss_qvalue")
        agents.append((loss, opts, SoftUpdate(loss, tau=s.tau), terms))
    return agents


def torchrl_agent_step(loss, opts, updater, terms, batch) -> None:
    """One gradient step of a single TorchRL agent: its loss, backward, every Adam, the soft update."""
    out = loss(batch)
    for opt in opts:
        opt.zero_grad()
    sum(out[t] for t in terms).backward()
    for opt in opts:
        opt.step()
    updater.step()


def loop_step(agents, batch) -> None:
    for i, (loss, opts, updater, terms) in enumerate(agents):
        torchrl_agent_step(loss, opts, updater, terms, batch[i])


def step_flops(algo: str, n: int, p: dict) -> float:
    """FLOPs of one population gradient step (benchmarks/arithmetic.py's rules): SAC draws the
    next action (actor forward), scores it with both target critics, fits both critics (forward and
    backward), then the actor's loss runs the actor (forward and backward) and both critics with
    their weights held (forward and the input gradient, about one more forward); TD3 the same with
    a deterministic actor, a target actor, and only the first critic in the actor's loss."""
    b, obs, act, h = p["batch"], p["obs"], p["act"], p["hidden"]
    critic = [obs + act, *h, 1]
    actor = [obs, *h, 2 * act if algo == "sac" else act]
    critic_fwd = mlp_flops(b, critic, backward=False)
    actor_fwd = mlp_flops(b, actor, backward=False)
    flops = (
        actor_fwd + 2 * critic_fwd + 2 * mlp_flops(b, critic) + mlp_flops(b, actor)
    )  # target side, critic fit, actor fit
    flops += (
        2 * critic_fwd + (2 if algo == "sac" else 1) * critic_fwd
    )  # critics on the policy's action, their input gradient
    params = mlp_parameters(actor) + 2 * mlp_parameters(critic)
    flops += (
        PER_PARAMETER * params + 3 * 2 * mlp_parameters(critic) + (3 * mlp_parameters(actor) if algo == "ddpg" else 0)
    )  # + soft updates
    return n * flops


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
    parser.add_argument(
        "--backend", default="inductor", help="torch.compile backend of the compiled side ('' to skip it)"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    p = PRESETS[args.preset]
    print(
        f"# {args.algo.upper()} gradient updates/s, preset {args.preset} {p}, torch {torch.__version__}, "
        f"{args.threads} threads, {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
        f"{time.strftime('%Y-%m-%d %H:%M')}"
    )
    # the fused step (the default), the vmapped TorchRL step, the loop of n TorchRL agents, the floor
    name = LOSS_NAMES[args.algo]
    print(
        f"| members | fused (updates/s) | vmapped {name} (updates/s) | loop of n {name} (updates/s) | floor (updates/s) "
        "| fused / floor (time) | fused / vmapped | fused / loop |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    limits = []
    for n in args.members:
        batch = make_batch(n, p["batch"], p["obs"], p["act"])
        setups = {"fused": build(args.algo, n, p, fused=True), "vmapped": build(args.algo, n, p, fused=False)}
        agents, floor = build_loop(args.algo, n, p), FLOORS[args.algo](n, p)
        rates: dict[str, list[float]] = {k: [] for k in ("fused", "vmapped", "loop", "floor")}
        for _ in range(args.rounds):
            for key, algo in setups.items():
                rates[key].append(timed(lambda: algo.gradient_step(batch.clone()), args.steps, args.warmup))
            rates["loop"].append(timed(lambda: loop_step(agents, batch.clone()), args.steps, args.warmup))
            rates["floor"].append(timed(lambda: floor(batch), args.steps, args.warmup))
        r = {k: statistics.median(v) for k, v in rates.items()}
        print(
            f"| {n} | {r['fused']:.1f} | {r['vmapped']:.1f} | {r['loop']:.1f} | {r['floor']:.1f} | {r['floor'] / r['fused']:.2f}x "
            f"| {r['fused'] / r['vmapped']:.2f}x | {r['fused'] / r['loop']:.2f}x |",
            flush=True,
        )
        if args.backend:
            limits.append(compiled_row(args, n, p, batch))
    if limits:
        peak1 = matmul_peak_gflops(1)
        peak = (
            peak1 if args.threads == 1 else matmul_peak_gflops(args.threads)
        )  # the limit uses the thread count the sides ran with
        print(f"\nfloat32 matmul peak: {peak1:.1f} GFLOP/s at 1 thread, {peak:.1f} at {args.threads}")
        print(
            "| members | MFLOP/step | fused (ms) | compiled (ms) | floor (ms) | compiled / fused | fused GFLOP/s | compiled GFLOP/s "
            "| compiled share of the peak | compiled / arithmetic limit | first compiled call (s) |"
        )
        print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for n, flops, ms, first in limits:
            limit_ms = 1e3 * flops / (peak * 1e9)
            rate = {k: flops / (v * 1e-3) / 1e9 for k, v in ms.items()}
            print(
                f"| {n} | {flops / 1e6:.2f} | {ms['fused']:.3f} | {ms['compiled']:.3f} | {ms['floor']:.3f} | {ms['compiled'] / ms['fused']:.2f}x "
                f"| {rate['fused']:.2f} | {rate['compiled']:.2f} | {100 * rate['compiled'] / peak:.1f}% | {ms['compiled'] / limit_ms:.1f}x "
                f"| {first:.1f} |",
                flush=True,
            )


def compiled_row(args, n: int, p: dict, batch) -> tuple[int, float, dict[str, float], float]:
    """The fused step eager and compiled, and the floor, interleaved: ms per step (medians)."""
    fused, compiled = build(args.algo, n, p, fused=True), build(args.algo, n, p, fused=True)
    stats = compile_population(compiled, "update", backend=args.backend)
    start = time.perf_counter()
    compiled.gradient_step(batch.clone())
    first = time.perf_counter() - start
    assert stats.fallback is None, stats.fallback
    floor = FLOORS[args.algo](n, p)
    sides = {
        "fused": lambda: fused.gradient_step(batch.clone()),
        "compiled": lambda: compiled.gradient_step(batch.clone()),
        "floor": lambda: floor(batch),
    }
    rates: dict[str, list[float]] = {k: [] for k in sides}
    for _ in range(args.rounds):
        for key, fn in sides.items():
            rates[key].append(timed(fn, args.steps, args.warmup))
    return n, step_flops(args.algo, n, p), {k: 1e3 / statistics.median(v) for k, v in rates.items()}, first


if __name__ == "__main__":
    main()
