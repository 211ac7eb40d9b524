"""Run logging (the :class:`RunLog` contract; Rerun ``.rrd`` files by default, CSV as an option) and reading runs back."""

from .readback import (
    group_segments,
    read_events,
    read_member_scalars,
    read_population_scalars,
    read_run,
    readable_segments,
    recording_id,
    run_segments,
    segment_paths,
)
from .base import RolloutViewLog, RunLog, open_run_log, register_logger
from .blueprint import make_blueprint
from .paths import APPLICATION_ID
from .rerun_logger import RunLogger, member_name
from .segments import compact_rrd, next_segment_path


def __getattr__(name: str):
    # RerunLogger imports torchrl (seconds): load it on first use so readback / plotting stay torch-free.
    if name == "RerunLogger":
        from .torchrl_logger import RerunLogger

        return RerunLogger
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "APPLICATION_ID",
    "RunLog",
    "RolloutViewLog",
    "RunLogger",
    "open_run_log",
    "register_logger",
    "RerunLogger",
    "member_name",
    "make_blueprint",
    "compact_rrd",
    "next_segment_path",
    "read_member_scalars",
    "read_population_scalars",
    "read_events",
    "read_run",
    "recording_id",
    "segment_paths",
    "run_segments",
    "readable_segments",
    "group_segments",
]
