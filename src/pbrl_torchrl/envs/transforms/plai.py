"""PLAI, the policy-level action integrator (Tang et al., IndustReal, 2023), as a TorchRL Transform.

A pose-increment task moves its controller target to ``measured_pose (+) scale * a_t``. PLAI
instead integrates the target from the *previous target*:

    p*_t = p*_{t-1} + pos_scale * a_pos,        q*_t = exp(rot_scale * a_rot) * q*_{t-1},

with ``p*_0, q*_0`` the measured pose at reset. Steady-state errors of the low-level controller
(friction, gain errors, unmodelled gravity) are then integrated away, as integral action does.
The transform works with any task whose action starts with ``[position increment (3), rotation
vector increment (3)]`` (other entries, e.g. a gripper command, pass through) and whose observation
holds the measured position and ``w, x, y, z`` quaternion: it rewrites the action into the
increment from the measured pose that reaches the integrated target, so the task needs no change.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from pbrl_torchrl.envs.tasks.manipulation.rotations import (
    axis_angle_to_quat,
    quat_conj,
    quat_mul,
    quat_to_axis_angle,
)


def plai_update(target_pos, target_quat, action, pos_scale: float, rot_scale: float):
    """One PLAI integration step: the new ``(target_pos, target_quat)`` from the previous target."""
    pos = target_pos + pos_scale * action[..., :3]
    quat = quat_mul(axis_angle_to_quat(rot_scale * action[..., 3:6]), target_quat)
    return pos, quat / quat.norm(dim=-1, keepdim=True)


class PLAI(Transform):
    """Integrates pose targets from the previous target (see the module docstring).

    Args:
        pos_scale: the task's position action scale (m per unit action).
        rot_scale: the task's rotation action scale (rad per unit action).
        pos_index: start of the measured position (3) in the observation; the quaternion (4)
            follows it directly.
        action_key: where the action lives.
        observation_key: where the observation lives.
        max_offset: optional bound (m) on target - measured position (anti-windup); None = off.
    """

    def __init__(
        self,
        pos_scale: float,
        rot_scale: float,
        pos_index: int,
        action_key: str = "action",
        observation_key: str = "observation",
        max_offset: float | None = None,
    ) -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.pos_scale, self.rot_scale = float(pos_scale), float(rot_scale)
        self.pos_index = int(pos_index)
        self.action_key, self.observation_key = action_key, observation_key
        self.max_offset = max_offset
        self.target_pos: torch.Tensor | None = None
        self.target_quat: torch.Tensor | None = None
        self._continue_on_full_reset = False  # set by load_transform_state (resume)

    def transform_state(self) -> dict:
        """The integrated targets, for run checkpoints (``None`` before the first reset)."""
        if self.target_pos is None:
            return {"target_pos": None, "target_quat": None}
        return {"target_pos": self.target_pos.clone(), "target_quat": self.target_quat.clone()}

    def load_transform_state(self, state: dict) -> None:
        """Restores :meth:`transform_state`; like the engine's ``load_env_state``, the next full
        reset (a new collector's first one) then continues the saved targets."""
        if state.get("target_pos") is None:
            self.target_pos = self.target_quat = None
            return
        self.target_pos, self.target_quat = state["target_pos"].clone(), state["target_quat"].clone()
        self._continue_on_full_reset = True

    @classmethod
    def for_franka(cls, task) -> PLAI:
        return cls(task.pos_action_scale, task.rot_action_scale, pos_index=8)

    def _measured(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        i = self.pos_index
        return obs[..., i : i + 3].to(torch.float64), obs[..., i + 3 : i + 7].to(torch.float64)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        pos, quat = self._measured(tensordict_reset.get(self.observation_key))
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if (
            self._continue_on_full_reset
            and mask is None
            and self.target_pos is not None
            and self.target_pos.shape == pos.shape
        ):
            self._continue_on_full_reset = False  # resumed: the env continues its episodes, and so do the targets
            return tensordict_reset
        self._continue_on_full_reset = False
        if self.target_pos is None or self.target_pos.shape != pos.shape or mask is None:
            self.target_pos, self.target_quat = pos.clone(), quat.clone()
        else:
            m = mask.reshape(pos.shape[:-1] + (1,))
            self.target_pos = torch.where(m, pos, self.target_pos)
            self.target_quat = torch.where(m, quat, self.target_quat)
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        pos, quat = self._measured(tensordict.get(self.observation_key))
        if self.target_pos is None or self.target_pos.shape != pos.shape:
            self.target_pos, self.target_quat = pos.clone(), quat.clone()
        a = action.to(torch.float64)
        tp, tq = plai_update(self.target_pos, self.target_quat, a, self.pos_scale, self.rot_scale)
        if self.max_offset is not None:
            off = tp - pos
            n = off.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            tp = pos + off * (n.clamp(max=self.max_offset) / n)
        self.target_pos, self.target_quat = tp, tq
        env_pos = (tp - pos) / self.pos_scale
        env_rot = quat_to_axis_angle(quat_mul(tq, quat_conj(quat))) / self.rot_scale
        new = torch.cat((env_pos, env_rot, a[..., 6:]), -1).to(action.dtype)
        out = tensordict.clone(False)
        out.set(self.action_key, new)
        return out

    def transform_action_spec(self, action_spec):
        return action_spec
