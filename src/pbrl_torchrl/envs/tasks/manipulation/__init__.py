"""Shared pieces of the manipulation tasks: a MujocoBatchEnv for non-ctrl actions, TSI control, rotations,
the Panda and the nut models, reset IK, the success detector and the tasks' reward terms."""

from pbrl_torchrl.envs.tasks.manipulation.env import ManipulationEnv, ManipulationTask
from pbrl_torchrl.envs.tasks.manipulation.tsi import (
    FRANKA_KD,
    FRANKA_KP,
    hinge_site_jacobian,
    pose_error,
    tsi_torque,
)

__all__ = [
    "FRANKA_KD",
    "FRANKA_KP",
    "ManipulationEnv",
    "ManipulationTask",
    "hinge_site_jacobian",
    "pose_error",
    "tsi_torque",
]
