"""Where one batched-engine step spends its time outside MuJoCo: TorchRL's ``step_and_maybe_reset``
loop on a task, with each stage of the engine wrapped in a timer (physics calls, the task's
observation / reward / termination, the output TensorDicts, resets) and TorchRL's own share as
the remainder. Actions are drawn in advance, so their sampling is not counted.

    python benchmarks/profile_engine_step.py --task humanoid --num-envs 256 --steps 300
"""

from __future__ import annotations

import argparse
import time

import torch


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="humanoid")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    torch.set_num_threads(1)
    from pbrl_torchrl.envs.registry import make_env

    env = make_env(args.task, num_envs=args.num_envs, seed=0)
    seconds: dict[str, float] = {}

    def timed(obj, name: str, label: str) -> None:
        original = getattr(obj, name)

        def wrapper(*a, **k):
            start = time.perf_counter()
            try:
                return original(*a, **k)
            finally:
                seconds[label] = seconds.get(label, 0.0) + time.perf_counter() - start

        setattr(obj, name, wrapper)

    for name in ("step", "reset", "forward"):
        timed(env.physics, name, f"MuJoCo: physics.{name}")
    for name in ("observation", "reward", "terminated", "pre_step", "reset_state", "randomize"):
        timed(env.task, name, f"task.{name}")
    for name in ("_step", "_reset", "_finish_step", "_output", "_reset_output", "_reset_envs", "_check_action"):
        timed(env, name, f"env.{name}")
    actions = [env.action_spec.rand() for _ in range(20)]
    td = env.reset()

    def run(steps: int) -> float:
        nonlocal td
        start = time.perf_counter()
        for i in range(steps):
            td.set("action", actions[i % len(actions)])
            _, td = env.step_and_maybe_reset(td)
        return time.perf_counter() - start

    run(30)
    seconds.clear()
    wall = run(args.steps)
    per_step = {k: 1e3 * v / args.steps for k, v in seconds.items()}
    mujoco = sum(v for k, v in per_step.items() if k.startswith("MuJoCo"))
    step_ms = 1e3 * wall / args.steps
    print(
        f"# {args.task}, B = {args.num_envs}, {args.steps} steps, {time.strftime('%Y-%m-%d %H:%M')}: "
        f"{args.steps * args.num_envs / wall:,.0f} env steps/s, {step_ms:.2f} ms per step"
    )
    print(f"# in MuJoCo {mujoco:.2f} ms ({mujoco / step_ms:.1%}), outside {step_ms - mujoco:.2f} ms")
    print("| stage (nested stages are inside their parents) | ms per step |\n|---|---:|")
    for k, v in sorted(per_step.items(), key=lambda kv: -kv[1]):
        print(f"| {k} | {v:.3f} |")
    torchrl = step_ms - per_step.get("env._step", 0.0) - per_step.get("env._reset", 0.0)
    print(f"| TorchRL around the env (step_and_maybe_reset minus _step and _reset) | {torchrl:.3f} |")


if __name__ == "__main__":
    main()
