"""The run-logger contract: the few calls the training loop makes, whatever the backend.

``train.logger`` picks a registered logger (``rerun``, the default, or ``csv``; register your own
with :func:`register_logger`). A logger owns everything about its files, including how a resumed
run continues them: the loop never sees a path.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from pbrl_torchrl.registry import LOGGERS

__all__ = ["RunLog", "RolloutViewLog", "open_run_log", "register_logger"]


@runtime_checkable
class RunLog(Protocol):
    """What :mod:`pbrl_torchrl.recipes.train` calls on a run's logger.

    ``iteration`` and ``env_steps`` (per member) index every row. Member scalars have one value
    per member (NaN = no value this iteration). ``sync`` must make every row logged so far durable:
    the loop calls it before declaring a checkpoint, and a resume from that checkpoint relies on it
    (see docs/reliability.md)."""

    recording_id: str
    enabled: bool
    #: True if the loop may draw rollout views into this log: the logger then is a
    #: :class:`RolloutViewLog` too (``log_rollout`` needs a Rerun stream); False for a log without one
    supports_rollout_views: bool

    def log_member_scalars(self, iteration: int, env_steps: int, metrics: Mapping[str, Any]) -> None: ...

    def log_population_scalars(self, iteration: int, env_steps: int, metrics: Mapping[str, float]) -> None: ...

    def log_event(self, iteration: int, env_steps: int, text: str, level: str = "INFO") -> None: ...

    def sync(self) -> None: ...

    def close(self, compact: bool = False) -> None: ...


@runtime_checkable
class RolloutViewLog(RunLog, Protocol):
    """A log the loop can draw rollout views into (``supports_rollout_views = True``), as the
    ``rollout_view`` hook does: it writes one episode into :attr:`recording` with
    :func:`~pbrl_torchrl.logging.rollout.log_rollout`, then calls :meth:`add_rollout` so the
    viewer layout shows it. A log without a Rerun stream sets ``supports_rollout_views = False``
    and needs neither."""

    @property
    def recording(self) -> Any: ...  # a rerun.RecordingStream (typed Any: this module stays free of rerun)

    def add_rollout(self, entity_path: str) -> None: ...


def register_logger(name: str):
    """Class decorator registering a logger as ``train.logger: <name>``. The class implements
    :class:`RunLog` and a classmethod ``open_run(run_dir, num_members, *, flush_every, resume_from, recording_id=None)``
    (``resume_from``: the iteration the run resumes after, or None for a new run) that returns
    ``(logger, notes)``, notes being warnings about repaired files to log as events."""
    return LOGGERS.register(name)


def open_run_log(
    name: str,
    run_dir: Path,
    num_members: int,
    *,
    flush_every: int,
    resume_from: int | None = None,
    recording_id: str | None = None,
) -> tuple[RunLog, list[str]]:
    """Opens the registered logger ``name`` for a new run (``resume_from=None``) or a resumed one."""
    cls = LOGGERS.get(name).obj
    return cls.open_run(
        Path(run_dir), num_members, flush_every=flush_every, resume_from=resume_from, recording_id=recording_id
    )
