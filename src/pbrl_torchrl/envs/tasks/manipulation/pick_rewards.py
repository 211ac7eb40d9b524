"""Pick reward terms (Factory's pick, as the PBRL paper's Franka task uses them), pure functions of a step.

The task packs what the terms read into a :class:`PickStep` once per step; each term only reads
it, so its weight (``reward_scales``) can change, or be 0, without touching the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pbrl_torchrl.envs.tasks.manipulation.rotations import quat_rotate


def keypoint_distance(
    ee_pos: torch.Tensor, ee_quat: torch.Tensor, obj_pos: torch.Tensor, obj_quat: torch.Tensor, offsets: torch.Tensor
) -> torch.Tensor:
    """Factory's keypoint distance, ``(B,)``: the mean distance of points at ``offsets`` along the
    gripper's axis and the object's z axis (position and alignment in one number; the gripper
    pointing down matches the object's axis up)."""
    z = ee_pos.new_tensor([0.0, 0.0, 1.0]).expand_as(ee_pos)
    g_axis = -quat_rotate(ee_quat, z)
    n_axis = quat_rotate(obj_quat, z)
    k = offsets[None, :, None]
    kp_g = ee_pos[:, None] + k * g_axis[:, None]
    kp_n = obj_pos[:, None] + k * n_axis[:, None]
    return (kp_g - kp_n).norm(dim=-1).mean(1)


@dataclass(frozen=True)
class PickStep:
    """What the reward terms read after one env step."""

    ee_pos: torch.Tensor
    ee_quat: torch.Tensor
    nut_pos: torch.Tensor
    nut_quat: torch.Tensor
    keypoints: torch.Tensor  # offsets along the gripper's / nut's axis
    both: torch.Tensor  # float64 1.0 with both fingers on the nut
    lift_height: torch.Tensor  # nut height above rest, capped at the success height
    new_success: torch.Tensor
    action: torch.Tensor


def reach(c: PickStep) -> torch.Tensor:
    """The keypoint distance from the grasp pose (a cost: its weight is negative)."""
    return keypoint_distance(c.ee_pos, c.ee_quat, c.nut_pos, c.nut_quat, c.keypoints)


def grasp(c: PickStep) -> torch.Tensor:
    return c.both


def lift(c: PickStep) -> torch.Tensor:
    return c.lift_height * c.both


def action_norm(c: PickStep) -> torch.Tensor:
    return c.action.square().sum(1)


def first_success(c: PickStep) -> torch.Tensor:
    return c.new_success.to(torch.float64)


PICK_TERMS = {"reach": reach, "grasp": grasp, "lift": lift, "action": action_norm, "success": first_success}
