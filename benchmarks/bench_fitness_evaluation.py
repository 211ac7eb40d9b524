"""What ``population.fitness.source: evaluation`` costs a run: the same short run with training and
with evaluation fitness, interleaved (training, evaluation, training, evaluation, ...), one torch
thread, each run's wall time and its ``pbt`` share (the evolutions, with the evaluations inside).

    python benchmarks/bench_fitness_evaluation.py --recipe ddpg/halfcheetah_cpu --steps 10000 --rounds 2
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings

warnings.filterwarnings("ignore")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--recipe", default="ddpg/halfcheetah_cpu")
    parser.add_argument("--members", type=int, default=4)
    parser.add_argument(
        "--steps", type=int, default=10_000, help="env steps per member (8 evolutions: n_start 0.2, n_evo 0.1)"
    )
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    import torch

    from pbrl_torchrl.recipes.catalog import resolve_config_path
    from pbrl_torchrl.recipes.config import load_config
    from pbrl_torchrl.recipes.train import train

    torch.set_num_threads(1)
    rows: dict[str, list[tuple[float, float, int]]] = {"training": [], "evaluation": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for source in rows:
                cfg = load_config(
                    resolve_config_path(args.recipe),
                    [
                        f"population.size={args.members}",
                        f"train.total_env_steps={args.steps}",
                        "population.n_start=0.2",
                        "population.n_evo=0.1",
                        f"population.fitness.source={source}",
                        f"population.fitness.episodes={args.episodes}",
                        "train.progress=false",
                        "train.checkpoint_every=0",
                        "train.rollout_view=false",
                        f"train.run_dir={tmp}",
                        f"name={source}-{r}",
                    ],
                )
                s = train(cfg)
                rows[source].append((s.wall_time_s, s.time_split["pbt"], s.evolutions))
    print(
        f"# {args.recipe}, |P| = {args.members}, {args.steps} steps per member, {args.episodes} episodes per member "
        f"per evolution, {args.rounds} interleaved rounds, {time.strftime('%Y-%m-%d %H:%M')}"
    )
    print("| fitness | evolutions | run time (s), median | pbt share, median |\n|---|---|---|---|")
    for source, rs in rows.items():
        print(
            f"| {source} | {rs[0][2]} | {statistics.median(w for w, _, _ in rs):.1f} | {100 * statistics.median(p for _, p, _ in rs):.2f}% |"
        )
    ratio = statistics.median(w for w, _, _ in rows["evaluation"]) / statistics.median(
        w for w, _, _ in rows["training"]
    )
    print(f"\nrun time, evaluation / training fitness: {ratio:.3f}")


if __name__ == "__main__":
    main()
