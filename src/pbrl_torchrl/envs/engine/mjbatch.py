"""CPU physics backend: B simulations of one MjModel stepped by ``mujoco.batch.Batch`` on all cores."""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable

import mujoco
import mujoco.batch
import numpy as np
import torch

from pbrl_torchrl.envs.engine import rne_post
from pbrl_torchrl.envs.engine.backend import load_model_fields_

STATE_FIELDS = ("qpos", "qvel", "ctrl")
# Outputs that only a step computes (via the rnePost plugin); they read zero after reset/forward,
# as in gymnasium, where mj_resetData zeroes them and mj_forward leaves them alone.
POST_STEP_FIELDS = frozenset({"cfrc_ext"})
# MuJoCo warnings that mean a simulation's state can no longer be trusted: every warning but
# mjWARN_INERTIA (a compile-time one), i.e. CONTACTFULL, CNSTRFULL, BADQPOS, BADQVEL, BADQACC, BADCTRL.
UNSTABLE_WARNINGS = slice(int(mujoco.mjtWarning.mjWARN_INERTIA) + 1, int(mujoco.mjtWarning.mjNWARNING))


def default_nthread() -> int:
    """CPUs this process may run on (the container's share, not the host's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS
        return os.cpu_count() or 1


def _view(array: np.ndarray) -> torch.Tensor:
    """Zero-copy torch view of a bound Batch array (outputs are flagged read-only; we never write them)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(array)


def _np_ids(env_ids: torch.Tensor | None) -> np.ndarray | None:
    if env_ids is None:
        return None
    return env_ids.detach().to("cpu", torch.int32).numpy()


class MjBatchBackend:
    """:class:`~pbrl_torchrl.envs.engine.backend.PhysicsBackend` over ``mujoco.batch.Batch``.

    ``views`` are ``torch.from_numpy`` views of the batch's bound arrays: writing ``views["ctrl"]``
    writes the simulations' state rows directly and outputs refresh in place after every call, so
    no per-step copies or per-env Python loops are involved (post-step fields excepted, one
    batched copy each).
    """

    def __init__(
        self, model: mujoco.MjModel, num_envs: int, nthread: int | None = None, fields: Iterable[str] = ()
    ) -> None:
        fields = tuple(dict.fromkeys(fields))
        if POST_STEP_FIELDS.intersection(fields) and not rne_post.has_plugin(model):
            raise ValueError(
                "cfrc_ext needs the model compiled with the rnePost plugin "
                "(pbrl_torchrl.envs.engine.rne_post.add_to_spec); build it with engine.model.build_model"
            )
        self.model = model
        self.num_envs = num_envs
        self.device = torch.device("cpu")
        nthread = default_nthread() if nthread is None else int(nthread)
        if nthread < 1:
            raise ValueError(f"nthread must be >= 1, got {nthread}")
        self.nthread = min(nthread, num_envs)
        self.batch = mujoco.batch.Batch(model, num_envs, self.nthread)
        views: dict[str, torch.Tensor] = {name: _view(self.batch.bind(name)) for name in STATE_FIELDS}
        self._post: list[tuple[torch.Tensor, torch.Tensor]] = []  # (bound, exposed copy)
        for name in fields:
            if name in views:
                continue
            bound = _view(self.batch.bind(name))
            if name in POST_STEP_FIELDS:
                exposed = torch.zeros_like(bound)
                self._post.append((bound, exposed))
                views[name] = exposed
            else:
                views[name] = bound
        self.views = views
        self._warning = _view(self.batch.warning)  # (B, mjNWARNING, 2): (last info, count)
        self._seen = self._warning_counts()
        self._model_fields: dict[str, torch.Tensor] = {}

    def _warning_counts(self) -> torch.Tensor:
        return self._warning[:, UNSTABLE_WARNINGS, 1].clone()

    def step(self, nstep: int) -> torch.Tensor:
        failed = None
        try:
            self.batch.step(nstep=nstep)
        except mujoco.batch.SimulationError as err:  # those sims kept their state; the rest ran
            failed = torch.as_tensor(err.ids, dtype=torch.long)
        counts = self._warning_counts()
        unstable = (counts > self._seen).any(1)
        self._seen = counts
        unstable |= ~torch.isfinite(self.views["qpos"]).all(1)
        unstable |= ~torch.isfinite(self.views["qvel"]).all(1)
        if failed is not None:
            unstable[failed] = True
        for bound, exposed in self._post:
            exposed.copy_(bound)
        return unstable

    def reset(self, env_ids: torch.Tensor | None) -> None:
        self.batch.reset(_np_ids(env_ids), stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._after_forward(env_ids)

    def forward(self, env_ids: torch.Tensor | None) -> None:
        self.batch.forward(_np_ids(env_ids))
        self._after_forward(env_ids)

    def _after_forward(self, env_ids: torch.Tensor | None) -> None:
        for _, exposed in self._post:
            if env_ids is None:
                exposed.zero_()
            else:
                exposed[env_ids] = 0.0
        self._seen = self._warning_counts()

    def get_state(self) -> dict[str, torch.Tensor]:
        """Copies of every integration-state row field (time, qpos, qvel, act, warm start, ctrl,
        applied forces, mocap, userdata, plugin state, ...): what the next step depends on; plus,
        under ``"derived"``, the exposed output views (``site_xpos``, ``sensordata``, ...) as the
        last step left them: tasks read them between steps (MuJoCo computes them at the start of
        a step, one substep behind ``qpos``), so a resume must not recompute them."""
        state: dict = {name: _view(self.batch.bind(name)).clone() for name in mujoco.batch._STATE_FIELDS}
        state["derived"] = {name: v.clone() for name, v in self.views.items() if name not in mujoco.batch._STATE_FIELDS}
        # per-env model fields a task randomized (friction, added mass): part of the episode too
        state["model_fields"] = {name: v.clone() for name, v in self._model_fields.items()}
        return state

    def set_state(self, state: dict) -> None:
        """Writes :meth:`get_state` back: the randomized model fields, the state rows, a forward
        pass for the bound outputs, then the saved output views (states saved without them keep
        the recomputed values)."""
        load_model_fields_(self, state.get("model_fields"))
        for name, value in state.items():
            if name in ("derived", "model_fields"):
                continue
            row = _view(self.batch.bind(name))
            if row.shape != value.shape:
                raise ValueError(
                    f"physics state {name!r} has shape {tuple(value.shape)}, this batch needs {tuple(row.shape)}"
                )
            row.copy_(value)
        self.forward(None)
        for name, value in (state.get("derived") or {}).items():
            if name in self.views and self.views[name].shape == value.shape:
                self.views[name].copy_(value)

    def model_field(self, name: str) -> torch.Tensor:
        if name not in self._model_fields:
            self._model_fields[name] = _view(self.batch.expand(name))
        return self._model_fields[name]

    def set_const(self, env_ids: torch.Tensor | None) -> None:
        self.batch.set_const(_np_ids(env_ids))
