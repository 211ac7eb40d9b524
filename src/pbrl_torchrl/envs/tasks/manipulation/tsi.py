"""Task-space impedance (TSI) control for fixed-base arms with hinge joints, batched in torch.

Jacobians: ``mujoco.mj_jacSite`` works on one ``MjData`` at a time (a Python loop over envs). For
a chain of hinge joints the site Jacobian is known in closed form from quantities MuJoCo already
computes for every simulation in the batch: joint ``i`` with world axis ``a_i`` (``xaxis``) through
the anchor ``p_i`` (``xanchor``) contributes ``[a_i x (p_site - p_i); a_i]``. So the whole batch's
Jacobians are a few vectorized tensor ops over bound views, with no per-env Python (tested against
``mj_jacSite`` in tests/tasks/test_franka_nut_pick.py).
"""

from __future__ import annotations

import torch

from pbrl_torchrl.envs.tasks.manipulation.rotations import quat_conj, quat_mul, quat_to_axis_angle

FRANKA_KP = (1000.0, 1000.0, 1000.0, 50.0, 50.0, 50.0)
FRANKA_KD = (63.25, 63.25, 63.25, 1.414, 1.414, 1.414)


def hinge_site_jacobian(xanchor: torch.Tensor, xaxis: torch.Tensor, site_pos: torch.Tensor) -> torch.Tensor:
    """``(B, 6, n)`` site Jacobian (linear rows first) of ``n`` hinge joints that all move the site.

    ``xanchor``/``xaxis``: ``(B, n, 3)`` world anchors and axes of those joints; ``site_pos``: ``(B, 3)``.
    """
    lin = torch.cross(xaxis, site_pos[:, None, :] - xanchor, dim=-1)  # (B, n, 3)
    return torch.cat((lin, xaxis), dim=-1).transpose(1, 2)


def pose_error(target_pos, target_quat, pos, quat) -> torch.Tensor:
    """``(B, 6)``: position error and world-frame rotation vector taking ``quat`` to ``target_quat``."""
    rot = quat_to_axis_angle(quat_mul(target_quat, quat_conj(quat)))
    return torch.cat((target_pos - pos, rot), -1)


def tsi_torque(
    jac: torch.Tensor, err: torch.Tensor, qvel: torch.Tensor, kp: torch.Tensor, kd: torch.Tensor, bias: torch.Tensor
) -> torch.Tensor:
    """``tau = J^T (Kp * err - Kd * J qdot) + qfrc_bias`` (gravity/Coriolis compensation), ``(B, n)``."""
    ee_vel = torch.bmm(jac, qvel[:, :, None])[:, :, 0]
    wrench = kp * err - kd * ee_vel
    return torch.bmm(jac.transpose(1, 2), wrench[:, :, None])[:, :, 0] + bias
