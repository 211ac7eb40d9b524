"""End-to-end aggregate env frames/s doing SB3-PPO-default update work per frame, side by side:

- ``pbrl``: PBRL-PPO, n members (default 8) in one process, 2048 frames per member per iteration,
  10 epochs, minibatch 64 per member, MLP [64, 64] tanh (SB3's defaults), on ``--env``.
- ``torchrl-procs``: n separate single-agent TorchRL PPO runs (GymEnv, ClipPPOLoss, GAE, Adam;
  the same settings) as n concurrent processes: a population done by hand.
- ``sb3``: Stable-Baselines3 PPO (defaults: n_steps 2048 per env, 10 epochs, batch 64) with 8 envs.

    python benchmarks/bench_end_to_end.py --iterations 2            # all three, markdown table
    python benchmarks/bench_end_to_end.py --only pbrl --env halfcheetah   # the batched engine's task
Requires the benchmark extra for sb3: pip install -e .[bench]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings

from pbrl_torchrl.objectives.spec import AlgorithmSpec

warnings.filterwarnings("ignore")


def run_pbrl(
    env_name: str,
    members: int,
    iterations: int,
    envs_per_member: int,
    threads: int,
    fused: bool = True,
    compile_mode=False,
    planned_env_steps: int = 1_000_000,
) -> dict:
    import torch

    torch.set_num_threads(threads)
    from torchrl.collectors import Collector

    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.objectives.compile import compile_population
    from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, minibatch_split, ppo_hyperparameter_space
    from pbrl_torchrl.population import PerturbMutation, PopulationTrainer

    horizon = 2048 // envs_per_member
    env = make_env(env_name, num_envs=members * envs_per_member, seed=0)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.full_action_spec["action"].shape[-1]
    space = ppo_hyperparameter_space()
    settings = PPOSettings(
        hidden=[64, 64],
        activation="tanh",
        epochs=10,
        minibatch_size=64,
        initial_lr=3e-4,
        max_grad_norm=0.5,
        fused_update=fused,
    )
    ppo = PopulationPPO(
        AlgorithmSpec(
            members, obs_dim, act_dim, settings, space.sample(members, torch.Generator().manual_seed(0)), space=space
        )
    )
    # train.compile, compiled during the warm-up iteration; auto weighs a run of planned_env_steps
    # per member (10 epochs x 32 minibatches per 2048 frames), not this benchmark's few iterations
    planned_steps = -(-planned_env_steps // 2048) * settings.epochs * minibatch_split(2048, settings.minibatch_size)[1]
    stats = compile_population(ppo, compile_mode, planned_update_steps=planned_steps)
    pbt = PopulationTrainer(ppo, space, PerturbMutation(), n_start=10**12, n_evo=10**12)
    frames = members * envs_per_member * horizon
    collector = Collector(
        env,
        ppo.policy(),
        frames_per_batch=frames,
        total_frames=frames * (iterations + 1),
        auto_register_policy_transforms=False,
    )
    t_collect = t_update = 0.0
    start = last = None
    warmup_s = time.perf_counter()
    for i, batch in enumerate(collector):
        now = time.perf_counter()
        if i == 1:  # iteration 0 is warm-up (allocation, first vmap trace, compiling)
            start = last
            warmup_s = last - warmup_s
        if i >= 1:
            t_collect += now - last
        ppo.update(batch)
        pbt.step(batch)
        after = time.perf_counter()
        if i >= 1:
            t_update += after - now
        last = after
    collector.shutdown()
    wall = last - start
    return {
        "frames": frames * iterations,
        "wall_s": wall,
        "fps": frames * iterations / wall,
        "collect_s": t_collect,
        "update_s": t_update,
        "warmup_s": warmup_s,
        "compile": stats.as_dict() if compile_mode else None,
    }


def run_torchrl_single(env_id: str, iterations: int, seed: int) -> dict:
    """Plain single-agent TorchRL PPO with SB3's default settings (one env, 2048-step rollouts)."""
    import torch
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.collectors import Collector
    from torchrl.envs import Compose, DoubleToFloat, GymEnv, StepCounter, TransformedEnv
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    env = TransformedEnv(GymEnv(env_id), Compose(DoubleToFloat(), StepCounter()))
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    actor_net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=[64, 64], activation_class=nn.Tanh),
        NormalParamExtractor(),
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=env.action_spec,
        distribution_class=TanhNormal,
        return_log_prob=True,
    )
    critic = ValueOperator(
        MLP(in_features=obs_dim, out_features=1, num_cells=[64, 64], activation_class=nn.Tanh), in_keys=["observation"]
    )
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.0, critic_coeff=0.5, loss_critic_type="l2")
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    collector = Collector(env, actor, frames_per_batch=2048, total_frames=2048 * (iterations + 1))
    start = None
    for i, batch in enumerate(collector):
        with torch.no_grad():
            gae(batch)
        flat = batch.reshape(-1)
        for _ in range(10):
            for idx in torch.randperm(flat.numel()).split(64):
                out = loss(flat[idx])
                total = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optim.step()
        if i == 0:  # timing starts after the warm-up iteration: it covers collection + update
            start = time.perf_counter()
    collector.shutdown()
    wall = time.perf_counter() - start
    return {"frames": 2048 * iterations, "wall_s": wall, "fps": 2048 * iterations / wall}


