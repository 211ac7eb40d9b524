"""End-to-end off-policy throughput: PBRL-SAC (or -DDPG) with n members in one process against n
separate single-agent runs of Stable-Baselines3 and of TorchRL, as n concurrent processes.

Every side does the ``sac/halfcheetah_cpu`` recipe's work per member (``ddpg/halfcheetah_cpu``'s
with ``--algo ddpg``): 4 envs per agent, one gradient step per vectorized env step (4
transitions), batch 256, MLP [128, 128] ReLU, a 100k-transition replay, 1000 warm-up transitions
of uniform actions (not timed), Adam, soft targets (tau 0.02):

- ``pbrl``: ``PopulationSAC`` / ``PopulationDDPG`` (the package's defaults: the fused loss, n-step
  3 replay, eager unless ``--compile``) with TorchRL's ``Collector``, on ``--env`` (the batched
  engine's ``halfcheetah`` and gymnasium's ``HalfCheetah-v5``, the simulator the baselines step);
- ``torchrl``: TorchRL's own ``SACLoss`` (or ``TD3Loss``), ``SoftUpdate``, ``Collector`` and
  ``ReplayBuffer(LazyTensorStorage)`` on ``GymWrapper(gymnasium sync vector env of 4)``;
- ``sb3``: Stable-Baselines3 ``SAC`` (``TD3`` for ddpg) on ``make_vec_env(n_envs=4)``.

Aggregate env frames/s and gradient updates/s (one member's step on one batch counts one update)
are summed over the processes, each timed after its warm-up. One torch thread per process
(``--threads`` for PBRL's one process: the baselines' processes share all cores).

    python benchmarks/bench_offpolicy_end_to_end.py --seconds 60                 # all sides, markdown table
    python benchmarks/bench_offpolicy_end_to_end.py --algo ddpg --seconds 60
Requires the benchmark extra for sb3: pip install -e .[bench]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings

from pbrl_torchrl.objectives.spec import AlgorithmSpec

warnings.filterwarnings("ignore")

ENVS, BATCH, HIDDEN, BUFFER, WARMUP, TAU, GAMMA = 4, 256, [128, 128], 100_000, 1000, 0.02, 0.99


def run_pbrl(algo: str, env_name: str, members: int, seconds: float, compile_mode, threads: int = 1) -> dict:
    import torch

    torch.set_num_threads(threads)
    from torchrl.collectors import Collector

    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.objectives.compile import compile_population
    from pbrl_torchrl.objectives.ddpg import PopulationDDPG, ddpg_hyperparameter_space
    from pbrl_torchrl.objectives.sac import PopulationSAC, sac_hyperparameter_space
    from pbrl_torchrl.objectives.settings import DDPGSettings, SACSettings

    env = make_env(env_name, num_envs=members * ENVS, seed=0)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.full_action_spec["action"].shape[-1]
    common = dict(
        hidden=HIDDEN, activation="relu", batch_size=BATCH, buffer_size=BUFFER, epochs=1, gamma=GAMMA, tau=TAU
    )
    warmup_steps = WARMUP // ENVS  # per-env steps
    if algo == "sac":
        space = sac_hyperparameter_space()
        settings = SACSettings(**common, n_step=3, warmup_steps=warmup_steps)
        pop = PopulationSAC(
            AlgorithmSpec(
                members, obs_dim, act_dim, settings, space.defaults(members), envs_per_member=ENVS, space=space
            )
        )
    else:
        space = ddpg_hyperparameter_space()
        settings = DDPGSettings(**common, warmup_steps=warmup_steps)
        pop = PopulationDDPG(
            AlgorithmSpec(
                members, obs_dim, act_dim, settings, space.defaults(members), envs_per_member=ENVS, space=space
            )
        )
    stats = compile_population(pop, compile_mode, planned_update_steps=10**9) if compile_mode else None
    frames = members * ENVS
    collector = Collector(env, pop.policy(), frames_per_batch=frames, total_frames=-1)
    start, steps, updates_before = None, 0, 0
    for batch in collector:
        pop.update(batch)
        if start is None and pop.gradient_steps >= 20:  # warm-up, the first updates (and a compile) done
            start, updates_before = time.perf_counter(), pop.gradient_steps
        elif start is not None:
            steps += 1
            if time.perf_counter() - start >= seconds:
                break
    wall = time.perf_counter() - start
    collector.shutdown()
    updates = (pop.gradient_steps - updates_before) * members
    return {"frames": steps * frames, "updates": updates, "wall_s": wall, "compile": stats.as_dict() if stats else None}


def run_torchrl_single(algo: str, gym_id: str, seconds: float, seed: int) -> dict:
    """One TorchRL agent as TorchRL's docs build it: SACLoss/TD3Loss, SoftUpdate, Collector, ReplayBuffer."""
    import gymnasium as gym
    import torch
    from bench_offpolicy_update import torchrl_agent_step  # the same agent step as the update benchmark's loop
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.envs import DoubleToFloat, GymWrapper, TransformedEnv
    from torchrl.modules import MLP, Actor, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import SACLoss, SoftUpdate, TD3Loss

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    vector = gym.vector.SyncVectorEnv(  # in process, as SB3's DummyVecEnv; GymWrapper wants same-step resets
        [lambda: gym.make(gym_id)] * ENVS, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    env = TransformedEnv(GymWrapper(vector), DoubleToFloat())
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]

    def mlp(n_in, n_out):
        return MLP(in_features=n_in, out_features=n_out, num_cells=HIDDEN, activation_class=nn.ReLU)

    qvalue = ValueOperator(mlp(obs_dim + act_dim, 1), in_keys=["observation", "action"])
    if algo == "sac":
        net = nn.Sequential(mlp(obs_dim, 2 * act_dim), NormalParamExtractor())
        actor = ProbabilisticActor(
            TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=env.action_spec,
            distribution_class=TanhNormal,
        )
        loss = SACLoss(actor, qvalue, num_qvalue_nets=2, delay_qvalue=True)
        groups = {"actor": loss.actor_network_params, "qvalue": loss.qvalue_network_params, "alpha": [loss.log_alpha]}
        terms = ("loss_actor", "loss_qvalue", "loss_alpha")
    else:
        actor = Actor(nn.Sequential(mlp(obs_dim, act_dim), nn.Tanh()), spec=env.action_spec)
        loss = TD3Loss(actor, qvalue, bounds=(-1.0, 1.0), num_qvalue_nets=2, policy_noise=0.0)
        groups = {"actor": loss.actor_network_params, "qvalue": loss.qvalue_network_params}
        terms = ("loss_actor", "loss_qvalue")
    loss.make_value_estimator(gamma=GAMMA)
    updater = SoftUpdate(loss, tau=TAU)
    optims = [torch.optim.Adam(p.values(True, True) if hasattr(p, "values") else p, lr=3e-4) for p in groups.values()]
    buffer = ReplayBuffer(storage=LazyTensorStorage(BUFFER), batch_size=BATCH)
    collector = Collector(env, actor, frames_per_batch=ENVS, total_frames=-1, init_random_frames=WARMUP)
    start, frames, updates = None, 0, 0
    for batch in collector:
        buffer.extend(batch.reshape(-1))
        if len(buffer) < WARMUP:
            continue
        torchrl_agent_step(loss, optims, updater, terms, buffer.sample())
        if start is None and len(buffer) >= WARMUP + 20 * ENVS:
            start = time.perf_counter()
        elif start is not None:
            frames, updates = frames + ENVS, updates + 1
            if time.perf_counter() - start >= seconds:
                break
    wall = time.perf_counter() - start
    collector.shutdown()
    return {"frames": frames, "updates": updates, "wall_s": wall}


