"""Env-steps/s of the batched engine vs TorchRL GymEnv, gymnasium SyncVectorEnv and raw mujoco physics.

Every (implementation, task, B) runs in a fresh subprocess, so each gets its own peak-RSS reading
and none inherits another's threads or memory. All loops use uniformly random actions and reset
finished episodes (the raw loops reset to the model defaults on the task's termination rule).

  python benchmarks/bench_engine.py                        # Humanoid and Ant, B in 64 256 1024
  python benchmarks/bench_engine.py --seconds 1 --sizes 64  # quick look

Rows:
  engine          pbrl_torchrl MujocoBatchEnv (make_env), TorchRL step_and_maybe_reset loop
  torchrl-gymenv  torchrl.envs.GymEnv("<Task>-v5", num_envs=B): gymnasium AsyncVectorEnv, B processes
  gym-syncvec     gymnasium.vector.SyncVectorEnv of B gymnasium.make("<Task>-v5"), numpy loop
  raw-batch       mujoco.batch.Batch on gymnasium's XML: write ctrl, step(nstep=5), reset fallen (the limit)
  raw-rollout     mujoco.rollout.Rollout, one 5-substep rollout call per env step (state in, state out)
"env-steps per CPU-s" divides by the CPU time the run used (all its threads and child processes):
on a shared machine it is the steadier comparison, since other users' load changes wall-clock rates.
"wall time in MuJoCo calls" (engine and raw-batch rows) is measured inside the run itself: for the
engine it is the share of each step that physics takes, i.e. the engine's rate as a fraction of a
physics-only loop under the same conditions.
Peak RSS is the worker's own peak plus its child processes' peaks (children share pages, so the
sum over-counts GymEnv's memory).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from datetime import datetime, timezone

GYM_IDS = {"humanoid": "Humanoid-v5", "ant": "Ant-v5", "halfcheetah": "HalfCheetah-v5"}
XML = {"humanoid": "humanoid.xml", "ant": "ant.xml", "halfcheetah": "half_cheetah.xml"}
HEALTHY_Z = {"humanoid": (1.0, 2.0), "ant": (0.2, 1.0), "halfcheetah": (-float("inf"), float("inf"))}
IMPLS = ("engine", "torchrl-gymenv", "gym-syncvec", "raw-batch", "raw-rollout")


# ----------------------------------------------------------------------------- workers
def _children_cpu_s() -> float:
    """user+sys CPU seconds of this process's live children (GymEnv's workers), from /proc."""
    me, tick, total = os.getpid(), os.sysconf("SC_CLK_TCK"), 0.0
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            if int(fields[1]) == me:
                total += (int(fields[11]) + int(fields[12])) / tick
        except (OSError, ValueError, IndexError):
            continue
    return total


_IN_MUJOCO = [0.0]  # wall seconds spent inside mujoco.batch.Batch calls (see _instrument_batch)


def _instrument_batch() -> None:
    """Times Batch.step/reset/forward, so a run reports the share of its wall time spent in physics."""
    import mujoco.batch

    for name in ("step", "reset", "forward"):
        original = getattr(mujoco.batch.Batch, name)

        def timed(self, *args, _original=original, **kwargs):
            t = time.perf_counter()
            try:
                return _original(self, *args, **kwargs)
            finally:
                _IN_MUJOCO[0] += time.perf_counter() - t

        setattr(mujoco.batch.Batch, name, timed)


def _timed(step, seconds: float, warmup: int) -> tuple[int, float, float]:
    """Runs ``step`` for ``seconds``; returns (steps, wall seconds, CPU seconds incl. threads and children)."""
    for _ in range(warmup):
        step()
    n, t0, c0, k0 = 0, time.perf_counter(), time.process_time(), _children_cpu_s()
    _IN_MUJOCO[0] = 0.0
    while True:
        step()
        n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return n, elapsed, time.process_time() - c0 + _children_cpu_s() - k0


def _run_engine(task: str, b: int, seconds: float, warmup: int, nthread: int | None) -> tuple[int, float, float]:
    import torch

    from pbrl_torchrl.envs import make_env

    torch.manual_seed(0)
    env = make_env(task, num_envs=b, seed=0, nthread=nthread)
    state = {"td": env.reset()}

    def step() -> None:
        td = state["td"]
        td["action"] = env.action_spec.rand()
        _, state["td"] = env.step_and_maybe_reset(td)

    return _timed(step, seconds, warmup)


def _run_gymenv(task: str, b: int, seconds: float, warmup: int, nthread: int | None) -> tuple[int, float, float]:
    from torchrl.envs import GymEnv

    env = GymEnv(GYM_IDS[task], num_envs=b)
    state = {"td": env.reset()}

    def step() -> None:
        td = state["td"]
        td["action"] = env.action_spec.rand()
        _, state["td"] = env.step_and_maybe_reset(td)

    try:
        return _timed(step, seconds, warmup)
    finally:
        env.close()


def _run_syncvec(task: str, b: int, seconds: float, warmup: int, nthread: int | None) -> tuple[int, float, float]:
    import gymnasium
    import numpy as np

    env = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(GYM_IDS[task])] * b)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    low, high = env.single_action_space.low, env.single_action_space.high

    def step() -> None:
        env.step(rng.uniform(low, high, size=(b, low.size)).astype(np.float32))

    return _timed(step, seconds, warmup)


def _plain_model(task: str):
    """gymnasium's own model, loaded as gymnasium does (no torch import, so RSS stays honest)."""
    import gymnasium
    import mujoco

    return mujoco.MjModel.from_xml_path(
        os.path.join(os.path.dirname(gymnasium.__file__), "envs/mujoco/assets", XML[task])
    )


