"""``pbrl campaign``: every variant x seed of a protocol, several runs at once, resumable, one folder.

    DIR/campaign.json        the index: protocol, every run (variant, task, seed, folder, status)
    DIR/protocol.yaml        the protocol as it was when the campaign started
    DIR/configs/<run>.yaml   each run's full config (what a worker trains)
    DIR/runs/<run>/          each run's folder (run.rrd, checkpoints/, evaluation.json, ...)
    DIR/logs/<run>.log       each worker's output
    DIR/jobs.json            each run's job: the local worker's pid or its SLURM job id (launchers.py)

Each run trains in its own process (``python -m pbrl_torchrl.experiments.campaign CONFIG RUN_DIR``)
with one torch thread, at most ``workers`` at a time. With ``ranks`` R > 1 each run is one
population over R torch.distributed ranks (``dist.nproc=R``: torchrun's launcher, gloo on CPU,
docs/distributed.md), so ``workers`` x R processes train at once. Run again after an interruption: finished
runs (``evaluation.json`` written) are skipped, interrupted ones resume from their newest
checkpoint, unstarted ones start. After training, a worker evaluates every member of its run
deterministically (``episodes`` episodes each, the same evaluation seed for every run), which is
what ``pbrl report`` ranks and compares. ``launcher="slurm"`` submits each run as a SLURM job
instead of the local pool (:mod:`.launchers`, docs/cluster.md).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from pbrl_torchrl.recipes.config import ConfigError
from pbrl_torchrl.safe_io import inside, is_lock_record, open_append, remove_made_dir, write_text_under

if TYPE_CHECKING:
    from pbrl_torchrl.recipes.launcher_config import LauncherConfig

__all__ = ["CampaignRun", "EVALUATION_SEED", "plan_campaign", "run_campaign", "evaluate_run"]

#: the seed of every final evaluation (far from the training seeds 0, 1, ...): the same episodes for every variant
EVALUATION_SEED = 1_000_003
INDEX = "campaign.json"


@dataclass
class CampaignRun:
    name: str
    variant: str
    task: str
    algorithm: str
    population: int
    evolve: bool
    mutation: str
    seed: int
    status: str = "pending"  # pending, done, failed
    ranks: int = 1  # torch.distributed ranks the run trains on
    fitness: str = "training"  # population.fitness.source: what ranked its members
    after: str | None = None  # a replay: the run whose schedule it follows; a halving rung: the rung before it
    rung: int | None = None  # a successive-halving variant's run: its rung (None, and not in the index, otherwise)
    final_rung: bool | None = None  # that rung is the last: the variant's delivered run
    # a halving rung: its variant's schedule (recipes/halving.py), written to the index's successive_halving
    halving: dict | None = field(default=None, repr=False, compare=False)

    def run_dir(self, out: Path) -> Path:
        return out / "runs" / self.name


def plan_campaign(
    protocol_path: str | Path, out: str | Path, overrides: list[str] | None = None, ranks: int | None = None
) -> list[CampaignRun]:
    """Validates every run's config and writes the campaign folder's protocol copy and configs.

    ``ranks``: torch.distributed ranks per run (None: each config's ``dist.nproc``). Refuses a
    folder that holds a campaign of another protocol (a resume must not mix two)."""
    from pbrl_torchrl.recipes.config import dump_config
    from pbrl_torchrl.recipes.plugins import remember
    from pbrl_torchrl.recipes.protocol import load_protocol
    from pbrl_torchrl.safe_io import makedirs, plain_name

    out = Path(out)
    protocol = load_protocol(protocol_path)
    configs = protocol.configs(overrides)  # every typo fails here, before run 1
    remember(p for _, cfg in configs for p in cfg.plugins)  # the workers import them from DIR/configs/
    _check_saved_plugins(out)
    nprocs = [cfg.dist.nproc if ranks is None else ranks for _, cfg in configs]
    for (variant, cfg), nproc in zip(configs, nprocs):  # before the folder is made
        if nproc > cfg.population.size:
            raise ConfigError(
                f"--ranks {nproc} > population.size {cfg.population.size} of run {cfg.name} (variant "
                f"{variant}): every rank holds at least one member; use --ranks <= the smallest population"
            )
    text = Path(protocol_path).read_text()
    stored = out / "protocol.yaml"
    if stored.is_file() and stored.read_text() != text:
        raise ConfigError(
            f"{out} holds a campaign of another protocol ({stored} differs from {protocol_path}); "
            "use a new --out folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("configs", "runs", "logs"):  # a received folder's symlinked runs/ or logs/ is refused
        makedirs(out, out / sub)
    if not stored.is_file():
        write_text_under(out, stored, text)
    runs = []
    for (variant, cfg), nproc in zip(configs, nprocs):
        cfg.train.run_dir = str((out / "runs").absolute())
        cfg.train.progress = False
        path = inside(out, out / "configs" / f"{plain_name(cfg.name, 'run name')}.yaml")
        inside(out, out / "logs" / f"{cfg.name}.log")
        inside(out, out / "runs" / cfg.name)
        if not path.is_file():  # a resumed campaign keeps the configs its runs started with
            dump_config(cfg, path)
        pop = cfg.population
        rung = protocol.rungs.get(cfg.name)
        runs.append(
            CampaignRun(
                cfg.name,
                variant,
                cfg.env.name,
                cfg.algorithm,
                pop.size,
                pop.evolve and pop.size > 1,
                pop.mutation,
                cfg.seed,
                ranks=nproc,
                fitness=pop.fitness.source,
                after=(rung.after if rung is not None else cfg.replay.run) or None,
                rung=rung.rung if rung is not None else None,
                final_rung=rung.final if rung is not None else None,
                halving={"variant": rung.variant, **rung.schedule.as_dict()} if rung is not None else None,
            )
        )
    return runs


def halving_run_of(rung_name: str) -> str:
    """The halving run a rung belongs to: ``<variant>-s<seed>`` of ``<variant>-s<seed>-rung<k>``
    (the key of ``campaign.json``'s ``successive_halving``)."""
    return rung_name.rsplit("-rung", 1)[0]


def halving_index(out: Path, runs: list[CampaignRun]) -> dict:
    """``campaign.json``'s ``successive_halving``: per halving run (``<variant>-s<seed>``) its
    schedule (rung sizes, per-member budgets, env steps per rung, the planned total and the equal
    compute ``population x env_steps_per_member`` it matches), its rungs' run names, the delivered
    (final) rung, and, once every rung has its ``summary.json``, ``trained_env_steps``: the sum of
    the rungs' own counts (summary.json ``trained_env_steps``)."""
    index: dict[str, dict] = {}
    for run in runs:
        if run.rung is None or run.halving is None:
            continue
        plan = run.halving
        key = halving_run_of(run.name)
        entry = index.setdefault(
            key,
            {
                "variant": plan["variant"],
                **{k: plan[k] for k in ("eta", "rungs", "population", "env_steps_per_member", "sizes", "budgets")},
                "rung_env_steps": plan["rung_env_steps"],
                "total_env_steps": plan["total_env_steps"],
                "equal_compute_env_steps": plan["equal_compute_env_steps"],
                "rung_runs": [],
            },
        )
        entry["rung_runs"].append(run.name)
        if run.final_rung:
            entry["delivered_run"] = run.name
    for entry in index.values():
        trained = []
        for name in entry["rung_runs"]:
            summary = out / "runs" / name / "summary.json"
            if not summary.is_file():
                break
            trained.append(int(json.loads(summary.read_text()).get("trained_env_steps", 0)))
        else:
            entry["trained_env_steps"] = sum(trained)
    return index


def _check_saved_plugins(out: Path) -> None:
    """The configs a resumed campaign's workers will read (``configs/``, ``runs/*/config.yaml``)
    name only plugins the rule of recipes/plugins.py allows, checked here without importing: a
    campaign folder from elsewhere is refused before any worker starts."""
    from pbrl_torchrl.recipes.config import read_yaml_mapping
    from pbrl_torchrl.recipes.plugins import check_plugins

    for path in sorted((out / "configs").glob("*.yaml")) + sorted((out / "runs").glob("*/config.yaml")):
        data = read_yaml_mapping(path, "campaign run config")
        if "plugins" in data:
            try:
                check_plugins(data["plugins"], path.parent)
            except ConfigError as err:
                raise ConfigError(f"{path}: {err}") from None


def _worker_plugins(out: Path, todo: list[CampaignRun]) -> list[str]:
    """The plugins (files resolved, module names as written) that the workers of ``todo`` will
    import, from the config each one reads: ``runs/<run>/config.yaml`` when it resumes, else
    ``configs/<run>.yaml``; in order, each once."""
    from pbrl_torchrl.recipes.config import read_yaml_mapping
    from pbrl_torchrl.recipes.plugins import check_plugins

    seen: dict[str, None] = {}
    for run in todo:
        path = run.run_dir(out) / "config.yaml"
        if not path.is_file():
            path = out / "configs" / f"{run.name}.yaml"
        data = read_yaml_mapping(path, "campaign run config") if path.is_file() else {}
        if data.get("plugins"):
            try:
                seen.update(dict.fromkeys(check_plugins(data["plugins"], path.parent)))
            except ConfigError as err:
                raise ConfigError(f"{path}: {err}") from None
    return list(seen)


def _write_index(out: Path, protocol_path: str | Path, runs: list[CampaignRun]) -> None:
    rows = [
        {k: v for k, v in asdict(r).items() if k != "halving" and (v is not None or k not in ("rung", "final_rung"))}
        for r in runs
    ]
    index = {"protocol": str(protocol_path), "evaluation_seed": EVALUATION_SEED, "runs": rows}
    halving = halving_index(out, runs)
    if halving:
        index["successive_halving"] = halving
    write_text_under(out, out / INDEX, json.dumps(index, indent=2))


def halving_line(entry: dict) -> str:
    """One line of a halving run's schedule and its exact total (the dry run and the campaign say it)."""
    sizes, budgets = entry["sizes"], entry["budgets"]
    terms = " + ".join(f"{n} x {b - a:,}" for n, a, b in zip(sizes, [0, *budgets[:-1]], budgets))
    trained = f"; trained {entry['trained_env_steps']:,}" if "trained_env_steps" in entry else ""
    return (
        f"successive halving (eta {entry['eta']}, {entry['rungs']} rungs of {'/'.join(map(str, sizes))} members to "
        f"{'/'.join(f'{b:,}' for b in budgets)} env steps each): {terms} = {entry['total_env_steps']:,} env steps = "
        f"{entry['population']} x {entry['env_steps_per_member']:,}{trained}; delivered run {entry.get('delivered_run')}"
    )


def read_index(out: str | Path) -> dict:
    path = Path(out) / INDEX
    if not path.is_file():
        if (Path(out) / "config.yaml").is_file():  # one run's folder: its figures come from pbrl plot
            raise ConfigError(
                f"{out} is one run, not a campaign folder (no {INDEX}): `pbrl plot {out}` draws its curves, "
                "hyperparameter schedules and lineage"
            )
        raise ConfigError(
            f"{out} is not a campaign folder (no {INDEX}); run `pbrl campaign PROTOCOL --out {out}` first"
        )
    return json.loads(path.read_text())


def run_campaign(
    protocol_path: str | Path,
    out: str | Path,
    *,
    workers: int = 1,
    overrides: list[str] | None = None,
    episodes: int = 16,
    ranks: int | None = None,
    say: Callable[[str], None] = print,
    launcher: str = "local",
    resources: LauncherConfig | None = None,
    wait: bool = False,
    make_executor: Callable | None = None,
    query: Callable | None = None,
) -> list[CampaignRun]:
    """Trains and evaluates every run not done yet, each on ``ranks`` torch.distributed ranks
    (None: as its config's ``dist.nproc`` says); returns the runs.

    ``launcher="local"``: ``workers`` runs at a time in local processes, until all have ended.
    ``"slurm"``: one job per run not done and not queued or running (``resources``: the protocol's
    ``launcher:`` section with flag overrides); returns once submitted, or with ``wait`` once every
    job has ended. ``make_executor(run)`` / ``query(job_ids)`` replace submitit's SLURM executor and
    ``squeue`` (the tests use submitit's local executor)."""
    if launcher not in ("local", "slurm"):
        raise ConfigError(f"--launcher must be 'local' or 'slurm', got {launcher!r}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if ranks is not None and ranks < 1:
        raise ConfigError(f"--ranks must be >= 1, got {ranks}")
    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    out = Path(out)
    if launcher == "slurm" and make_executor is None:
        from pbrl_torchrl.experiments.launchers import require_slurm

        require_slurm()
    if launcher == "slurm" and resources is None:
        from pbrl_torchrl.recipes.launcher_config import launcher_config
        from pbrl_torchrl.recipes.protocol import load_protocol

        resources = launcher_config(load_protocol(protocol_path).launcher)
    runs = plan_campaign(protocol_path, out, overrides, ranks)
    for run in runs:
        run.status = "done" if (run.run_dir(out) / "evaluation.json").is_file() else "pending"
    _write_index(out, protocol_path, runs)
    for key, entry in halving_index(out, runs).items():
        say(f"pbrl campaign: {key}: {halving_line(entry)}")
    todo = [r for r in runs if r.status != "done"]
    plugins = _worker_plugins(out, todo)
    if plugins:  # the workers announce each import in logs/<run>.log only: say it here, once
        say(f"pbrl campaign: its runs import plugin(s): {', '.join(plugins)}")
    per_run = {r.ranks for r in todo}
    on_ranks = f", {'/'.join(map(str, sorted(per_run)))} rank(s) each" if per_run - {1} else ""
    if launcher == "slurm":
        from pbrl_torchrl.experiments.launchers import slurm_executor, squeue_states, submit_runs, wait_for_jobs

        say(
            f"pbrl campaign: {len(runs)} runs in {out} ({len(runs) - len(todo)} done), {len(todo)} to run as SLURM jobs{on_ranks}"
        )
        make_executor = make_executor or (lambda run: slurm_executor(out, resources, run.ranks, run.name))
        query = query or squeue_states
        status = {r.name: r.status for r in runs}
        waiting = [r for r in todo if r.rung and status.get(r.after) != "done"]  # a rung after an unfinished one
        for run in waiting:
            say(f"  {run.name}: waits for {run.after}; run the campaign again once it is done")
        ready = [r for r in runs if r not in waiting]
        submit_runs(out, ready, episodes=episodes, make_executor=make_executor, launcher="slurm", query=query, say=say)
        if wait:
            wait_for_jobs(out, runs, query, say=say)
            _write_index(out, protocol_path, runs)
        return runs
    say(
        f"pbrl campaign: {len(runs)} runs in {out} ({len(runs) - len(todo)} done), {len(todo)} to train with {workers} worker(s){on_ranks}"
    )
    _run_pool(out, protocol_path, runs, todo, workers, episodes, say)
    return runs


def _run_pool(
    out: Path,
    protocol_path: str | Path,
    runs: list[CampaignRun],
    todo: list[CampaignRun],
    workers: int,
    episodes: int,
    say: Callable[[str], None],
) -> None:
    """``--launcher local``: ``workers`` worker processes at a time until every run has ended."""
    from pbrl_torchrl.experiments.launchers import record_job, worker_command, worker_env

    env = worker_env()
    running: dict[str, tuple[subprocess.Popen, CampaignRun, float]] = {}
    previous_handler = _stop_on_sigterm()
    try:
        while todo or running:
            while todo and len(running) < workers:
                run = _next_ready(todo, runs, say)
                if run is None:
                    break
                log = open_append(out, out / "logs" / f"{run.name}.log")
                cmd = worker_command(out, run.name, episodes, run.ranks)
                running[run.name] = (
                    subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env),
                    run,
                    time.time(),
                )
                log.close()
                record_job(out, run.name, "local", str(running[run.name][0].pid))
                say(f"  started {run.name} ({run.variant}, {run.task}, |P|={run.population}, seed {run.seed})")
            time.sleep(0.5)
            for name, (proc, run, start) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[name]
                run.status = "done" if proc.returncode == 0 else "failed"
                _write_index(out, protocol_path, runs)
                what = (
                    "done"
                    if proc.returncode == 0
                    else f"FAILED (exit {proc.returncode}; see {out / 'logs' / (name + '.log')})"
                )
                say(f"  {name}: {what} in {time.time() - start:.0f} s")
    finally:  # interrupted: stop the workers; their runs resume from their checkpoints next time
        for proc, _, _ in running.values():
            proc.terminate()
        for proc, _, _ in running.values():
            proc.wait()
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)


def _next_ready(todo: list[CampaignRun], runs: list[CampaignRun], say: Callable[[str], None]) -> CampaignRun | None:
    """Takes the first run whose source (a replay's) is done out of ``todo``; a replay whose
    source failed fails too (said once). None: every remaining run waits for a running one."""
    status = {r.name: r.status for r in runs}
    for run in list(todo):
        if run.after and status.get(run.after) == "failed":
            todo.remove(run)
            run.status = "failed"
            say(f"  {run.name}: not started, the run it {'continues' if run.rung else 'replays'} ({run.after}) failed")
    for run in todo:
        if not run.after or status.get(run.after, "done") == "done":
            todo.remove(run)
            return run
    return None


def _stop_on_sigterm():
    """Makes SIGTERM (``kill``, a job scheduler's stop) end the campaign as Ctrl-C does, through the
    ``finally`` that stops its workers. Python's default would exit at once and leave the workers
    training on, orphaned, holding their runs' locks. Returns the previous handler (None off the
    main thread, where signals cannot be handled)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, stop)
    return previous


def evaluate_run(run_dir: Path, episodes: int, seed: int = EVALUATION_SEED) -> dict:
    """Deterministic evaluation of every member of a finished run, written to ``evaluation.json``."""
    from pbrl_torchrl.deploy.export import (
        evaluate_members,
        load_run,
        population_from_state,
    )

    config, state = load_run(run_dir)
    cfg, algo = population_from_state(config, state)
    rates, returns = evaluate_members(algo, cfg, episodes, seed)
    result = {
        "episodes_per_member": episodes,
        "seed": seed,
        "env_steps_per_member": int(state["pbt"]["env_steps"]) if "pbt" in state else None,
        "mean_return": returns.tolist(),
        "success_rate": None if rates is None else rates.tolist(),
    }
    write_text_under(run_dir, Path(run_dir) / "evaluation.json", json.dumps(result, indent=2))
    return result


def _worker(config_path: str, run_dir: str, episodes: int, ranks: int = 1) -> int:
    """One campaign run in this process: train (or resume, or skip if complete), then evaluate.
    With ``ranks`` > 1 the training runs on that many local torch.distributed ranks (this process
    is their torchrun launcher) and the evaluation here reads their checkpoint slices."""
    from pbrl_torchrl.recipes.config import load_config
    from pbrl_torchrl.recipes.run_dir import LOCK_NAME
    from pbrl_torchrl.recipes.train import RunAlreadyComplete, resume, train

    folder = Path(run_dir).absolute()
    out = folder.parent.parent  # <campaign>/runs/<name>: no link below the campaign folder
    inside(out, folder)

    def clear() -> None:  # a run killed before its config was written holds nothing of value
        if folder.exists():
            remove_made_dir(out, folder, LOCK_NAME, is_lock_record)

    if ranks > 1:
        from pbrl_torchrl.recipes.distributed import launch_local

        cfg = load_config(config_path)
        if (folder / "config.yaml").is_file():
            print(f"pbrl campaign: resuming {folder} from its newest checkpoint on {ranks} ranks", flush=True)
            args = ["--resume", str(folder), f"dist.nproc={ranks}"]
        else:
            clear()
            args = [config_path, f"dist.nproc={ranks}"]
        # the ranks write <train.run_dir>/<name>, which is this run's folder (plan_campaign set both)
        launch_local(ranks, cfg.dist.max_restarts, args)
        evaluate_run(folder, episodes)
        return 0
    if (folder / "config.yaml").is_file():
        try:
            print(
                resume(
                    folder,
                    on_start=lambda d: print(f"pbrl campaign: resuming {d} from its newest checkpoint", flush=True),
                ).describe(),
                flush=True,
            )
        except RunAlreadyComplete as done:
            print(done, flush=True)
    else:
        clear()
        print(train(load_config(config_path), run_dir=folder).describe(), flush=True)
    evaluate_run(folder, episodes)
    return 0


if __name__ == "__main__":
    sys.exit(_worker(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]) if len(sys.argv) > 4 else 1))
