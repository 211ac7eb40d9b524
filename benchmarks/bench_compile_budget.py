"""Does ``train.compile: update`` pay on a recipe's budget, compile time included?

For each recipe, two short runs of ``pbrl train`` as separate processes, one after the other:
``train.compile=false`` and ``train.compile=update`` (inductor's cache in a fresh folder, so the
compile is cold: what a user's first run pays). From each run's ``summary.json``:

- the eager update step's time, and the compiled one's after its first call;
- the compile overhead: the first compiled call less one compiled step;
- the break-even: update steps after which the compiled run has caught up with eager
  (overhead / saving per step), beside the recipe's planned update steps
  (iterations x epochs x minibatches per member).

``train.compile: auto`` (the default) compiles PPO where the planned steps exceed
``PopulationPPO.COMPILE_BREAK_EVEN``; this prints the measurement that
threshold comes from.

    python benchmarks/bench_compile_budget.py                         # the PPO recipes below, 6 iterations each
    python benchmarks/bench_compile_budget.py --recipes ppo/pendulum --iterations 4
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# the PPO recipes, each as the campaigns run it (the batched engine's halfcheetah and humanoid)
RECIPES = {
    "ppo/pendulum": [],
    "ppo/halfcheetah": ["env.name=halfcheetah"],
    "ppo/humanoid": [],
    "ppo/quadruped_terrain_cpu": [],
    "ppo/shadow_hand_cpu": [],
    "ppo/franka_nut_pick_cpu": [],
    "ppo/dmc_cheetah_run": [],
}


def planned(recipe: str, overrides: list[str]) -> dict:
    """The recipe's update steps per iteration and its planned iterations (as a run counts them)."""
    from pbrl_torchrl.recipes.catalog import resolve_config_path
    from pbrl_torchrl.recipes.config import load_config
    from pbrl_torchrl.recipes.run import planned_update_steps, total_iterations

    cfg = load_config(resolve_config_path(recipe), overrides)
    return {
        "frames_per_member": cfg.env.envs_per_member * cfg.horizon,
        "steps_per_iteration": planned_update_steps(cfg, 1),
        "iterations": total_iterations(cfg),
    }


def run(recipe: str, overrides: list[str], mode: str, env_steps: int, cache: Path, threads: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            "-c",
            "from pbrl_torchrl.cli import main; main()",
            "train",
            recipe,
            *overrides,
            f"train.total_env_steps={env_steps}",
            f"train.compile={mode}",
            f"train.run_dir={tmp}/run",
            f"train.threads={threads}",
            "train.rollout_view=false",
            "train.logger=csv",
            "train.checkpoint_every=0",
        ]
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(cache), "OMP_NUM_THREADS": str(threads)}
        start = time.perf_counter()
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        (summary_file,) = Path(tmp).rglob("summary.json")  # run_dir is the root of the run's own folder
        summary = json.loads(summary_file.read_text())
    summary["process_wall_s"] = wall
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipes", nargs="+", default=list(RECIPES))
    parser.add_argument("--iterations", type=int, default=6, help="iterations per short run")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    rows = []
    print(
        "| recipe | steps/iteration | eager ms/step | compiled ms/step | ratio | compile overhead s "
        "| break-even steps | planned steps | planned / break-even |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for recipe in args.recipes:
        overrides = RECIPES.get(recipe, [])
        plan = planned(recipe, overrides)
        env_steps = args.iterations * plan["frames_per_member"]
        steps = args.iterations * plan["steps_per_iteration"]
        with tempfile.TemporaryDirectory() as cache:
            eager = run(recipe, overrides, "false", env_steps, Path(cache), args.threads)
            compiled = run(recipe, overrides, "update", env_steps, Path(cache), args.threads)
        update_e = eager["time_split"]["update"] * eager["wall_time_s"]
        update_c = compiled["time_split"]["update"] * compiled["wall_time_s"]
        first = compiled["compile"]["first_step_s"]
        step_e = update_e / steps
        step_c = (update_c - first) / (steps - 1)
        overhead = first - step_c
        saving = step_e - step_c
        break_even = overhead / saving if saving > 0 else float("inf")
        planned_steps = plan["iterations"] * plan["steps_per_iteration"]
        row = {
            "recipe": recipe,
            **plan,
            "eager_ms_per_step": 1e3 * step_e,
            "compiled_ms_per_step": 1e3 * step_c,
            "ratio": step_c / step_e,
            "compile_overhead_s": overhead,
            "compile_s": compiled["compile"]["compile_s"],
            "graphs": compiled["compile"]["graphs"],
            "fallback": compiled["compile"]["fallback"],
            "break_even_steps": break_even,
            "planned_steps": planned_steps,
            "process_wall_s": {"eager": eager["process_wall_s"], "compiled": compiled["process_wall_s"]},
        }
        rows.append(row)
        print(
            f"| {recipe} | {plan['steps_per_iteration']} | {row['eager_ms_per_step']:.2f} | "
            f"{row['compiled_ms_per_step']:.2f} | {row['ratio']:.2f}x | {overhead:.1f} | {break_even:.0f} | "
            f"{planned_steps} | {planned_steps / break_even:.1f} |",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
