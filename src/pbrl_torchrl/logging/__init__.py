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
from .rerun_logger import APPLICATION_ID, RunLogger, compact_rrd, make_blueprint, member_name, next_segment_path

__all__ = [
    "APPLICATION_ID",
    "RunLogger",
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
    "group_segments",
]