def run_sb3_single(algo: str, gym_id: str, seconds: float, seed: int) -> dict:
    import torch
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    env = make_vec_env(gym_id, n_envs=ENVS, seed=seed)
    kwargs = dict(
        learning_starts=WARMUP,
        batch_size=BATCH,
        buffer_size=BUFFER,
        tau=TAU,
        gamma=GAMMA,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs={"net_arch": HIDDEN, "activation_fn": torch.nn.ReLU},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    if algo == "ddpg":  # as PBRL-DDPG: the actor every step, no target smoothing
        kwargs.update(policy_delay=1, target_policy_noise=0.0)
    model = (SAC if algo == "sac" else TD3)("MlpPolicy", env, **kwargs)
    model.learn(total_timesteps=WARMUP + 20 * ENVS)  # warm-up: the random steps and the first updates

    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            return time.perf_counter() - start < seconds

    before_steps, before_updates = model.num_timesteps, model._n_updates
    start = time.perf_counter()
    model.learn(total_timesteps=10**9, reset_num_timesteps=False, callback=Stop())
    wall = time.perf_counter() - start
    return {"frames": model.num_timesteps - before_steps, "updates": model._n_updates - before_updates, "wall_s": wall}


def run_processes(side: str, algo: str, gym_id: str, members: int, seconds: float) -> dict:
    """``members`` concurrent single-agent processes; the rates are the sums of each one's rate."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--single", side, "--algo", algo, "--gym-id", gym_id]
            + ["--seconds", str(seconds), "--seed", str(i)],
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in range(members)
    ]
    results = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    return {
        "frames": sum(r["frames"] for r in results),
        "fps": sum(r["frames"] / r["wall_s"] for r in results),
        "ups": sum(r["updates"] / r["wall_s"] for r in results),
        "wall_s": max(r["wall_s"] for r in results),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--algo", choices=["sac", "ddpg"], default="sac")
    parser.add_argument("--members", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=60.0, help="timed seconds per side, after its warm-up")
    parser.add_argument("--env", nargs="+", default=["halfcheetah", "gym:HalfCheetah-v5"], help="pbrl's envs")
    parser.add_argument("--gym-id", default="HalfCheetah-v5", help="the baselines' gymnasium id")
    parser.add_argument("--sides", nargs="+", choices=["pbrl", "torchrl", "sb3"], default=["pbrl", "torchrl", "sb3"])
    parser.add_argument("--compile", default=None, choices=["update", "all"], help="train.compile for PBRL")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads for PBRL (the baselines' processes use 1 each)"
    )
    parser.add_argument("--single", choices=["torchrl", "sb3"], default=None, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.single:
        run = run_torchrl_single if args.single == "torchrl" else run_sb3_single
        print(json.dumps(run(args.algo, args.gym_id, args.seconds, args.seed)))
        return
    name = {"sac": "SAC", "ddpg": "DDPG"}[args.algo]
    rows = {}
    if "pbrl" in args.sides:
        for env_name in args.env:
            r = run_pbrl(args.algo, env_name, args.members, args.seconds, args.compile, args.threads)
            r.update(fps=r["frames"] / r["wall_s"], ups=r["updates"] / r["wall_s"])
            label = "batched engine" if not env_name.startswith("gym:") else "gymnasium"
            extra = (f", train.compile={args.compile}" if args.compile else "") + (
                f", {args.threads} threads" if args.threads != 1 else ""
            )
            rows[f"PBRL-{name} n={args.members} ({env_name}: {label}, one process{extra})"] = r
    baseline = {"sac": "SAC", "ddpg": "TD3 (policy_noise 0: DDPG with twin critics)"}[args.algo]
    if "torchrl" in args.sides:
        rows[f"{args.members} x TorchRL {baseline} ({args.gym_id}), {args.members} processes"] = run_processes(
            "torchrl", args.algo, args.gym_id, args.members, args.seconds
        )
    if "sb3" in args.sides:
        sb3 = {"sac": "SAC", "ddpg": "TD3"}[args.algo]
        rows[f"{args.members} x SB3 {sb3} ({args.gym_id}), {args.members} processes"] = run_processes(
            "sb3", args.algo, args.gym_id, args.members, args.seconds
        )
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    print("| setup | frames timed | aggregate env frames/s | aggregate updates/s |")
    print("|---|---:|---:|---:|")
    for label, r in rows.items():
        print(f"| {label} | {r['frames']} | {r['fps']:.0f} | {r['ups']:.0f} |")


if __name__ == "__main__":
    main()
