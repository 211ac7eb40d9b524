"""The ``launcher:`` section of a protocol: the SLURM resources each campaign run asks for.

Checked here, torch-free, when the protocol is read (``pbrl campaign`` refuses a bad value before
anything is submitted); ``pbrl campaign --partition ...`` flags override single keys. The numbers
are per rank: a run on ``--ranks R`` asks for ``R * cpus_per_rank`` CPUs and ``R * gpus_per_rank``
GPUs in one job on one node (``experiments/launchers.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from pbrl_torchrl.checks import positive
from pbrl_torchrl.errors import ConfigError

__all__ = ["LauncherConfig", "launcher_config"]


@dataclass
class LauncherConfig:
    partition: str | None = None  # sbatch --partition
    account: str | None = None  # sbatch --account
    qos: str | None = None  # sbatch --qos
    cpus_per_rank: int = 1
    gpus_per_rank: int = 0
    mem_gb: float | None = None  # per job; None: the partition's default
    time_min: int = 60  # the job's time limit; a run that needs longer is requeued and resumes
    signal_delay_s: int = 120  # SIGUSR2 this long before the limit: submitit requeues the job
    max_requeues: int = 3  # timeouts/preemptions a run may be requeued after (submitit's max_num_timeout)
    extra_sbatch: list[str] = field(default_factory=list)  # raw "#SBATCH" lines, e.g. "--constraint=a100"
    setup: list[str] = field(default_factory=list)  # shell lines run before the job (module load, conda activate)
    env_steps_per_s: float | None = None  # measured throughput of one run (per member), for --dry-run's GPU-hours

    def __post_init__(self) -> None:
        for name in ("cpus_per_rank", "time_min", "signal_delay_s"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"launcher.{name} must be an integer, got {value!r}")
            try:
                positive(name, value)
            except ValueError as err:
                raise ConfigError(f"launcher.{err}") from None
        for name in ("gpus_per_rank", "max_requeues"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ConfigError(f"launcher.{name} must be an integer >= 0, got {value!r}")
        for name in ("mem_gb", "env_steps_per_s"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0):
                raise ConfigError(f"launcher.{name} must be a number > 0 or null, got {value!r}")
        for name in ("partition", "account", "qos"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value or any(c.isspace() for c in value)):
                raise ConfigError(f"launcher.{name} must be a name without spaces or null, got {value!r}")
        for name in ("extra_sbatch", "setup"):
            value = getattr(self, name)
            if not isinstance(value, list) or not all(isinstance(v, str) and "\n" not in v for v in value):
                raise ConfigError(f"launcher.{name} must be a list of one-line strings, got {value!r}")
        bad = [v for v in self.extra_sbatch if not v.startswith("--")]
        if bad:
            raise ConfigError(
                f"launcher.extra_sbatch entries are sbatch options starting with '--' "
                f"(e.g. '--constraint=a100'), got {bad}"
            )
        if self.signal_delay_s >= 60 * self.time_min:
            raise ConfigError(
                f"launcher.signal_delay_s ({self.signal_delay_s}) must be shorter than "
                f"launcher.time_min ({self.time_min} min)"
            )


def launcher_config(data: Any, overrides: dict[str, Any] | None = None, where: str = "protocol") -> LauncherConfig:
    """A checked :class:`LauncherConfig` from a protocol's ``launcher:`` mapping plus flag overrides
    (``None`` values in ``overrides`` leave the protocol's)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: launcher must be a mapping of SLURM resources, got {data!r}")
    valid = [f.name for f in dataclasses.fields(LauncherConfig)]
    unknown = sorted(set(data) - set(valid))
    if unknown:
        raise ConfigError(f"{where}: unknown launcher key(s) {unknown}; valid: {', '.join(valid)}")
    merged = {**data, **{k: v for k, v in (overrides or {}).items() if v is not None}}
    return LauncherConfig(**merged)