def _nthread(nthread: int | None, b: int) -> int:
    return min(nthread or len(os.sched_getaffinity(0)), b)


def _run_raw_batch(task: str, b: int, seconds: float, warmup: int, nthread: int | None) -> tuple[int, float, float]:
    import mujoco.batch
    import numpy as np

    model = _plain_model(task)
    batch = mujoco.batch.Batch(model, b, _nthread(nthread, b))
    qpos, ctrl = batch.bind("qpos"), batch.bind("ctrl")
    batch.reset()
    rng = np.random.default_rng(0)
    low, high = model.actuator_ctrlrange.T
    lo_z, hi_z = HEALTHY_Z[task]

    def step() -> None:
        ctrl[:] = rng.uniform(low, high, size=(b, model.nu))
        batch.step(nstep=5)
        z = qpos[:, 2]
        fallen = np.flatnonzero(~((lo_z < z) & (z < hi_z)))
        if fallen.size:
            batch.reset(fallen)

    return _timed(step, seconds, warmup)


def _run_raw_rollout(task: str, b: int, seconds: float, warmup: int, nthread: int | None) -> tuple[int, float, float]:
    import mujoco
    import mujoco.rollout
    import numpy as np

    model = _plain_model(task)
    n = _nthread(nthread, b)
    datas = [mujoco.MjData(model) for _ in range(n)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    init = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, datas[0], init, spec)
    state = {"x": np.tile(init, (b, 1))}
    rng = np.random.default_rng(0)
    low, high = model.actuator_ctrlrange.T
    lo_z, hi_z = HEALTHY_Z[task]
    qpos_at = 1  # FULLPHYSICS = time, qpos, qvel, act, ... : qpos starts after time
    roller = mujoco.rollout.Rollout(nthread=n)

    def step() -> None:
        control = rng.uniform(low, high, size=(b, 1, model.nu))  # held for the 5 substeps
        out, _ = roller.rollout([model] * b, datas, state["x"], control, nstep=5)
        x = out[:, -1].copy()
        z = x[:, qpos_at + 2]
        fallen = ~((lo_z < z) & (z < hi_z))
        x[fallen] = init
        state["x"] = x

    try:
        return _timed(step, seconds, warmup)
    finally:
        roller.close()


RUNNERS = {
    "engine": _run_engine,
    "torchrl-gymenv": _run_gymenv,
    "gym-syncvec": _run_syncvec,
    "raw-batch": _run_raw_batch,
    "raw-rollout": _run_raw_rollout,
}


def _children_peak_rss_kib() -> int:
    """Sum of child processes' peak RSS (VmHWM), read from /proc (0 where unavailable)."""
    me, total = os.getpid(), 0
    try:
        pids = [p for p in os.listdir("/proc") if p.isdigit()]
    except OSError:
        return 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid != me:
                continue
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmHWM:"):
                        total += int(line.split()[1])
        except (OSError, ValueError, IndexError):
            continue
    return total


def worker(impl: str, task: str, b: int, seconds: float, warmup: int, nthread: int | None, torch_threads: int) -> dict:
    t0 = time.perf_counter()
    if impl in ("engine", "torchrl-gymenv") and torch_threads > 0:
        import torch

        torch.set_num_threads(torch_threads)
    child_rss: list[int] = []
    runner = RUNNERS[impl]
    if impl in ("engine", "raw-batch"):
        _instrument_batch()
    # children's peak is read while they are still alive (inside the runner, just before close)
    if impl == "torchrl-gymenv":
        import torchrl.envs

        original_close = torchrl.envs.GymEnv.close

        def close(self, *a, **k):
            child_rss.append(_children_peak_rss_kib())
            return original_close(self, *a, **k)

        torchrl.envs.GymEnv.close = close
    steps, elapsed, cpu = runner(task, b, seconds, warmup, nthread)
    self_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "impl": impl,
        "task": task,
        "B": b,
        "env_steps_per_s": steps * b / elapsed,
        "env_steps_per_cpu_s": steps * b / cpu,
        "in_mujoco": _IN_MUJOCO[0] / elapsed if impl in ("engine", "raw-batch") else None,
        "steps": steps,
        "seconds": elapsed,
        "wall_s": time.perf_counter() - t0,
        "peak_rss_mib": (self_kib + (child_rss[0] if child_rss else 0)) / 1024,
    }


