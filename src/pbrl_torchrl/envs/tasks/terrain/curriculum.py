"""The terrain curriculum (legged_gym's rule): per-env difficulty levels, moved at every episode end."""

from __future__ import annotations

import torch


def initial_levels(
    num_envs: int,
    num_levels: int,
    num_types: int,
    max_init_level: int,
    curriculum: bool,
    seed: int,
    device: torch.device,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(level, type)`` per env: types in equal contiguous blocks; levels uniform in
    ``[0, max_init_level]`` under the curriculum, over all levels without it (seeded by the terrain)."""
    ttype = torch.div(torch.arange(num_envs, device=device) * num_types, max(num_envs, 1), rounding_mode="floor")
    g = torch.Generator(device=device).manual_seed(seed)
    level = torch.randint(0, min(max_init_level, num_levels - 1) + 1, (num_envs,), generator=g, device=device)
    if not curriculum:
        level = torch.randint(0, num_levels, (num_envs,), generator=g, device=device)
    return level, ttype


def curriculum_update(
    level: torch.Tensor,
    distance: torch.Tensor,
    command_xy_norm: torch.Tensor,
    tile_size: float,
    episode_length_s: float,
    num_levels: int,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """New levels after an episode.

    Up one level if the robot walked more than half a tile; down one if it walked less than half
    the distance its command asked for over a full episode; clipped at 0; envs that solved the
    hardest level are sent to a uniformly random level.
    """
    up = distance > tile_size / 2
    down = (distance < command_xy_norm * episode_length_s * 0.5) & ~up
    new = level + up.long() - down.long()
    rand = torch.randint(0, num_levels, new.shape, generator=generator, device=new.device)
    return torch.where(new >= num_levels, rand, new.clamp(min=0))
