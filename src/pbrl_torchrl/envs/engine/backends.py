"""Which physics backend an env runs on: ``backend="mjbatch"`` (CPU, default) or ``"warp"`` (MuJoCo Warp).

The one place that turns the env's ``backend`` option into a compiled model plus a
:class:`~pbrl_torchrl.envs.engine.backend.PhysicsBackend`, so ``env.py`` stays backend-agnostic
and MuJoCo Warp is imported only when asked for.
"""

from __future__ import annotations

import mujoco
import torch

from pbrl_torchrl.envs.engine.backend import PhysicsBackend
from pbrl_torchrl.envs.engine.mjbatch import MjBatchBackend
from pbrl_torchrl.envs.engine.model import build_model
from pbrl_torchrl.envs.engine.task import Task
from pbrl_torchrl.envs.engine.warp_compat import make_warp_compatible

BACKENDS = ("mjbatch", "warp")


def check_backend(backend: str) -> str:
    """``backend`` if it names one of :data:`BACKENDS`, else a ``ValueError`` listing them."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(repr(b) for b in BACKENDS)}; got {backend!r}")
    return backend


def make_physics(
    task: Task,
    num_envs: int,
    backend: str = "mjbatch",
    device: str | torch.device = "cpu",
    nthread: int | None = None,
    warp_model: bool = False,
    physics_kwargs: dict | None = None,
) -> tuple[mujoco.MjModel, PhysicsBackend, list[str]]:
    """``(model, physics, model_changes)`` for ``task``.

    ``"mjbatch"`` runs on the CPU whatever ``device`` the outputs go to; ``warp_model=True`` gives
    it the model edits MuJoCo Warp needs (``warp_compat``), so it simulates exactly the GPU's
    physics (the oracle tests; evaluating a GPU-trained policy on CPU). ``"warp"`` always uses the
    edited model and runs on ``device`` (``cpu`` or ``cuda[:i]``); ``nthread`` does not apply.
    ``model_changes`` lists the edits, one line each (empty when there were none).
    """
    check_backend(backend)
    kwargs = dict(physics_kwargs or {})
    if backend == "mjbatch":
        model = build_model(task)
        changes = make_warp_compatible(model) if warp_model else []
        return model, MjBatchBackend(model, num_envs, nthread, task.data_fields, **kwargs), changes
    from pbrl_torchrl.envs.engine.warp_backend import WarpBackend  # imports warp lazily

    # MuJoCo Warp computes cfrc_ext itself (opt.run_rne_postconstraint): no rnePost plugin
    model = build_model(task, rne_plugin=False)
    changes = make_warp_compatible(model)
    return model, WarpBackend(model, num_envs, device, task.data_fields, **kwargs), changes
