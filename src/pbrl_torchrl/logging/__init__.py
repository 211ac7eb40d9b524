"""Run logging to Rerun ``.rrd`` files and reading them back (see :mod:`.rerun_logger`, :mod:`.readback`)."""

from .readback import (
    group_segments,
    read_events,
    read_member_scalars,
    read_population_scalars,
    read_run,
    recording_id,
    segment_paths,
)
from .rerun_logger import APPLICATION_ID, RunLogger, member_name

__all__ = [
    "APPLICATION_ID",
    "RunLogger",
    "member_name",
    "read_member_scalars",
    "read_population_scalars",
    "read_events",
    "read_run",
    "recording_id",
    "segment_paths",
    "group_segments",
]
