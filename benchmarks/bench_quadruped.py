"""quadruped_terrain throughput vs the raw physics loop on the same model, and a Rerun rollout view.

    .venv/bin/python benchmarks/bench_quadruped.py --envs 256 1024 --steps 50
    .venv/bin/python benchmarks/bench_quadruped.py --view runs/quadruped_view.rrd   # one env on the terrain

Env: ``make_env("quadruped_terrain")`` stepped with random actions (task math, sensors, height scan,
curriculum resets, TensorDict output). Raw: ``mujoco.batch.Batch.step(nstep=frame_skip)`` on the
compiled model with constant controls, no Python per step. Both single physics thread by default.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pbrl_torchrl.envs import make_env


def bench(num_envs: int, steps: int, nthread: int, warmup: int = 5) -> dict:
    env = make_env("quadruped_terrain", num_envs=num_envs, seed=0, nthread=nthread, action_mode="unit")
    td = env.reset()
    g = torch.Generator().manual_seed(0)

    def run(n):
        nonlocal td
        for _ in range(n):
            td["action"] = torch.rand(num_envs, 12, generator=g) * 2 - 1
            _, td = env.step_and_maybe_reset(td)

    run(warmup)
    t0 = time.perf_counter()
    run(steps)
    env_sps = steps * num_envs / (time.perf_counter() - t0)
    batch = env.physics.batch  # the same compiled model and simulations
    batch.step(nstep=env.frame_skip)
    t0 = time.perf_counter()
    for _ in range(steps):
        batch.step(nstep=env.frame_skip)
    raw_sps = steps * num_envs / (time.perf_counter() - t0)
    return {
        "B": num_envs,
        "env_steps_per_s": env_sps,
        "raw_env_steps_per_s": raw_sps,
        "raw_physics_steps_per_s": raw_sps * env.frame_skip,
        "ratio": env_sps / raw_sps,
    }


def write_view(path: str, steps: int = 150) -> None:
    """One env walking with a fixed trotting-like open-loop action, logged with MjcfRolloutLogger."""
    import rerun as rr

    from pbrl_torchrl.envs.tasks.quadruped_terrain import go1_xml_path
    from pbrl_torchrl.logging.mjcf_view import MjcfRolloutLogger, heightfield_mesh

    env = make_env(
        "quadruped_terrain",
        num_envs=1,
        seed=0,
        nthread=1,
        action_mode="unit",
        max_init_level=3,
        terrain=dict(num_levels=5, tile_size=4.0, border=1.0),
    )
    rec = rr.RecordingStream("pbrl_torchrl", recording_id="quadruped_rollout_view")
    rec.save(path)
    terrain = env.task.terrain_map
    rec.log("world/terrain", heightfield_mesh(terrain.heights, terrain.config.horizontal_scale, stride=1), static=True)
    view = MjcfRolloutLogger(rec, go1_xml_path(), prefix="world/robot", timeline="step")
    td = env.reset()
    for t in range(steps):
        phase = 2 * np.pi * t * env.dt * 2.0
        a = np.zeros(12)
        a[[1, 10]] = 0.6 * np.sin(phase)
        a[[4, 7]] = -0.6 * np.sin(phase)
        td["action"] = torch.tensor(a, dtype=torch.float32)[None]
        _, td = env.step_and_maybe_reset(td)
        view.log_step(t, env.physics.views["qpos"][0].numpy())
        rec.log("world/terrain_level", rr.Scalars(float(td["info", "terrain_level"][0])))
    rec.flush()
    print(f"wrote {path} ({steps} steps)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--envs", type=int, nargs="+", default=[256, 1024])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--nthread", type=int, default=1)
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--view", default=None, help="write a Rerun rollout view (.rrd) instead of benchmarking")
    a = p.parse_args()
    torch.set_num_threads(a.torch_threads)
    if a.view:
        write_view(a.view)
        return
    print("| B | env steps/s | raw physics loop env steps/s (physics steps/s) | env / raw |")
    print("|---|---|---|---|")
    for b in a.envs:
        r = bench(b, a.steps, a.nthread)
        print(
            f"| {r['B']} | {r['env_steps_per_s']:,.0f} | {r['raw_env_steps_per_s']:,.0f} ({r['raw_physics_steps_per_s']:,.0f}) | {r['ratio']:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
