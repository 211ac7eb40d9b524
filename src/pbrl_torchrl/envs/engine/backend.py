"""The physics-backend contract the env is written against (CPU ``mujoco.batch``, or MuJoCo Warp).

The env never calls MuJoCo directly: it writes controls into ``views["ctrl"]``, calls ``step``,
and hands ``views`` to the task. A backend that provides the same views (as torch tensors on its
device) and these few calls can replace :class:`~pbrl_torchrl.envs.engine.mjbatch.MjBatchBackend`
without touching the env or any task, as :class:`~pbrl_torchrl.envs.engine.warp_backend.WarpBackend`
does (docs/engine.md, "The GPU backend").
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import mujoco
import torch


class PhysicsBackend(Protocol):
    """B simulations of one model, exposed as live batched tensors."""

    model: mujoco.MjModel
    num_envs: int
    device: torch.device
    views: Mapping[str, torch.Tensor]
    """``qpos``, ``qvel``, ``ctrl`` (writable state) and the requested outputs, ``(B, ...)`` float64."""

    def step(self, nstep: int) -> torch.Tensor:
        """Advances every simulation ``nstep`` substeps; returns ``(B,)`` bool, True where it went unstable.

        Unstable means MuJoCo raised or warned (bad qpos/qvel/qacc/ctrl, arena full) or the state
        is not finite. Other simulations are unaffected; the env resets the flagged ones.
        """

    def reset(self, env_ids: torch.Tensor | None) -> None:
        """``mj_resetData`` for ``env_ids`` (state to the model defaults); no forward pass."""

    def forward(self, env_ids: torch.Tensor | None) -> None:
        """``mj_forward`` for ``env_ids`` so derived fields match their (new) state."""

    def model_field(self, name: str) -> torch.Tensor:
        """Writable per-env ``(B, ...)`` view of an MjModel field (``"opt.<name>"`` for options)."""

    def set_const(self, env_ids: torch.Tensor | None) -> None:
        """Recomputes ``mj_setConst``-derived constants after ``model_field`` edits."""


def load_model_fields_(backend: PhysicsBackend, saved: Mapping[str, torch.Tensor] | None) -> None:
    """Writes saved per-env model fields back into ``backend`` (``get_state``'s ``model_fields``),
    then recomputes the derived mass constants if a mass or inertia changed, as the
    randomization that set them did. Shared by the backends' ``set_state``."""
    masses_changed = False
    for name, value in (saved or {}).items():
        field = backend.model_field(name)
        if field.shape != value.shape:
            raise ValueError(
                f"model field {name!r} has shape {tuple(value.shape)}, this batch needs {tuple(field.shape)}"
            )
        field.copy_(value)
        masses_changed |= name in ("body_mass", "body_inertia")
    if masses_changed:
        backend.set_const(None)
