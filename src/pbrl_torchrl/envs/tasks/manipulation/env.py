"""A MujocoBatchEnv for manipulation tasks whose actions are not raw controls.

The base engine writes the action straight into ``ctrl`` (action dim == ``nu``) and reports only
``("info", "unstable")``. Manipulation tasks need more, so :class:`ManipulationTask` adds hooks and
:class:`ManipulationEnv` calls them:

- ``action_dim``: the policy's action size (e.g. 6 pose increments + 1 gripper command);
- ``apply_action(s, action)``: once per env step, turns the action into controller targets;
- ``control(s)``: every ``ctrl_decimation`` physics substeps, writes ``ctrl`` (e.g. TSI torques);
- ``post_step(s, generator)``: after the physics, updates per-env task state (success detector,
  goals, observation noise) before observation and reward are computed;
- (``info_keys`` / ``info(s)`` and ``state_keys``, for every task, are the base ``Task``'s).

Per-env task state lives in ``(B, ...)`` tensors held by the task; ``randomize`` (called on every
reset with the ids being reset) re-initialises those rows.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded

from pbrl_torchrl.envs.engine.env import MujocoBatchEnv
from pbrl_torchrl.envs.engine.task import State, Task


class ManipulationTask(Task):
    action_mode = "unit"
    action_dim: int = 0
    ctrl_decimation: int = 1

    def check_action_mode(self) -> None:
        if self.action_mode != "unit":
            raise ValueError(
                f"{type(self).__name__} acts in [-1, 1]: action_mode must be 'unit', got {self.action_mode!r}"
            )

    def apply_action(self, s: State, action: torch.Tensor) -> None:
        raise NotImplementedError

    def control(self, s: State) -> None:
        """Writes ``s["ctrl"]`` in place (the only field a task may write)."""

    def post_step(self, s: State, generator: torch.Generator) -> None:
        """Updates per-env task state after the physics of one env step."""


class ManipulationEnv(MujocoBatchEnv):
    """:class:`MujocoBatchEnv` running a :class:`ManipulationTask` (see the module docstring)."""

    def __init__(self, task: ManipulationTask, num_envs: int, **kwargs) -> None:
        task.check_action_mode()
        super().__init__(task, num_envs, **kwargs)

    def _make_specs(self, obs_dim: int) -> None:
        super()._make_specs(obs_dim)
        bs, dev = self.batch_size, self.device
        self.action_spec = Bounded(-1.0, 1.0, shape=(*bs, self.task.action_dim), dtype=torch.float32, device=dev)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self._check_action(tensordict.get("action"))
        task, views = self.task, self.physics.views
        task.apply_action(views, action)
        pre = task.pre_step(views)
        unstable = torch.zeros(self.num_envs, dtype=torch.bool, device=self.physics.device)
        done = 0
        while done < self.frame_skip:
            n = min(task.ctrl_decimation, self.frame_skip - done)
            task.control(views)
            unstable |= self.physics.step(n)
            done += n
        task.post_step(views, self._generator)
        return self._finish_step(action, pre, unstable)

    def _reset_output(self, env_ids: torch.Tensor | None) -> TensorDictBase:
        # Task observations may read per-env task buffers, so always evaluate on the full batch.
        full = self.task.observation(self.physics.views).to(torch.float32)
        if env_ids is None:
            obs = full
        else:
            obs = self._last_obs.clone()
            obs[env_ids] = full[env_ids]
        b, pdev = self.num_envs, self.physics.device
        no = torch.zeros(b, dtype=torch.bool, device=pdev)
        zero = torch.zeros(b, dtype=torch.float64, device=pdev)
        return self._output(obs, None, {k: zero for k in self.task.reward_terms}, no, no, no)


ManipulationTask.env_class = ManipulationEnv  # what task_env_factory builds for a manipulation task
