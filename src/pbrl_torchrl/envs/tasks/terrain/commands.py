"""Velocity commands of the legged task (Isaac Gym's AnymalTerrain): sampling, heading control, schedules."""

from __future__ import annotations

import torch

from pbrl_torchrl.envs.tasks.terrain.frames import wrap_to_pi, yaw_of


def uniform(
    n: int, lo: float, hi: float, *shape: int, generator: torch.Generator | None, device: torch.device
) -> torch.Tensor:
    """``U(lo, hi)`` float64 of shape ``(n, *shape)`` from the env's generator (one stream for the whole task)."""
    u = torch.rand(n, *shape, generator=generator, dtype=torch.float64, device=device)
    return lo + (hi - lo) * u


def sample_commands(
    n: int,
    lin_vel_x_range: tuple[float, float],
    lin_vel_y_range: tuple[float, float],
    yaw_rate_range: tuple[float, float],
    min_norm: float,
    *,
    generator: torch.Generator | None,
    device: torch.device,
) -> torch.Tensor:
    """``(n, 3)`` commands ``vx, vy, yaw rate``; xy commands shorter than ``min_norm`` are zeroed (Isaac)."""
    cmd = torch.stack(
        [
            uniform(n, *r, generator=generator, device=device)
            for r in (lin_vel_x_range, lin_vel_y_range, yaw_rate_range)
        ],
        1,
    )
    cmd[:, :2] *= cmd[:, :2].norm(dim=1, keepdim=True) > min_norm
    return cmd


def heading_yaw_rate(heading_target: torch.Tensor, quat: torch.Tensor) -> torch.Tensor:
    """Heading commands turn into a yaw-rate command ``clip(0.5 * wrap(heading - yaw), -1, 1)``."""
    return (0.5 * wrap_to_pi(heading_target - yaw_of(quat))).clamp(-1.0, 1.0)


def due(steps: torch.Tensor, period_s: float, dt: float) -> torch.Tensor:
    """Envs whose episode step count is a positive multiple of ``period_s`` (resampling, pushes)."""
    return (steps > 0) & (steps % max(round(period_s / dt), 1) == 0)
