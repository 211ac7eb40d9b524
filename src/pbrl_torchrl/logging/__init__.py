"""Run logging (the :class:`RunLog` contract; Rerun ``.rrd`` files by default, CSV as an option) and reading runs back."""

from typing import TYPE_CHECKING

from .base import RolloutViewLog, RunLog, open_run_log, register_logger
from .blueprint import make_blueprint
from .paths import APPLICATION_ID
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
from .rerun_logger import RerunRunLog, member_name
from .segments import compact_rrd, next_segment_path

if TYPE_CHECKING:  # loaded lazily in __getattr__; named here for type checkers and the API reference
    from .torchrl_logger import TorchRLRerunLogger


#: deprecated names, kept for one release: the old name -> the new one
_DEPRECATED = {"RunLogger": "RerunRunLog", "RerunLogger": "TorchRLRerunLogger"}


def __getattr__(name: str):
    if name in _DEPRECATED:
        import warnings

        warnings.warn(
            f"pbrl_torchrl.logging.{name} is deprecated: use pbrl_torchrl.logging.{_DEPRECATED[name]} (the same class)",
            DeprecationWarning,
            stacklevel=2,
        )
        name = _DEPRECATED[name]
        if name == "RerunRunLog":
            return RerunRunLog
    # TorchRLRerunLogger imports torchrl (seconds): load it on first use so readback / plotting stay torch-free.
    if name == "TorchRLRerunLogger":
        from .torchrl_logger import TorchRLRerunLogger

        return TorchRLRerunLogger
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "APPLICATION_ID",
    "RunLog",
    "RolloutViewLog",
    "RerunRunLog",
    "open_run_log",
    "register_logger",
    "TorchRLRerunLogger",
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
