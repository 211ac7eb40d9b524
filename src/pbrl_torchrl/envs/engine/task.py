"""The task interface: what a task supplies to the batched engine, in vectorized torch.

A task never sees a single environment. Every function receives ``s``, a mapping from MjData
field names (``"qpos"``, ``"qvel"``, ``"ctrl"`` and whatever the task lists in ``data_fields``)
to live float64 tensors of shape ``(B, ...)``, and returns batched tensors. Because the task only
talks to tensors, the same task file runs on the CPU ``mujoco.batch`` backend and on a future GPU
backend (MuJoCo Warp's arrays are zero-copy torch tensors too); see docs/engine.md.
"""

from __future__ import annotations

import abc
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import mujoco
import torch

if TYPE_CHECKING:
    from pbrl_torchrl.envs.engine.backend import PhysicsBackend

State = Mapping[str, torch.Tensor]
"""Field name -> live ``(B, ...)`` float64 view. Read-only for tasks (the engine owns writes)."""

ActionMode = Literal["ctrlrange", "unit"]


class Task(abc.ABC):
    """Base class for a batched MuJoCo task. Subclass it in one small file and register a factory.

    Class attributes a task sets:
        frame_skip: physics substeps per env step (MujocoBatchEnv's ``frame_skip`` overrides it).
        max_episode_steps: time limit; the env reports ``truncated`` when it is reached.
        action_mode: ``"ctrlrange"`` (actions are controls, bounded by the model's ``ctrlrange``,
            as gymnasium does) or ``"unit"`` (actions in [-1, 1], mapped affinely onto ``ctrlrange``).
        data_fields: MjData outputs the task reads besides ``qpos``/``qvel``/``ctrl``. Only these
            are copied out of the simulations after each call, so list just what is used.
            ``"cfrc_ext"`` makes the engine run ``mj_rnePostConstraint`` after every step, as
            gymnasium does; it reads zero right after a reset or ``set_physics_state``.
        reward_terms: names of the terms :meth:`reward` returns (exposed as ``("reward_terms", name)``).
        info_keys: names of the extra per-env floats :meth:`info` returns (exposed as
            ``("info", name)``, logged per member and at episode ends, e.g. ``success``).
        state_keys: per-env task buffers (attributes of the task, ``(B, ...)`` tensors) that
            :meth:`state_dict` saves with the env's state, so a resumed run continues exactly.

    What the package needs to know about a task beyond this (its success key, its deployment
    variant) is declared where it registers: ``register_env(name, success_key=..., deployment=...)``.
    """

    frame_skip: int = 1
    max_episode_steps: int = 1000
    action_mode: ActionMode = "ctrlrange"
    data_fields: ClassVar[tuple[str, ...]] = ()
    reward_terms: ClassVar[tuple[str, ...]] = ()
    info_keys: ClassVar[tuple[str, ...]] = ()
    state_keys: ClassVar[tuple[str, ...]] = ()
    num_envs: int = 0  # set by the env before setup(), so tasks can size their per-env buffers
    observed_ids: torch.Tensor | None = None  # set by the env: the rows a partial-reset observation is for

    # -- model -----------------------------------------------------------------------------
    @abc.abstractmethod
    def model_source(self) -> str | os.PathLike:
        """An MJCF file path, or an MJCF XML string (anything starting with ``<``)."""

    def edit_spec(self, spec: mujoco.MjSpec) -> None:  # noqa: B027 (an optional hook: empty by default)
        """Optional edit of the model before compilation (add terrain, sensors, ...)."""

    def setup(self, model: mujoco.MjModel, device: torch.device) -> None:
        """Caches model constants as tensors on ``device``; called once by the env after compilation."""
        self.init_qpos = torch.as_tensor(model.qpos0.copy(), dtype=torch.float64, device=device)
        self.init_qvel = torch.zeros(model.nv, dtype=torch.float64, device=device)

    # -- per step --------------------------------------------------------------------------
    def pre_step(self, s: State) -> Any:
        """Captures (clones) whatever :meth:`reward` needs from before the step, e.g. positions."""
        return None

    @abc.abstractmethod
    def observation(self, s: State) -> torch.Tensor:
        """``(B, obs_dim)`` float64 observation (the env casts it to float32)."""

    @abc.abstractmethod
    def reward(
        self, s: State, pre: Any, action: torch.Tensor, dt: float
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Returns ``(reward (B,), {term name: (B,)})``; ``action`` is the policy's action as float64."""

    def info(self, s: State) -> dict[str, torch.Tensor]:
        """``{key: (B,)}`` for every name in ``info_keys`` (after the step's reward and termination)."""
        return {}

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: getattr(self, k).clone() for k in self.state_keys}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        for k in self.state_keys:
            if k in state:  # a buffer added after the checkpoint was written keeps its reset value
                setattr(self, k, state[k].clone())

    def terminated(self, s: State) -> torch.Tensor:
        """``(B,)`` bool: the episode ended in a terminal state (not a time limit)."""
        return torch.zeros(s["qpos"].shape[0], dtype=torch.bool, device=s["qpos"].device)

    # -- reset -----------------------------------------------------------------------------
    @abc.abstractmethod
    def reset_state(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Initial ``(qpos (n, nq), qvel (n, nv))`` for ``n`` envs being reset (initial-state noise)."""

    def randomize(self, physics: PhysicsBackend, env_ids: torch.Tensor, generator: torch.Generator) -> None:  # noqa: B027 (an optional hook: empty by default)
        """Per-env randomization hook, called on every reset before ``mj_forward``.

        Write per-env model parameters through ``physics.model_field(name)[env_ids] = ...`` (e.g.
        ``"geom_friction"``, ``"body_mass"``; call ``physics.set_const(env_ids)`` after editing
        fields that ``mj_setConst`` derives from). Default: no randomization.
        """
