"""What one evolution's fitness evaluation (``population.fitness.source: evaluation``) costs each
shipped recipe, against the training between two evolutions: the figures that choose each
recipe's ``population.fitness.episodes``.

For every recipe, in one process with one torch thread:

- training: the recipe trained (evolution off, nothing logged) for two budgets; the difference of
  their wall times over the difference of their env steps is the steady rate, free of start-up and
  of the off-policy warm-up. One evolution interval is ``n_evo`` steps per member at that rate.
- evaluation, worst case: ``n * episodes`` fresh envs of the task are built (on the training device
  and physics, as the fitness evaluation does at every evolution) and the run's deterministic
  policy steps them for ``--probe`` steps, scaled to the task's full episode length (every episode
  lasting to its time limit, as a trained locomotion policy's do); the building is counted once.

It prints the share ``evaluation / (evaluation + interval)`` and the most episodes that keep it
under ``--target``. The GPU-sized recipes (thousands of envs per member) are not run here.

    python benchmarks/bench_evaluation_share.py                       # every CPU-sized recipe
    python benchmarks/bench_evaluation_share.py --recipes ppo/pendulum sac/halfcheetah_cpu
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
import warnings

warnings.filterwarnings("ignore")

CPU_RECIPES = [
    "ppo/pendulum",
    "ppo/halfcheetah",
    "ppo/humanoid",
    "ppo/dmc_cheetah_run",
    "ppo/quadruped_terrain_cpu",
    "ppo/franka_nut_pick_cpu",
    "ppo/shadow_hand_cpu",
    "sac/pendulum",
    "sac/halfcheetah_cpu",
    "sac/humanoid_cpu",
    "sac/dmc_cheetah_run",
    "sac/franka_nut_pick_cpu",
    "sac/shadow_hand_cpu",
    "ddpg/pendulum",
    "ddpg/halfcheetah_cpu",
    "ddpg/humanoid_cpu",
    "ddpg/dmc_cheetah_run",
    "ddpg/franka_nut_pick_cpu",
    "ddpg/shadow_hand_cpu",
]


def training_rate(recipe: str, iterations: int, run_dir: str) -> tuple[float, object]:
    """Steady member env steps per second of ``recipe`` (one member's steps, the population's time)."""
    from pbrl_torchrl.recipes.catalog import resolve_config_path
    from pbrl_torchrl.recipes.config import load_config
    from pbrl_torchrl.recipes.train import train

    def run(iters: int, tag: str):
        base = load_config(resolve_config_path(recipe))
        steps = iters * base.env.envs_per_member * base.horizon
        cfg = load_config(
            resolve_config_path(recipe),
            [
                f"train.total_env_steps={steps}",
                "population.evolve=false",
                "train.progress=false",
                "train.checkpoint_every=0",
                "train.rollout_view=false",
                "train.logger=csv",
                f"train.run_dir={run_dir}",
                f"name={recipe.replace('/', '_')}-{tag}",
            ],
        )
        start = time.perf_counter()
        summary = train(cfg)
        return time.perf_counter() - start, summary.env_steps_per_member, cfg

    t1, s1, _ = run(iterations, "a")
    t2, s2, cfg = run(3 * iterations, "b")
    return (s2 - s1) / max(t2 - t1, 1e-9), cfg


def evaluation_seconds(cfg, episodes: int, probe: int) -> tuple[float, int]:
    """Worst-case seconds of one fitness evaluation with ``episodes`` per member, and the episode length."""
    import torch

    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.recipes.algorithms import build_algorithm
    from pbrl_torchrl.recipes.builders import build_env, training_env_kwargs
    from pbrl_torchrl.recipes.evaluation import episode_step_limit

    train_env = build_env(cfg)
    algo = build_algorithm(cfg, train_env)
    train_env.close()
    policy = algo.policy(deterministic=True)
    with torch.no_grad():
        start = time.perf_counter()  # each evolution builds its envs afresh: a fixed cost, timed once
        env = make_env(cfg.env.name, num_envs=cfg.population.size * episodes, seed=1, **training_env_kwargs(cfg))
        td = env.reset()
        built = time.perf_counter()
        length = episode_step_limit(env, cfg.env.name, default=1000)
        steps = min(probe, length)
        for _ in range(steps):
            _, td = env.step_and_maybe_reset(policy(td))
        stepping = time.perf_counter() - built
        env.close()
    return built - start + stepping * length / steps, length


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--recipes", nargs="*", default=CPU_RECIPES)
    parser.add_argument("--episodes", type=int, default=4, help="episodes per member measured")
    parser.add_argument(
        "--iterations", type=int, default=20, help="on-policy iterations of the short budget (x50 for off-policy)"
    )
    parser.add_argument("--probe", type=int, default=300, help="evaluation steps timed (scaled to the episode length)")
    parser.add_argument("--target", type=float, default=0.05)
    args = parser.parse_args()
    import os

    import torch

    torch.set_num_threads(1)
    print(
        f"# {time.strftime('%Y-%m-%d %H:%M')}, load {os.getloadavg()[0]:.2f}, one torch thread, {args.episodes} episodes per member"
    )
    print(
        "| recipe | n | episode steps | n_evo | interval (s) | evaluation (s), worst case | share | episodes for < "
        f"{100 * args.target:.0f}% |\n|---|---|---|---|---|---|---|---|"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for recipe in args.recipes:
            from pbrl_torchrl.recipes.catalog import resolve_config_path
            from pbrl_torchrl.recipes.config import load_config

            recipe_cfg = load_config(resolve_config_path(recipe))  # its n_evo, fractions resolved on its own budget
            rate, cfg = training_rate(recipe, args.iterations * (50 if recipe_cfg.horizon == 1 else 1), tmp)
            n_evo = recipe_cfg.population.n_evo
            interval = n_evo / rate
            evaluation, length = evaluation_seconds(cfg, args.episodes, args.probe)
            share = evaluation / (evaluation + interval)
            per_episode = evaluation / args.episodes
            most = math.floor(args.target * interval / ((1 - args.target) * per_episode))
            print(
                f"| {recipe} | {cfg.population.size} | {length} | {n_evo} | {interval:.1f} | {evaluation:.2f} | "
                f"{100 * share:.1f}% | {most} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
