"""Floating-base frame helpers (MuJoCo quaternions ``w, x, y, z``, batched ``(B, 4)``), float64 torch."""

from __future__ import annotations

import math

import torch


def quat_rotate_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R(q)^T v``: a world vector in the base frame (Isaac Gym's formula, so values match it)."""
    w, u = q[:, :1], q[:, 1:]
    return v * (2 * w * w - 1) - torch.cross(u, v, dim=1) * w * 2 + u * (u * v).sum(1, keepdim=True) * 2


def yaw_of(q: torch.Tensor) -> torch.Tensor:
    """Heading angle of the base (rotation about world z), in (-pi, pi]."""
    w, x, y, z = q.unbind(1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_to_pi(a: torch.Tensor) -> torch.Tensor:
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def base_kinematics(qpos: torch.Tensor, qvel: torch.Tensor, default_pose: torch.Tensor) -> dict[str, torch.Tensor]:
    """A free-joint base's velocities and gravity in its own frame, and the joints (Isaac's observation
    quantities): ``lin_vel``, ``ang_vel``, ``gravity`` ``(B, 3)``; ``dof_pos`` (from the default), ``dof_vel``."""
    quat = qpos[:, 3:7]
    grav = torch.zeros_like(qvel[:, :3])
    grav[:, 2] = -1.0
    return {
        "lin_vel": quat_rotate_inverse(quat, qvel[:, :3]),  # free joint: world linear velocity
        "ang_vel": qvel[:, 3:6],  # free joint: body-frame angular velocity
        "gravity": quat_rotate_inverse(quat, grav),
        "dof_pos": qpos[:, 7:] - default_pose,
        "dof_vel": qvel[:, 6:],
    }
