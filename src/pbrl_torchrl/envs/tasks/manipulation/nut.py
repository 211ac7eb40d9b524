"""An M16-like hex nut built with MjSpec: 24 mm across flats, 13 mm thick, 16 mm hole, 30 g.

A hexagonal prism with a hole is not convex, so it is six boxes, one per flat side (the six small
corner wedges of the real prism are missing).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import torch

NUT_HALF_HEIGHT = 0.0065
NUT_APOTHEM = 0.012  # 24 mm across flats
NUT_HOLE_RADIUS = 0.008  # M16
NUT_MASS = 0.03


def add_hex_nut(
    parent: mujoco.MjsBody, name: str = "nut", pos: Sequence[float] = (0.5, 0.0, NUT_HALF_HEIGHT)
) -> mujoco.MjsBody:
    """A free hex nut: six boxes, one per flat, spanning hole radius .. apothem (convex pieces)."""
    body = parent.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_free")
    radial = NUT_APOTHEM - NUT_HOLE_RADIUS
    side = 2 * NUT_APOTHEM / math.sqrt(3)
    r = (NUT_APOTHEM + NUT_HOLE_RADIUS) / 2
    for k in range(6):
        a = k * math.pi / 3
        body.add_geom(
            name=f"{name}_side{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[radial / 2, side / 2, NUT_HALF_HEIGHT],
            pos=[r * math.cos(a), r * math.sin(a), 0.0],
            quat=[math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)],
            mass=NUT_MASS / 6,
            friction=[1.0, 0.005, 0.0001],
            condim=4,
            rgba=[0.7, 0.7, 0.75, 1.0],
        )
    return body


def sample_nut_poses(
    n: int, mean: Sequence[float], half_range: Sequence[float], generator: torch.Generator, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """Resting poses ``(pos (n, 3), quat (n, 4))``: position uniform in ``mean +- half_range`` (not
    below the table), yaw uniform over the nut's 60 degree symmetry."""
    f64 = {"dtype": torch.float64, "device": device}
    lo = torch.as_tensor(mean, **f64) - torch.as_tensor(half_range, **f64)
    span = 2 * torch.as_tensor(half_range, **f64)
    pos = lo + span * torch.rand(n, 3, generator=generator, **f64)
    pos[:, 2] = pos[:, 2].clamp_min(NUT_HALF_HEIGHT)
    yaw = (math.pi / 3) * torch.rand(n, generator=generator, **f64)
    zero = torch.zeros_like(yaw)
    return pos, torch.stack((torch.cos(yaw / 2), zero, zero, torch.sin(yaw / 2)), 1)
