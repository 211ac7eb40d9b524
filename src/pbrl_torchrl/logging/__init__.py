"""Run logging to Rerun ``.rrd`` files and reading them back (see :mod:`.rerun_logger`, :mod:`.readback`)."""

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
from .rerun_logger import APPLICATION_ID, RunLogger, compact_rrd, make_blueprint, member_name, next_segment_path


def __getattr__(name: str):
    # RerunLogger imports torchrl (seconds): load it on first use so readback / plotting stay torch-free.
    if name == "RerunLogger":
        from .torchrl_logger import RerunLogger

        return RerunLogger
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "APPLICATION_ID",
    "RunLogger",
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
