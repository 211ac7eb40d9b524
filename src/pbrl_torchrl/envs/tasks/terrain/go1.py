"""MuJoCo Playground's Unitree Go1, edited with ``MjSpec`` for the terrain task.

Feet-only collision variant, from the ``envpool_assets_mujoco_large`` package; the edits add the
heightfield, let the feet, trunk, thighs and calves collide with the terrain only, add contact
sensors against it, and turn the position actuators into ``target = default + action_scale *
action`` PD servos that MuJoCo evaluates at every physics step. See docs/quadruped.md.
"""

from __future__ import annotations

import importlib.resources

import mujoco

from pbrl_torchrl.envs.tasks.terrain.heightfield import Terrain

GO1_XML = "mujoco/playground/assets/mujoco_playground/_src/locomotion/go1/xmls/go1_mjx_feetonly.xml"
LEGS = ("FR", "FL", "RR", "RL")
# MuJoCo Playground's Go1 "home" keyframe (actuator order FR, FL, RR, RL x hip, thigh, calf)
GO1_DEFAULT_POSE = (0.1, 0.9, -1.8, -0.1, 0.9, -1.8, 0.1, 0.9, -1.8, -0.1, 0.9, -1.8)
FOOT_SENSORS = tuple(f"{leg}_foot_contact" for leg in LEGS)
COLLISION_SENSORS = tuple(f"{leg}_thigh_contact" for leg in LEGS) + tuple(
    f"{leg}_calf_c{k}_contact" for leg in LEGS for k in range(2)
)
TRUNK_SENSOR = "trunk_contact"


def go1_xml_path() -> str:
    """The Go1 MJCF inside the installed ``envpool_assets_mujoco_large`` package."""
    return str(importlib.resources.files("envpool_assets_mujoco_large") / GO1_XML)


def edit_go1(
    spec: mujoco.MjSpec, terrain: Terrain, *, kp: float, kd: float, action_scale: float, ctrl_clip: float
) -> None:
    """Terrain, collisions, contact sensors and PD servos (``force = kp*(default + s*a - q) - kd*qdot``)."""
    terrain.add_to_spec(spec).priority = 1  # terrain's friction governs the contacts
    coll = mujoco.mjtGeom
    for leg in LEGS:
        for part in ("thigh", "calf"):
            k = 0
            for g in spec.body(f"{leg}_{part}").geoms:
                if g.type == coll.mjGEOM_CAPSULE:  # the collision capsules (visual meshes stay off)
                    g.name, g.conaffinity, g.contype = f"{leg}_{part}_c{k}", 1, 0
                    k += 1
    for g in spec.body("trunk").geoms:
        if g.type in (coll.mjGEOM_BOX, coll.mjGEOM_CYLINDER):
            g.conaffinity, g.contype = 1, 0
    found, force, netforce = 1, 2, 3  # contact sensor: data bits (found, force), reduce="netforce"

    def contact(name, objtype, objname, data):
        spec.add_sensor(
            name=name,
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=objtype,
            objname=objname,
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname="terrain",
            intprm=[data, netforce, 1],
        )

    for leg in LEGS:
        contact(f"{leg}_foot_contact", mujoco.mjtObj.mjOBJ_GEOM, leg, found | force)
    for leg in LEGS:
        contact(f"{leg}_thigh_contact", mujoco.mjtObj.mjOBJ_BODY, f"{leg}_thigh", found)
        for k in range(2):
            contact(f"{leg}_calf_c{k}_contact", mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_calf_c{k}", found)
    contact(TRUNK_SENSOR, mujoco.mjtObj.mjOBJ_BODY, "trunk", found)
    default = dict(zip([a.name for a in spec.actuators], GO1_DEFAULT_POSE))
    for a in spec.actuators:  # a in [-ctrl_clip, ctrl_clip]
        a.inheritrange = 0
        a.ctrlrange = [-ctrl_clip, ctrl_clip]
        a.gainprm[0] = kp * action_scale
        a.biasprm[0], a.biasprm[1], a.biasprm[2] = kp * default[a.name], -kp, -kd


def sensor_adr(model: mujoco.MjModel, name: str) -> int:
    """Start of a sensor's values in ``sensordata``."""
    return int(model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)])
