"""Batched quaternion helpers (MuJoCo convention: ``w, x, y, z``), float64 torch."""

from __future__ import annotations

import torch


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        -1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def positive_w(q: torch.Tensor) -> torch.Tensor:
    """``q`` or ``-q`` (the same rotation), whichever has ``w >= 0``: the sign :func:`mat_to_quat` returns."""
    return torch.where(q[..., :1] < 0, -q, q)


def quat_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Rotation vector (axis * angle, angle in [0, pi]) of unit quaternions ``(..., 4)``."""
    q = torch.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    n = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(n, q[..., :1])
    scale = torch.where(n > 1e-12, angle / n.clamp_min(1e-12), torch.full_like(n, 2.0))
    return v * scale


def axis_angle_to_quat(r: torch.Tensor) -> torch.Tensor:
    angle = r.norm(dim=-1, keepdim=True)
    half = angle / 2
    k = torch.where(angle > 1e-12, torch.sin(half) / angle.clamp_min(1e-12), torch.full_like(angle, 0.5))
    return torch.cat((torch.cos(half), r * k), -1)


def quat_from_euler_xyz(roll: torch.Tensor, pitch: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Isaac Gym's ``quat_from_euler_xyz``: R = Rz(yaw) Ry(pitch) Rx(roll), returned as ``w, x, y, z``."""
    cr, sr = torch.cos(roll / 2), torch.sin(roll / 2)
    cp, sp = torch.cos(pitch / 2), torch.sin(pitch / 2)
    cy, sy = torch.cos(yaw / 2), torch.sin(yaw / 2)
    return torch.stack(
        (
            cy * cr * cp + sy * sr * sp,
            cy * sr * cp - sy * cr * sp,
            cy * cr * sp + sy * sr * cp,
            sy * cr * cp - cy * sr * sp,
        ),
        -1,
    )


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotates vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def rotation_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle (rad, in [0, pi]) of the rotation between unit quaternions ``a`` and ``b``."""
    d = quat_mul(a, quat_conj(b))
    return 2 * torch.asin(d[..., 1:].norm(dim=-1).clamp(max=1.0))


def mat_to_quat(m: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(..., 4)`` from row-major rotation matrices ``(..., 9)`` or ``(..., 3, 3)``."""
    m = m.reshape(*m.shape[:-1], 3, 3) if m.shape[-1] == 9 else m
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    w = 0.5 * torch.sqrt((1 + m00 + m11 + m22).clamp_min(0))
    x = 0.5 * torch.sqrt((1 + m00 - m11 - m22).clamp_min(0))
    y = 0.5 * torch.sqrt((1 - m00 + m11 - m22).clamp_min(0))
    z = 0.5 * torch.sqrt((1 - m00 - m11 + m22).clamp_min(0))
    x = torch.copysign(x, m[..., 2, 1] - m[..., 1, 2])
    y = torch.copysign(y, m[..., 0, 2] - m[..., 2, 0])
    z = torch.copysign(z, m[..., 1, 0] - m[..., 0, 1])
    q = torch.stack((w, x, y, z), -1)
    return q / q.norm(dim=-1, keepdim=True)
