"""A population split over torch.distributed ranks (the names this module has always exported).

The group and its collectives live in :mod:`pbrl_torchrl.population.group`; the PBT hook is one
class for every world size, :class:`~pbrl_torchrl.population.pbt.PopulationTrainer` (pass it
``group=``). ``DistributedPopulationTrainer`` is its deprecated old name.
"""

from __future__ import annotations

import warnings
from typing import Any

from pbrl_torchrl.population.group import (
    LocalGroup,
    MemberSlices,
    MemberState,
    PeerLostError,
    PlanMismatchError,
    PopulationGroup,
    _leaves,  # noqa: F401  (benchmarks/bench_distributed.py)
    pack_rows,
    packed_size,
    unpack_rows_,
)

__all__ = [
    "LocalGroup",
    "MemberSlices",
    "MemberState",
    "PeerLostError",
    "PlanMismatchError",
    "PopulationGroup",
    "DistributedPopulationTrainer",  # noqa: F822 (deprecated, given by __getattr__ below)
    "pack_rows",
    "packed_size",
    "unpack_rows_",
]


def __getattr__(name: str) -> Any:
    if name == "DistributedPopulationTrainer":
        from pbrl_torchrl.population.pbt import PopulationTrainer

        warnings.warn(
            "DistributedPopulationTrainer is PopulationTrainer(..., group=group) now; the old name will be removed",
            DeprecationWarning,
            stacklevel=2,
        )
        return PopulationTrainer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