# ----------------------------------------------------------------------------- driver
def _run_one(args, impl: str, task: str, b: int) -> dict:
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        impl,
        task,
        str(b),
        "--seconds",
        str(args.seconds),
        "--warmup",
        str(args.warmup),
        "--torch-threads",
        str(args.torch_threads),
    ]
    if args.nthread:
        cmd += ["--nthread", str(args.nthread)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["?"]
        return {"impl": impl, "task": task, "B": b, "error": tail[0][:120]}
    return json.loads(lines[-1])


def _table(rows: list[dict]) -> str:
    out = [
        "| task | B | implementation | env-steps/s | % of raw-batch | x TorchRL GymEnv | env-steps per CPU-s "
        "| % of raw-batch (CPU) | wall time in MuJoCo calls | peak RSS (MiB) |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    by_key = {(r["task"], r["B"], r["impl"]): r for r in rows}
    for r in rows:
        raw = by_key.get((r["task"], r["B"], "raw-batch"), {})
        gym = by_key.get((r["task"], r["B"], "torchrl-gymenv"), {})
        if "error" in r or "skipped" in r:
            out.append(
                f"| {r['task']} | {r['B']} | {r['impl']} | {r.get('skipped') or 'error: ' + r['error']} | | | | | | |"
            )
            continue
        sps = r["env_steps_per_s"]
        pct = f"{100 * sps / raw['env_steps_per_s']:.0f}%" if "env_steps_per_s" in raw else ""
        vs = f"{sps / gym['env_steps_per_s']:.1f}x" if "env_steps_per_s" in gym else ""
        cps = r["env_steps_per_cpu_s"]
        cpct = f"{100 * cps / raw['env_steps_per_cpu_s']:.0f}%" if "env_steps_per_cpu_s" in raw else ""
        share = f"{100 * r['in_mujoco']:.0f}%" if r.get("in_mujoco") is not None else ""
        out.append(
            f"| {r['task']} | {r['B']} | {r['impl']} | {sps:,.0f} | {pct} | {vs} | {cps:,.0f} | {cpct} "
            f"| {share} | {r['peak_rss_mib']:,.0f} |"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["humanoid", "ant"], choices=sorted(GYM_IDS))
    p.add_argument("--sizes", nargs="+", type=int, default=[64, 256, 1024])
    p.add_argument("--impls", nargs="+", default=list(IMPLS), choices=IMPLS)
    p.add_argument("--seconds", type=float, default=3.0, help="timed duration of each run")
    p.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="runs per row (GymEnv: one), interleaved; the fastest is kept (shared CPUs)",
    )
    p.add_argument("--nthread", type=int, default=None, help="simulation threads (default: all usable CPUs)")
    p.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch intra-op threads in torch-using rows (0: torch's default); small batched ops "
        "gain nothing from more, and they would compete with the simulation threads",
    )
    p.add_argument("--gymenv-max-b", type=int, default=256, help="skip GymEnv above this B (it starts B processes)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds before a run is abandoned")
    p.add_argument("--json", type=str, default=None, help="also write the rows to this JSON file")
    p.add_argument("--worker", nargs=3, metavar=("IMPL", "TASK", "B"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        impl, task, b = args.worker
        print(
            json.dumps(worker(impl, task, int(b), args.seconds, args.warmup, args.nthread, args.torch_threads)),
            flush=True,
        )
        return

    keys = [(task, b, impl) for task in args.tasks for b in args.sizes for impl in args.impls]
    runs: dict[tuple, list[dict]] = {k: [] for k in keys}
    # repeats interleave, so a burst of load hits one run, not one row; GymEnv (B processes, slow to
    # start and to leave) runs once, after everything else, so its load does not spill into other rows
    plan = [(rep, k) for rep in range(args.repeats) for k in keys if k[2] != "torchrl-gymenv"]
    plan += [(0, k) for k in keys if k[2] == "torchrl-gymenv" and k[1] <= args.gymenv_max_b]
    for rep, (task, b, impl) in plan:
        run = _run_one(args, impl, task, b)
        runs[(task, b, impl)].append(run)
        shown = f"{run['env_steps_per_s']:,.0f} env-steps/s" if "env_steps_per_s" in run else run.get("error")
        print(f"# rep {rep} {task} B={b} {impl}: {shown}", file=sys.stderr, flush=True)
    rows = []
    for task, b, impl in keys:
        done = runs[(task, b, impl)]
        ok = [r for r in done if "env_steps_per_s" in r]
        if ok:
            rows.append(max(ok, key=lambda r: r["env_steps_per_s"]))
        elif done:
            rows.append(done[-1])
        else:
            rows.append(
                {"impl": impl, "task": task, "B": b, "skipped": f"skipped (B > --gymenv-max-b {args.gymenv_max_b})"}
            )
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(
        f"\nbench_engine.py, {stamp}, {len(os.sched_getaffinity(0))} usable CPUs, "
        f"{args.seconds:g} s per run, best of {args.repeats}, torch threads {args.torch_threads or 'default'}, "
        f"load average {os.getloadavg()[0]:.2f}\n"
    )
    print(_table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
