"""``pbrl`` command line: ``pbrl train CONFIG [key=value ...]``, ``pbrl plot RUN [RUN ...]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _train(args: argparse.Namespace) -> int:
    from pbrl_torchrl.checkpoint import CheckpointError
    from pbrl_torchrl.recipes.config import ConfigError, load_config
    from pbrl_torchrl.recipes.train import resume, train

    if args.resume is not None:
        overrides = [a for a in [args.config, *args.overrides] if a is not None]
        try:
            summary = resume(args.resume, overrides)
        except (ConfigError, CheckpointError) as err:
            print(f"pbrl train --resume: {err}", file=sys.stderr)
            return 2
        print(summary.describe())
        return 0

    config, overrides = args.config, list(args.overrides)
    if config is not None and "=" in config and not Path(config).exists():
        config, overrides = None, [config, *overrides]  # `pbrl train key=value ...` uses the defaults
    try:
        cfg = load_config(config, overrides)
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


def _protocol(args: argparse.Namespace) -> int:
    from pbrl_torchrl.recipes.config import ConfigError
    from pbrl_torchrl.recipes.protocol import load_protocol
    from pbrl_torchrl.recipes.train import train

    try:
        runs = load_protocol(args.protocol).configs(args.overrides)
    except ConfigError as err:
        print(f"pbrl protocol: config error: {err}", file=sys.stderr)
        return 2
    dirs = []
    for i, (variant, cfg) in enumerate(runs):
        print(f"[{i + 1}/{len(runs)}] {variant}: {cfg.name} (population {cfg.population.size}, evolve={cfg.population.evolve})")
        summary = train(cfg)
        print(summary.describe())
        dirs.append(str(summary.run_dir))
    return _plot(argparse.Namespace(runs=dirs, metric=args.metric, out=args.out, label_by_dir=False))


def _plot(args: argparse.Namespace) -> int:
    from pbrl_torchrl.logging import segment_paths
    from pbrl_torchrl.plotting import plot_run, plot_tasks

    runs = [Path(r) for r in args.runs]
    missing = [str(r) for r in runs if not (r / "run.rrd").is_file()]
    if missing:
        print(f"pbrl plot: no run.rrd in {', '.join(missing)} (pass run directories, e.g. runs/<name>)", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else runs[0] / "plots"
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    tasks: dict[str, dict[str, list[Path]]] = {}  # task -> label -> segments: one panel per task
    for run in runs:
        segments = segment_paths(run / "run.rrd")
        written += plot_run(segments, out / run.name)
        label = run.name if args.label_by_dir else _label(run)
        tasks.setdefault(_task(run), {}).setdefault(label, []).extend(segments)
    written.append(plot_tasks(tasks, metric=args.metric, out=out / f"{args.metric.replace('/', '__')}.png"))
    for path in written:
        print(path)
    return 0


def _task(run: Path) -> str:
    import yaml

    cfg_path = run / "config.yaml"
    return yaml.safe_load(cfg_path.read_text()).get("env", {}).get("name", "?") if cfg_path.exists() else "?"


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
    t.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue RUN_DIR from its newest verified checkpoint (only train.* keys may be overridden)")
    t.set_defaults(func=_train)
    p = sub.add_parser("plot", help="write PNG learning curves from run directories")
    p.add_argument("runs", nargs="+", help="run directories (runs/<name>)")
    p.add_argument("--metric", default="episode_return")
    p.add_argument("--out", default=None, help="output folder (default: <first run>/plots)")
    p.add_argument("--label-by-dir", action="store_true", help="label curves by run folder instead of config")
    p.set_defaults(func=_plot)
    r = sub.add_parser("protocol", help="run a protocol YAML (variants x seeds, e.g. the paper's |P| sweep) and plot it")
    r.add_argument("protocol", help="protocol YAML (configs/protocols/...)")
    r.add_argument("overrides", nargs="*", help="key.sub=value overrides applied to every run")
    r.add_argument("--metric", default="episode_return")
    r.add_argument("--out", default=None)
    r.set_defaults(func=_protocol)
    for name, (_, _, help_text) in _DELEGATED.items():
        sub.add_parser(name, help=help_text, add_help=False)  # listed in `pbrl --help`; parsed by its own module
    return parser


# Subcommands with their own argument parsers (the deployment tools).
_DELEGATED = {
    "export": ("pbrl_torchrl.deploy.cli", "export_main", "export one member of a PPO run as a self-contained policy (.pt2)"),
    "evaluate": ("pbrl_torchrl.deploy.cli", "evaluate_main", "run N trials of an exported policy in the deployment variant of its task"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in _DELEGATED:
        import importlib

        module, func, _ = _DELEGATED[argv[0]]
        return getattr(importlib.import_module(module), func)(argv[1:])
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
