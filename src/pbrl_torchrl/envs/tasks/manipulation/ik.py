"""Reset poses for a fixed-base hinge arm: batched damped-least-squares IK to a sampled EE pose.

Tasks sample an end-effector pose per reset env and need the joint angles that reach it; one
``mj_forward`` per iteration over just the reset envs, with a null-space pull to a home posture
that keeps the solution away from the joint limits.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch

from pbrl_torchrl.envs.engine import State
from pbrl_torchrl.envs.tasks.manipulation.rotations import quat_mul, rotation_distance
from pbrl_torchrl.envs.tasks.manipulation.tsi import pose_error

if TYPE_CHECKING:
    from pbrl_torchrl.envs.engine.backend import PhysicsBackend


def solve_ik(
    physics: PhysicsBackend,
    ids: torch.Tensor,
    pos: torch.Tensor,
    quat: torch.Tensor,
    *,
    ee_pose: Callable[[State], tuple[torch.Tensor, torch.Tensor]],
    jacobian: Callable[[State], torch.Tensor],
    arm_q: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    home: torch.Tensor,
    iterations: int,
    fields: tuple[str, ...] = ("site_xpos", "xquat", "xanchor", "xaxis"),
) -> None:
    """Writes the arm joints (``qpos[:, arm_q]``) of envs ``ids`` that bring the EE to ``pos``/``quat``;
    ``ee_pose`` and ``jacobian`` read the views named in ``fields`` (rows ``ids``)."""
    views = physics.views
    for _ in range(iterations):
        physics.forward(ids)
        s = {k: views[k][ids] for k in fields}
        err = pose_error(pos, quat, *ee_pose(s))
        jac = jacobian(s)
        jjt = torch.bmm(jac, jac.transpose(1, 2)) + 1e-3 * torch.eye(6, dtype=torch.float64)
        jpinv = torch.linalg.solve(jjt, jac).transpose(1, 2)  # (n, dof, 6) damped pseudo-inverse
        q = views["qpos"][ids][:, arm_q]
        null = torch.eye(jac.shape[-1], dtype=torch.float64) - torch.bmm(jpinv, jac)
        pull = 0.05 * (home - q)  # stay near the home posture, away from joint limits
        dq = torch.bmm(jpinv, err[:, :, None])[:, :, 0] + torch.bmm(null, pull[:, :, None])[:, :, 0]
        q = q + dq.clamp(-0.3, 0.3)
        q = torch.maximum(torch.minimum(q, high), low)
        qpos = views["qpos"][ids]
        qpos[:, arm_q] = q
        views["qpos"][ids] = qpos


def closer_gripper_twin(quat: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """A parallel gripper is symmetric under a half turn about its axis: of ``quat`` and its twin,
    the one closer to ``reference`` (less joint travel for the IK)."""
    twin = quat_mul(quat, quat.new_tensor([0.0, 0.0, 0.0, 1.0]).expand_as(quat))
    reference = reference.expand_as(quat)
    closer = rotation_distance(twin, reference) < rotation_distance(quat, reference)
    return torch.where(closer[:, None], twin, quat)