def run_torchrl_procs(env_id: str, members: int, iterations: int) -> dict:
    start = time.perf_counter()
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--only",
                "torchrl-single",
                "--gym-id",
                env_id,
                "--iterations",
                str(iterations),
                "--seed",
                str(i),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        for i in range(members)
    ]
    results = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    wall = time.perf_counter() - start
    frames = sum(r["frames"] for r in results)
    # each process excludes its own warm-up iteration; the aggregate rate sums the per-process rates
    return {"frames": frames, "wall_s": wall, "fps": sum(r["fps"] for r in results)}


def run_sb3(env_id: str, iterations: int, threads: int) -> dict:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(threads)
    env = make_vec_env(env_id, n_envs=8, seed=0)
    model = PPO("MlpPolicy", env, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=8 * 2048)  # warm-up update
    start = time.perf_counter()
    model.learn(total_timesteps=8 * 2048 * iterations, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    return {"frames": 8 * 2048 * iterations, "wall_s": wall, "fps": 8 * 2048 * iterations / wall}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="gym:HalfCheetah-v5", help="pbrl env name (gym:<id> or a batched-engine task)")
    parser.add_argument("--gym-id", default="HalfCheetah-v5", help="gymnasium id for the torchrl/sb3 baselines")
    parser.add_argument("--members", type=int, default=8)
    parser.add_argument("--envs-per-member", type=int, default=8)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--only", choices=["pbrl", "torchrl-procs", "torchrl-single", "sb3"], default=None)
    parser.add_argument(
        "--engine-env", default="halfcheetah", help="also run PBRL on this batched-engine task ('' to skip)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--vmapped-loss",
        action="store_true",
        help="PBRL with TorchRL's ClipPPOLoss under vmap (ppo.fused_update=false)",
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads for pbrl and sb3 (the n TorchRL processes use 1 each)"
    )
    parser.add_argument(
        "--compile",
        default=None,
        choices=["false", "auto", "update", "all"],
        help="train.compile for PBRL (default: the config's default, recipes/config.py TrainConfig)",
    )
    parser.add_argument(
        "--planned-env-steps",
        type=int,
        default=1_000_000,
        help="the run length train.compile=auto weighs, env steps per member (default: 1M, RL Zoo's HalfCheetah budget)",
    )
    args = parser.parse_args()
    if args.compile is None:
        from pbrl_torchrl.recipes.config import TrainConfig

        args.compile = TrainConfig().compile
    args.compile = False if args.compile == "false" else args.compile
    if args.only == "torchrl-single":
        print(json.dumps(run_torchrl_single(args.gym_id, args.iterations, args.seed)))
        return
    rows = {}
    if args.only in (None, "pbrl", "pbrl-both"):
        loss = (", vmapped TorchRL loss" if args.vmapped_loss else "") + (
            f", train.compile={args.compile}" if args.compile else ""
        )
        rows[f"PBRL-PPO n={args.members} ({args.env}, one process{loss})"] = run_pbrl(
            args.env,
            args.members,
            args.iterations,
            args.envs_per_member,
            args.threads,
            fused=not args.vmapped_loss,
            compile_mode=args.compile,
            planned_env_steps=args.planned_env_steps,
        )
    if args.only is None and args.engine_env:
        rows[f"PBRL-PPO n={args.members} ({args.engine_env}: batched engine, one process{loss})"] = run_pbrl(
            args.engine_env,
            args.members,
            args.iterations,
            args.envs_per_member,
            args.threads,
            fused=not args.vmapped_loss,
            compile_mode=args.compile,
            planned_env_steps=args.planned_env_steps,
        )
    if args.only in (None, "torchrl-procs"):
        rows[f"{args.members} x TorchRL PPO ({args.gym_id}), {args.members} processes"] = run_torchrl_procs(
            args.gym_id, args.members, args.iterations
        )
    if args.only in (None, "sb3"):
        rows[f"SB3 PPO, 8 envs ({args.gym_id}), one agent"] = run_sb3(args.gym_id, args.iterations, args.threads)
    print("| setup | frames timed | wall (s) | aggregate frames/s |")
    print("|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['frames']} | {r['wall_s']:.1f} | {r['fps']:.0f} |")
    for name, r in rows.items():
        if "collect_s" in r:
            print(
                f"\n{name}: collect {r['collect_s']:.1f} s, update {r['update_s']:.1f} s; warm-up iteration {r['warmup_s']:.1f} s"
                + (
                    f" (compiled {r['compile']['graphs']} graph(s), {r['compile']['compile_s']:.1f} s in the compiler)"
                    if r["compile"]
                    else ""
                )
            )


if __name__ == "__main__":
    main()
