"""Env-steps/s of the manipulation tasks vs the raw physics loop on the same model.

    .venv/bin/python benchmarks/bench_manipulation.py --envs 64 --steps 50 --nthread 1

"raw" steps the compiled model with ``mujoco.batch.Batch.step(nstep=frame_skip)`` and fixed
controls (no Python per substep). "env" is the full TorchRL env step (Franka: PLAI, TSI torques
from batched Jacobians every ``ctrl_decimation`` substeps, success detector, reward terms, output
packing; Shadow Hand: smoothed position targets, goal bookkeeping).
"""

from __future__ import annotations

import argparse
import time

import mujoco.batch
import torch

from pbrl_torchrl.envs import make_env


def bench(name: str, envs: int, steps: int, nthread: int) -> dict:
    env = make_env(name, num_envs=envs, seed=0, nthread=nthread)
    base = getattr(env, "base_env", env)
    td = env.reset()
    g = torch.Generator().manual_seed(0)
    td["action"] = 2 * torch.rand(env.action_spec.shape, generator=g) - 1
    env.step_and_maybe_reset(td)  # warm-up
    t = time.perf_counter()
    for _ in range(steps):
        td["action"] = 2 * torch.rand(env.action_spec.shape, generator=g) - 1
        _, td = env.step_and_maybe_reset(td)
    env_rate = envs * steps / (time.perf_counter() - t)
    batch = mujoco.batch.Batch(base.mj_model, envs, nthread)
    batch.bind("ctrl")[:] = base.physics.views["ctrl"].numpy()
    batch.bind("qpos")[:] = base.physics.views["qpos"].numpy()
    batch.step(nstep=base.frame_skip)
    t = time.perf_counter()
    for _ in range(steps):
        batch.step(nstep=base.frame_skip)
    raw_rate = envs * steps / (time.perf_counter() - t)
    return {
        "task": name,
        "envs": envs,
        "env_steps_per_s": env_rate,
        "raw_steps_per_s": raw_rate,
        "ratio": env_rate / raw_rate,
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--nthread", type=int, default=1)
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--tasks", nargs="+", default=["franka_nut_pick", "shadow_hand"])
    a = p.parse_args()
    torch.set_num_threads(a.torch_threads)
    print(f"{'task':<18}{'envs':>6}{'env steps/s':>14}{'raw physics/s':>16}{'env/raw':>9}")
    for name in a.tasks:
        r = bench(name, a.envs, a.steps, a.nthread)
        print(
            f"{r['task']:<18}{r['envs']:>6}{r['env_steps_per_s']:>14.0f}{r['raw_steps_per_s']:>16.0f}{r['ratio']:>9.2f}"
        )


if __name__ == "__main__":
    main()
