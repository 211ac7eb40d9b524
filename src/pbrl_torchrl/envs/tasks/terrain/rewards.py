"""Legged-locomotion reward terms (Isaac Gym's AnymalTerrain / legged_gym), as pure functions of a step.

The task's per-step state update (feet air time, contacts, previous velocities and actions; see
:func:`update_feet`) runs once and packs what the terms read into a :class:`GaitStep`; every term
below only reads it, so a term can be reweighted or switched off without touching the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class GaitStep:
    """What the terms read after one env step (base-frame velocities, ``(B, ...)`` float64)."""

    lin_vel: torch.Tensor  # (B, 3) base linear velocity
    ang_vel: torch.Tensor  # (B, 3) base angular velocity
    dof_vel: torch.Tensor  # (B, 12)
    last_dof_vel: torch.Tensor  # (B, 12) the previous step's
    commands: torch.Tensor  # (B, 3) vx, vy, yaw rate
    action: torch.Tensor  # (B, 12)
    last_action: torch.Tensor  # (B, 12)
    actuator_force: torch.Tensor  # (B, 12)
    foot_forces: torch.Tensor  # (B, 4, 3) world force of the terrain on each foot
    collisions: torch.Tensor  # (B,) thigh bodies / calf capsules touching the terrain
    air_time: torch.Tensor  # (B, 4) seconds each foot has been in the air, this step included
    first_contact: torch.Tensor  # (B, 4) bool: the foot lands this step
    dt: float
    tracking_sigma: float
    air_time_target: float


def update_feet(
    air_time: torch.Tensor, last_contacts: torch.Tensor, contact: torch.Tensor, dt: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Isaac's air-time bookkeeping: ``(air time this step, first contacts, air time carried on)``.

    A contact counts if it holds now or held at the previous step (legged_gym's filter for
    flickering contact reports); a foot in contact restarts its air time at 0.
    """
    contact_filt = contact | last_contacts
    first_contact = (air_time > 0) & contact_filt
    air_time = air_time + dt
    return air_time, first_contact, air_time * ~contact_filt


def lin_vel_xy(c: GaitStep) -> torch.Tensor:
    return torch.exp(-(c.commands[:, :2] - c.lin_vel[:, :2]).square().sum(1) / c.tracking_sigma)


def ang_vel_z(c: GaitStep) -> torch.Tensor:
    return torch.exp(-(c.commands[:, 2] - c.ang_vel[:, 2]).square() / c.tracking_sigma)


def lin_vel_z(c: GaitStep) -> torch.Tensor:
    return c.lin_vel[:, 2].square()


def ang_vel_xy(c: GaitStep) -> torch.Tensor:
    return c.ang_vel[:, :2].square().sum(1)


def torque(c: GaitStep) -> torch.Tensor:
    return c.actuator_force.square().sum(1)


def joint_acc(c: GaitStep) -> torch.Tensor:
    return ((c.last_dof_vel - c.dof_vel) / c.dt).square().sum(1)


def action_rate(c: GaitStep) -> torch.Tensor:
    return (c.last_action - c.action).square().sum(1)


def collision(c: GaitStep) -> torch.Tensor:
    return c.collisions.to(torch.float64)


def feet_air_time(c: GaitStep) -> torch.Tensor:
    """``sum((t_air - target) * first_contact)``, paid only while the robot is asked to move."""
    return ((c.air_time - c.air_time_target) * c.first_contact).sum(1) * (c.commands[:, :2].norm(dim=1) > 0.1)


def stumble(c: GaitStep) -> torch.Tensor:
    """Any foot pushed sideways harder than 5x its vertical force (hitting a step's edge)."""
    ff = c.foot_forces
    return (ff[:, :, :2].norm(dim=2) > 5 * ff[:, :, 2].abs()).any(1).to(torch.float64)


GAIT_TERMS = {
    f.__name__: f
    for f in (
        lin_vel_xy,
        ang_vel_z,
        lin_vel_z,
        ang_vel_xy,
        torque,
        joint_acc,
        action_rate,
        collision,
        feet_air_time,
        stumble,
    )
}
