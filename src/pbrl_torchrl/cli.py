"""``pbrl`` command line: ``pbrl train CONFIG [key=value ...]``, ``pbrl plot RUN [RUN ...]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _train(args: argparse.Namespace) -> int:
    from pbrl_torchrl.recipes.config import ConfigError, load_config
    from pbrl_torchrl.recipes.train import train

    try:
        cfg = load_config(args.config, args.overrides)
    except ConfigError as err:
        print(f"pbrl train: config error: {err}", file=sys.stderr)
        return 2
    try:
        summary = train(cfg)
    except ConfigError as err:  # raised while building env/population from a valid-looking config
        print(f"pbrl train: config error: {err}", file=sys.stderr)
        return 2
    print(summary.describe())
    return 0


def _plot(args: argparse.Namespace) -> int:
    from pbrl_torchrl.plotting import plot_run, plot_runs

    runs = [Path(r) for r in args.runs]
    for run in runs:
        if not (run / "run.rrd").exists() and not run.suffix == ".rrd":
            print(f"pbrl plot: {run} has no run.rrd", file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else (runs[0] if runs[0].is_dir() else runs[0].parent) / "plots"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for run in runs:
        written += list(plot_run(run, out / run.name) or [])
    labels = {}
    for run in runs:
        label = args.label_by_dir and run.name or _label(run)
        labels.setdefault(label, []).extend(sorted(run.glob("run*.rrd")) if run.is_dir() else [run])
    comparison = out / f"{args.metric}.png"
    plot_runs(labels, metric=args.metric, out=comparison)
    written.append(comparison)
    for path in written:
        print(path)
    return 0


def _label(run: Path) -> str:
    """'PPO baseline (n=8)' or 'PBRL-PPO n=4' from the run's saved config."""
    import yaml

    cfg_path = run / "config.yaml"
    if not cfg_path.exists():
        return run.name
    cfg = yaml.safe_load(cfg_path.read_text())
    algo = cfg.get("algorithm", "ppo").upper()
    pop = cfg.get("population", {})
    if not pop.get("evolve", True) or pop.get("size", 1) == 1:
        return f"{algo} baseline ({pop.get('size', 1)} seeds)"
    return f"PBRL-{algo} |P|={pop.get('size')}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pbrl", description="Population-based RL on TorchRL")
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a population from a recipe YAML")
    t.add_argument("config", nargs="?", default=None, help="recipe YAML (configs/...); defaults if omitted")
    t.add_argument("overrides", nargs="*", help="key.sub=value overrides, e.g. population.size=8")
    t.set_defaults(func=_train)
    p = sub.add_parser("plot", help="write PNG learning curves from run directories")
    p.add_argument("runs", nargs="+", help="run directories (runs/<name>)")
    p.add_argument("--metric", default="episode_return")
    p.add_argument("--out", default=None, help="output folder (default: <first run>/plots)")
    p.add_argument("--label-by-dir", action="store_true", help="label curves by run folder instead of config")
    p.set_defaults(func=_plot)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
