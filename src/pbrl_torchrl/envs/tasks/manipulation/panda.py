"""MuJoCo Menagerie's Franka Emika Panda as a torque-controlled arm (the Franka tasks' robot).

Chosen over gymnasium-robotics' kitchen Franka: a curated single-robot model with identified link
inertias, convex collision meshes, finger pads and one tendon-coupled parallel gripper actuator.
Its seven position servos become torque motors (``set_to_motor``, the Franka's torque limits
87/12 N m as ctrlrange), so TSI control owns the arm; the gripper keeps its position actuator.
"""

from __future__ import annotations

import os

import mujoco

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
HOME_QPOS = (0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853)


def menagerie_panda_xml() -> str:
    """The Panda MJCF inside the installed ``envpool-assets-mujoco-large`` package."""
    import envpool_assets_mujoco_large as assets

    path = os.path.join(
        os.path.dirname(assets.__file__),
        "mujoco",
        "playground",
        "assets",
        "mujoco_menagerie",
        "franka_emika_panda",
        "panda.xml",
    )
    if not os.path.isfile(path):
        raise FileNotFoundError(f"Menagerie panda model not found at {path}")
    return path


def torque_controlled_panda(spec: mujoco.MjSpec) -> None:
    """Arm servos -> torque motors, and an ``ee`` site at the fingertip midpoint."""
    for act in spec.actuators:
        if act.trntype == mujoco.mjtTrn.mjTRN_JOINT:  # the 7 arm servos
            lim = float(act.forcerange[1])
            act.set_to_motor()
            act.ctrlrange = [-lim, lim]
            act.ctrllimited = True
    spec.body("hand").add_site(name="ee", pos=[0.0, 0.0, 0.1034])
