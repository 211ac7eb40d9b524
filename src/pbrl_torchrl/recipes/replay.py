"""Schedule replay (``pbrl replay RUN --member best|K``): fresh agents on a PBT member's schedule.

PBT's best member owes its result to two things: the hyperparameter schedule its line followed,
and the weights it kept copying from lucky ancestors. Replaying the schedule alone (Ray Tune's
PopulationBasedTrainingReplay) on fresh agents separates them: a replay run has evolution off, and
every member takes the schedule's values at each env step (:class:`ScheduleReplayHook`).

:func:`resolve_replay` fills ``replay.schedule`` from the source run (``lineage.jsonl``, and for a
line whose root was never replaced, the newest checkpoint's hyperparameters) when a run starts, so
the run's saved ``config.yaml`` holds the schedule it followed and a resume needs no source.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from pbrl_torchrl.errors import ConfigError
from pbrl_torchrl.population.provenance import ProvenanceError, member_history, values_at
from pbrl_torchrl.recipes.config import RunConfig


def read_lineage(run_dir: str | Path) -> list[dict]:
    path = Path(run_dir) / "lineage.jsonl"
    if not path.is_file():
        raise ConfigError(f"replay.run {str(run_dir)!r}: no lineage.jsonl there (is it a finished PBT run folder?)")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def best_member(run_dir: str | Path) -> int:
    """The run's best member: by its final deterministic evaluation (``evaluation.json`` of a
    campaign run: success rate, then mean return), else by its summary's fitness."""
    run_dir = Path(run_dir)
    evaluation = run_dir / "evaluation.json"
    if evaluation.is_file():
        result = json.loads(evaluation.read_text())
        returns, rates = result["mean_return"], result.get("success_rate")
        return max(range(len(returns)), key=lambda i: ((rates[i] if rates is not None else 0.0), returns[i]))
    summary = run_dir / "summary.json"
    if not summary.is_file():
        raise ConfigError(
            f"replay.run {str(run_dir)!r}: neither evaluation.json nor summary.json there: the run has not finished"
        )
    return int(json.loads(summary.read_text())["best_member"])


def final_hyperparameters(run_dir: str | Path) -> dict[int, dict[str, float]]:
    """``{member: {key: value}}`` from the run's newest checkpoint (every slice of a run over ranks)."""
    from pbrl_torchrl.checkpoint import CheckpointManager

    entry, state = CheckpointManager(Path(run_dir) / "checkpoints").load_latest()
    parts = [s for _, s in state] if "slices" in entry else [state]
    out: dict[int, dict[str, float]] = {}
    for part in parts:
        lo, _ = part.get("members", [0, None])
        hp = part["algorithm"]["hyperparameters"]
        keys = list(hp)
        for row in range(len(hp[keys[0]])):
            out[lo + row] = {k: float(hp[k][row]) for k in keys}
    return out


def member_schedule(run_dir: str | Path, member: str | int) -> tuple[int, dict]:
    """``(member index, member_history)`` of the source run's ``member`` (``best`` or an index)."""
    index = best_member(run_dir) if str(member) == "best" else int(member)
    records = read_lineage(run_dir)
    try:
        return index, member_history(records, index)
    except ProvenanceError:  # the line's root was never replaced: its values are in the checkpoint
        return index, member_history(records, index, final_hyperparameters(run_dir))


def resolve_replay(cfg: RunConfig) -> RunConfig:
    """``cfg`` with ``replay.schedule`` read from ``replay.run`` if it is not filled yet (a
    relative source is looked up under ``train.run_dir`` first, then the working directory)."""
    replay = cfg.replay
    if not replay.run or replay.schedule:
        return cfg
    source = Path(replay.run)
    if not source.is_absolute() and (Path(cfg.train.run_dir) / source).is_dir():
        source = Path(cfg.train.run_dir) / source
    if not source.is_dir():
        raise ConfigError(f"replay.run {replay.run!r} is not a run folder")
    index, history = member_schedule(source, replay.member)
    filled = dataclasses.replace(replay, run=str(source), member=str(index), schedule=history["schedule"])
    return dataclasses.replace(cfg, replay=filled)


def replay_config(run_dir: str | Path, member: str, seeds: int, overrides: list[str] | None = None) -> RunConfig:
    """The config of ``pbrl replay``: the source run's recipe with ``seeds`` members, evolution
    off, and the member's schedule (named ``<source>_replay_m<K>``, in the source's run folder root)."""
    from pbrl_torchrl.recipes.config import load_run_config

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise ConfigError(f"{str(run_dir)!r} is not a run folder (no config.yaml)")
    index, history = member_schedule(run_dir, member)
    base = load_run_config(run_dir / "config.yaml")
    cfg = load_run_config(
        run_dir / "config.yaml",
        [
            f"population.size={seeds}",
            "population.evolve=false",
            f"name={base.name}_replay_m{index}",
            f"train.run_dir={run_dir.parent}",
            *(overrides or []),
        ],
    )
    cfg = dataclasses.replace(
        cfg, replay=dataclasses.replace(cfg.replay, run=str(run_dir), member=str(index), schedule=history["schedule"])
    )
    return cfg.validate()


class ScheduleReplayHook:
    """Every member of this process takes the schedule's values for the env steps it is at: before
    the first iteration (a fresh run: the root's values; a resume: where the run was) and after
    each iteration (the values of the data collected next). A value is written, and the algorithm
    told (``apply_hyperparameters``), only when the schedule changes it."""

    def __init__(self, schedule: list[dict], space: Any) -> None:
        names = set(space.names)
        for i, segment in enumerate(schedule):
            keys = set(segment["hyperparameters"])
            if keys != names:
                raise ConfigError(
                    f"replay.schedule[{i}] has keys {sorted(keys)}, this algorithm's hyperparameters are "
                    f"{sorted(names)}: replay a run of the same algorithm"
                )
        self.schedule = schedule

    def at_start(self, run: Any) -> None:
        self.apply(run, "replay: starting")

    def after_iteration(self, run: Any) -> None:
        self.apply(run, "replay")

    def at_end(self, run: Any) -> None:
        pass

    def apply(self, run: Any, what: str) -> None:
        values = values_at(self.schedule, run.pbt.env_steps)
        hp = run.algo.hyperparameters
        if all(bool((hp.get(k) == v).all()) for k, v in values.items()):
            return
        for key, value in values.items():
            hp.get(key).fill_(value)
        run.algo.apply_hyperparameters()
        if run.logger is not None:
            shown = ", ".join(f"{k} {v:.4g}" for k, v in values.items())
            run.logger.log_event(run.pbt.iteration, run.pbt.env_steps, f"{what}: every member now trains with {shown}")
