"""Physics-only throughput: the MuJoCo Warp backend vs the CPU engine (``mujoco.batch``), same model and B.

Both backends run the task's Warp-compatible model (``warp_model=True``: e.g. Humanoid's Newton
solver), stepped ``frame_skip`` substeps per env step with random controls written into
``views["ctrl"]``: what ``MujocoBatchEnv`` asks of its physics each step, without the task math.

    python benchmarks/bench_warp_cpu.py                               # this CPU: warp-cpu vs mjbatch
    python benchmarks/bench_warp_cpu.py --device cuda --backends warp --num-envs 1024 4096 16384

The second form is what benchmarks/gpu_check.sh runs for its table. Warp kernels are compiled on
first use (cached in ~/.cache/warp); the warm-up steps keep that out of the timing.
"""

from __future__ import annotations

import argparse
import time

import torch

from pbrl_torchrl.envs.engine.backends import make_physics
from pbrl_torchrl.envs.tasks import AntTask, HalfCheetahTask, HumanoidTask

TASKS = {"humanoid": HumanoidTask, "ant": AntTask, "halfcheetah": HalfCheetahTask}


def measure(
    task_name: str, backend: str, num_envs: int, device: str, steps: int, warmup: int, nthread: int | None
) -> float:
    """Env steps per second (num_envs * steps / wall time) of ``physics.step(frame_skip)``."""
    task = TASKS[task_name]()
    _, physics, _ = make_physics(task, num_envs, backend, device, nthread, warp_model=True)
    physics.reset(None)
    physics.forward(None)
    ctrl = physics.views["ctrl"]
    lo, hi = (
        torch.as_tensor(c.copy(), dtype=torch.float64, device=ctrl.device) for c in physics.model.actuator_ctrlrange.T
    )
    g = torch.Generator(device=ctrl.device).manual_seed(0)

    def one() -> None:
        ctrl.copy_(lo + (hi - lo) * torch.rand(ctrl.shape, generator=g, dtype=torch.float64, device=ctrl.device))
        physics.step(task.frame_skip)

    for _ in range(warmup):
        one()
    if ctrl.device.type == "cuda":
        torch.cuda.synchronize(ctrl.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        one()
    if ctrl.device.type == "cuda":
        torch.cuda.synchronize(ctrl.device)
    return num_envs * steps / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="humanoid", choices=sorted(TASKS))
    p.add_argument("--num-envs", type=int, nargs="+", default=[64, 256])
    p.add_argument("--backends", nargs="+", default=["mjbatch", "warp"], choices=["mjbatch", "warp"])
    p.add_argument("--device", default="cpu", help="warp's device (mjbatch always runs on the CPU)")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--nthread", type=int, default=None, help="mjbatch threads (default: every usable core)")
    a = p.parse_args()
    torch.set_num_threads(1)
    if a.device.startswith("cuda"):
        print(f"device: {torch.cuda.get_device_name(torch.device(a.device))}")
    print(
        f"{'task':<10} {'B':>6} "
        + " ".join(f"{b + ' steps/s':>16}" for b in a.backends)
        + ("  warp/mjbatch" if len(a.backends) == 2 else "")
    )
    for b in a.num_envs:
        rates = [measure(a.task, name, b, a.device, a.steps, a.warmup, a.nthread) for name in a.backends]
        ratio = f"  {rates[1] / rates[0]:.3f}" if len(rates) == 2 else ""
        print(f"{a.task:<10} {b:>6} " + " ".join(f"{r:>16,.0f}" for r in rates) + ratio, flush=True)


if __name__ == "__main__":
    main()
