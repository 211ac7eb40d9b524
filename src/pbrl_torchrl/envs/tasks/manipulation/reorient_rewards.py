"""In-hand reorientation reward terms (Isaac Gym's ShadowHand ``compute_hand_reward``), pure functions of a step.

The task packs what the terms read into a :class:`HandStep` once per step; each term only reads
it, so its weight (``reward_scales``) can change, or be 0, without touching the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class HandStep:
    """What the reward terms read after one env step."""

    goal_dist: torch.Tensor  # cube to palm goal position, metres
    rot_dist: torch.Tensor  # cube to goal orientation, radians
    hit: torch.Tensor  # goal reached this step
    fell: torch.Tensor  # cube dropped (the episode ends)
    action: torch.Tensor
    rot_eps: float


def dist(c: HandStep) -> torch.Tensor:
    return c.goal_dist


def rot(c: HandStep) -> torch.Tensor:
    return 1.0 / (c.rot_dist.abs() + c.rot_eps)


def action_norm(c: HandStep) -> torch.Tensor:
    return c.action.square().sum(1)


def success(c: HandStep) -> torch.Tensor:
    return c.hit.to(torch.float64)


def fall(c: HandStep) -> torch.Tensor:
    return c.fell.to(torch.float64)


HAND_TERMS = {"dist": dist, "rot": rot, "action": action_norm, "success": success, "fall": fall}
