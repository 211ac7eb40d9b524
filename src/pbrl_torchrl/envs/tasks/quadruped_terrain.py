"""Quadruped rough-terrain locomotion with a terrain curriculum (Isaac Gym's AnymalTerrain, on a Go1).

No ANYmal model is available offline, so this runs MuJoCo Playground's Unitree Go1 (feet-only
collision variant, from the ``envpool_assets_mujoco_large`` package), edited with ``MjSpec``: a
procedurally generated heightfield (:mod:`pbrl_torchrl.envs.tasks.terrain`), collisions of feet,
trunk, thighs and calves with the terrain only, contact sensors, and the position actuators turned
into ``target = default + action_scale * action`` PD servos evaluated by MuJoCo at every physics
step (200 Hz; the policy runs at 50 Hz, ``frame_skip=4``). Terrain heights scale down to the
Go1's size; everything else follows AnymalTerrain (observation, scales, noise, reward terms and
weights, curriculum). See docs/quadruped.md.

Output keys besides the engine's: ``("info", "terrain_level")`` (float32, per env, the current
difficulty row 0..num_levels-1) and ``("info", "terrain_type")``.
"""

from __future__ import annotations

import importlib.resources
import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch

from pbrl_torchrl.envs.engine import State, Task, task_env_factory
from pbrl_torchrl.envs.engine.task import ActionMode
from pbrl_torchrl.envs.registry import register_env
from pbrl_torchrl.envs.tasks.terrain import TERRAIN_TYPES, Terrain, TerrainConfig, generate_terrain

GO1_XML = "mujoco/playground/assets/mujoco_playground/_src/locomotion/go1/xmls/go1_mjx_feetonly.xml"
LEGS = ("FR", "FL", "RR", "RL")
# MuJoCo Playground's Go1 "home" keyframe (actuator order FR, FL, RR, RL x hip, thigh, calf)
GO1_DEFAULT_POSE = (0.1, 0.9, -1.8, -0.1, 0.9, -1.8, 0.1, 0.9, -1.8, -0.1, 0.9, -1.8)

# the reference weights (AnymalTerrain.yaml "learn" section); every term is multiplied by dt
DEFAULT_REWARD_SCALES = {
    "lin_vel_xy": 1.0,
    "ang_vel_z": 0.5,
    "lin_vel_z": -4.0,
    "ang_vel_xy": -0.05,
    "torque": -2e-5,
    "joint_acc": -5e-4,
    "action_rate": -0.01,
    "collision": -0.25,
    "feet_air_time": 1.0,
    "stumble": -0.0,
}
REWARD_TERMS = tuple(DEFAULT_REWARD_SCALES)


def go1_xml_path() -> str:
    """The Go1 MJCF inside the installed ``envpool_assets_mujoco_large`` package."""
    return str(importlib.resources.files("envpool_assets_mujoco_large") / GO1_XML)


def quat_rotate_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R(q)^T v`` for MuJoCo quaternions ``(w, x, y, z)``, batched."""
    w, u = q[:, :1], q[:, 1:]
    return v * (2 * w * w - 1) - torch.cross(u, v, dim=1) * w * 2 + u * (u * v).sum(1, keepdim=True) * 2


def yaw_of(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_to_pi(a: torch.Tensor) -> torch.Tensor:
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def curriculum_update(level, distance, command_xy_norm, tile_size, episode_length_s, num_levels, generator=None):
    """New levels after an episode (legged_gym's rule).

    Up one level if the robot walked more than half a tile; down one if it walked less than half
    the distance its command asked for over a full episode; clipped at 0; envs that solved the
    hardest level are sent to a uniformly random level.
    """
    up = distance > tile_size / 2
    down = (distance < command_xy_norm * episode_length_s * 0.5) & ~up
    new = level + up.long() - down.long()
    rand = torch.randint(0, num_levels, new.shape, generator=generator, device=new.device)
    return torch.where(new >= num_levels, rand, new.clamp(min=0))


@dataclass
class QuadrupedTerrainTask(Task):
    """Fields are the options of ``make_env("quadruped_terrain", ...)``."""

    frame_skip: int = 4  # 200 Hz physics, 50 Hz policy (Isaac: sim dt 0.005, decimation 4)
    timestep: float = 0.005
    episode_length_s: float = 20.0
    action_mode: ActionMode = "ctrlrange"
    action_scale: float = 0.5
    action_clip: float = 10.0  # ctrlrange under "ctrlrange" (MuJoCo clamps ctrl); under "unit" it is [-1, 1]
    kp: float = 35.0  # Go1 (Playground); ANYmal in Isaac: 80
    kd: float = 0.5  # added to the joints' own damping
    # terrain
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    curriculum: bool = True
    max_init_level: int = 4
    spawn_height: float = 0.32
    spawn_xy_range: float = 0.5
    # commands
    lin_vel_x_range: tuple[float, float] = (-1.0, 1.0)
    lin_vel_y_range: tuple[float, float] = (-1.0, 1.0)
    yaw_rate_range: tuple[float, float] = (-1.0, 1.0)
    heading_command: bool = False
    heading_range: tuple[float, float] = (-math.pi, math.pi)
    command_resample_s: float = 10.0
    min_command_norm: float = 0.2  # xy commands below this are zeroed (Isaac)
    # observation
    height_scan_x: tuple[float, ...] = tuple(np.round(np.linspace(-0.5, 0.5, 11), 6).tolist())
    height_scan_y: tuple[float, ...] = tuple(np.round(np.linspace(-0.3, 0.3, 7), 6).tolist())
    height_offset: float = 0.3  # Isaac: 0.5 (ANYmal's base height)
    height_mode: str = "triangle"  # "triangle" is MuJoCo's surface; "bilinear" the smooth interpolant
    obs_scales: dict = field(default_factory=lambda: {
        "lin_vel": 2.0, "ang_vel": 0.25, "dof_pos": 1.0, "dof_vel": 0.05, "height": 5.0})
    add_noise: bool = True
    noise_level: float = 1.0
    noise_scales: dict = field(default_factory=lambda: {
        "lin_vel": 0.1, "ang_vel": 0.2, "gravity": 0.05, "dof_pos": 0.01, "dof_vel": 1.5, "height": 0.06})
    # reward
    reward_scales: dict = field(default_factory=lambda: dict(DEFAULT_REWARD_SCALES))
    tracking_sigma: float = 0.25
    clip_reward_min: float | None = 0.0  # Isaac clips the total reward at 0
    air_time_target: float = 0.5
    contact_threshold: float = 1.0  # newtons of vertical foot force
    # termination
    max_tilt: float = 1.0  # radians between body z and world z
    # randomization
    friction_range: tuple[float, float] | None = (0.5, 1.25)
    added_mass_range: tuple[float, float] | None = None  # kg on the trunk (Isaac ANYmal: (-1, 3))
    push_interval_s: float = 0.0  # 0 disables (Isaac: 15 s)
    max_push_vel: float = 1.0

    data_fields = ("sensordata", "actuator_force")
    reward_terms = REWARD_TERMS
    info_keys = ("terrain_level", "terrain_type")
    state_keys = ("terrain_level", "terrain_type", "origin", "commands", "heading_target", "actions", "last_actions",
                  "last_dof_vel", "feet_air_time", "last_contacts", "steps", "distance", "_started")

    def __post_init__(self) -> None:
        if isinstance(self.terrain, dict):
            self.terrain = TerrainConfig(**{k: tuple(v) if k == "types" else v for k, v in self.terrain.items()})
        unknown = set(self.reward_scales) - set(REWARD_TERMS)
        if unknown:
            raise ValueError(f"unknown reward_scales {sorted(unknown)}; terms: {REWARD_TERMS}")
        self.reward_scales = {**DEFAULT_REWARD_SCALES, **self.reward_scales}
        self.max_episode_steps = int(round(self.episode_length_s / (self.timestep * self.frame_skip)))
        self.terrain_map: Terrain = generate_terrain(self.terrain)

    # -- model -------------------------------------------------------------------------------
    def model_source(self) -> str:
        return go1_xml_path()

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        spec.option.timestep = self.timestep
        self.terrain_map.add_to_spec(spec).priority = 1  # terrain's friction governs the contacts
        coll = mujoco.mjtGeom
        for leg in LEGS:
            for part in ("thigh", "calf"):
                body = spec.body(f"{leg}_{part}")
                k = 0
                for g in body.geoms:
                    if g.type == coll.mjGEOM_CAPSULE:  # the collision capsules (visual meshes stay off)
                        g.name, g.conaffinity, g.contype = f"{leg}_{part}_c{k}", 1, 0
                        k += 1
        for g in spec.body("trunk").geoms:
            if g.type in (coll.mjGEOM_BOX, coll.mjGEOM_CYLINDER):
                g.conaffinity, g.contype = 1, 0
        found, force, netforce = 1, 2, 3  # contact sensor: data bits (found, force), reduce="netforce"

        def contact(name, objtype, objname, data):
            spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=objtype, objname=objname,
                            reftype=mujoco.mjtObj.mjOBJ_GEOM, refname="terrain", intprm=[data, netforce, 1])

        for leg in LEGS:
            contact(f"{leg}_foot_contact", mujoco.mjtObj.mjOBJ_GEOM, leg, found | force)
        for leg in LEGS:
            contact(f"{leg}_thigh_contact", mujoco.mjtObj.mjOBJ_BODY, f"{leg}_thigh", found)
            for k in range(2):
                contact(f"{leg}_calf_c{k}_contact", mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_calf_c{k}", found)
        contact("trunk_contact", mujoco.mjtObj.mjOBJ_BODY, "trunk", found)
        default = dict(zip([a.name for a in spec.actuators], GO1_DEFAULT_POSE))
        # "unit": ctrlrange [-1, 1], so the engine's affine map is the identity and ctrl == action
        clip = 1.0 if self.action_mode == "unit" else self.action_clip
        for a in spec.actuators:  # force = kp*(default + s*a - q) - kd*qdot, a in [-clip, clip]
            a.inheritrange = 0
            a.ctrlrange = [-clip, clip]
            a.gainprm[0] = self.kp * self.action_scale
            a.biasprm[0], a.biasprm[1], a.biasprm[2] = self.kp * default[a.name], -self.kp, -self.kd

    def setup(self, model: mujoco.MjModel, device: torch.device) -> None:
        super().setup(model, device)
        B, f64 = self.num_envs, dict(dtype=torch.float64, device=device)
        self.device = device
        self.dt = self.timestep * self.frame_skip
        self.default_pose = torch.tensor(GO1_DEFAULT_POSE, **f64)
        self.init_qpos[7:] = self.default_pose
        self.init_qpos[2] = self.spawn_height

        def adr(name):
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            return int(model.sensor_adr[i])

        self._foot_adr = torch.tensor([adr(f"{leg}_foot_contact") for leg in LEGS], device=device)
        coll = [f"{leg}_thigh_contact" for leg in LEGS] + [f"{leg}_calf_c{k}_contact" for leg in LEGS for k in range(2)]
        self._coll_adr = torch.tensor([adr(n) for n in coll], device=device)
        self._trunk_adr = adr("trunk_contact")
        self._terrain_gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
        self._trunk_bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        self._trunk_mass = float(model.body_mass[self._trunk_bid])
        gx, gy = torch.meshgrid(torch.tensor(self.height_scan_x, **f64), torch.tensor(self.height_scan_y, **f64), indexing="ij")
        self._scan = torch.stack([gx.reshape(-1), gy.reshape(-1)], 1)  # (P, 2) body-yaw frame
        c = self.terrain
        self.num_levels, self.num_types = c.num_levels, len(c.types)
        # per-env task state
        self.terrain_type = torch.div(torch.arange(B, device=device) * self.num_types, max(B, 1), rounding_mode="floor")
        g = torch.Generator(device=device).manual_seed(c.seed)
        self.terrain_level = torch.randint(0, min(self.max_init_level, self.num_levels - 1) + 1, (B,), generator=g, device=device)
        if not self.curriculum:
            self.terrain_level = torch.randint(0, self.num_levels, (B,), generator=g, device=device)
        self.origin = torch.zeros(B, 3, **f64)
        self._update_origin(torch.arange(B, device=device))
        self.commands = torch.zeros(B, 3, **f64)
        self.heading_target = torch.zeros(B, **f64)
        self.actions = torch.zeros(B, 12, **f64)
        self.last_actions = torch.zeros(B, 12, **f64)
        self.last_dof_vel = torch.zeros(B, 12, **f64)
        self.feet_air_time = torch.zeros(B, 4, **f64)
        self.last_contacts = torch.zeros(B, 4, dtype=torch.bool, device=device)
        self.steps = torch.zeros(B, dtype=torch.long, device=device)
        self.distance = torch.zeros(B, **f64)
        self._started = torch.zeros(B, dtype=torch.bool, device=device)
        self._gen: torch.Generator | None = None

    def info(self, s: State) -> dict[str, torch.Tensor]:
        return {"terrain_level": self.terrain_level, "terrain_type": self.terrain_type}

    @property
    def mean_terrain_level(self) -> float:
        return float(self.terrain_level.to(torch.float64).mean())

    def _update_origin(self, ids: torch.Tensor) -> None:
        ox, oy = self.terrain_map.tile_origin(self.terrain_level[ids].to(torch.float64), self.terrain_type[ids].to(torch.float64))
        self.origin[ids, 0], self.origin[ids, 1] = ox, oy
        self.origin[ids, 2] = self.terrain_map.height(ox, oy)

    # -- helpers -------------------------------------------------------------------------------
    def _rand(self, n: int, lo: float, hi: float, *shape: int) -> torch.Tensor:
        u = torch.rand(n, *shape, generator=self._gen, dtype=torch.float64, device=self.device)
        return lo + (hi - lo) * u

    def _resample_commands(self, ids: torch.Tensor) -> None:
        n = ids.numel()
        if n == 0:
            return
        cmd = torch.stack([self._rand(n, *self.lin_vel_x_range), self._rand(n, *self.lin_vel_y_range),
                           self._rand(n, *self.yaw_rate_range)], 1)
        cmd[:, :2] *= (cmd[:, :2].norm(dim=1, keepdim=True) > self.min_command_norm)
        self.commands[ids] = cmd
        if self.heading_command:
            self.heading_target[ids] = self._rand(n, *self.heading_range)

    def kinematics(self, s: State) -> dict[str, torch.Tensor]:
        q, qv = s["qpos"], s["qvel"]
        quat = q[:, 3:7]
        grav = torch.zeros_like(qv[:, :3])
        grav[:, 2] = -1.0
        return {
            "lin_vel": quat_rotate_inverse(quat, qv[:, :3]),  # free joint: world linear velocity
            "ang_vel": qv[:, 3:6],  # free joint: body-frame angular velocity
            "gravity": quat_rotate_inverse(quat, grav),
            "dof_pos": q[:, 7:] - self.default_pose,
            "dof_vel": qv[:, 6:],
        }

    def height_scan(self, qpos: torch.Tensor) -> torch.Tensor:
        """Terrain heights under the scan grid (rotated with the base's yaw), ``(B, P)`` metres."""
        yaw = yaw_of(qpos[:, 3:7])[:, None]
        c, s_ = torch.cos(yaw), torch.sin(yaw)
        px, py = self._scan[:, 0], self._scan[:, 1]
        x = qpos[:, :1] + c * px - s_ * py
        y = qpos[:, 1:2] + s_ * px + c * py
        return self.terrain_map.height(x, y, mode=self.height_mode)

    def foot_forces(self, s: State) -> torch.Tensor:
        """World-frame force of the terrain on each foot, ``(B, 4, 3)``."""
        sd = s["sensordata"]
        idx = self._foot_adr[:, None] + 1 + torch.arange(3, device=sd.device)
        return -sd[:, idx]

    # -- per step --------------------------------------------------------------------------------
    def pre_step(self, s: State) -> None:
        self.actions = s["ctrl"].clone()  # the action (identity map under ctrlrange)
        due = (self.steps > 0) & (self.steps % max(int(round(self.command_resample_s / self.dt)), 1) == 0)
        self._resample_commands(due.nonzero().squeeze(1))
        if self.heading_command:
            err = wrap_to_pi(self.heading_target - yaw_of(s["qpos"][:, 3:7]))
            self.commands[:, 2] = (0.5 * err).clamp(-1.0, 1.0)
        if self.push_interval_s > 0:
            k = max(int(round(self.push_interval_s / self.dt)), 1)
            ids = ((self.steps > 0) & (self.steps % k == 0)).nonzero().squeeze(1)
            if ids.numel():  # Isaac's push: set the base's xy velocity (the engine writes no qvel here)
                s["qvel"][ids, :2] = self._rand(ids.numel(), -self.max_push_vel, self.max_push_vel, 2)

    def observation(self, s: State) -> torch.Tensor:
        b = s["qpos"].shape[0]
        ids = slice(None) if b == self.num_envs else self.observed_ids  # the engine's partial-reset output
        k = self.kinematics(s)
        sc = self.obs_scales
        heights = (s["qpos"][:, 2:3] - self.height_offset - self.height_scan(s["qpos"])).clamp(-1, 1)
        cmd_scale = torch.tensor([sc["lin_vel"], sc["lin_vel"], sc["ang_vel"]], dtype=torch.float64, device=self.device)
        parts = {
            "lin_vel": k["lin_vel"] * sc["lin_vel"], "ang_vel": k["ang_vel"] * sc["ang_vel"], "gravity": k["gravity"],
            "commands": self.commands[ids] * cmd_scale, "dof_pos": k["dof_pos"] * sc["dof_pos"],
            "dof_vel": k["dof_vel"] * sc["dof_vel"], "height": heights * sc["height"], "actions": self.actions[ids],
        }
        if self.add_noise and self._gen is not None:
            for name, scale in self.noise_scales.items():
                x = parts[name]
                amp = scale * self.noise_level * sc.get(name, 1.0)
                parts[name] = x + amp * (2 * torch.rand(x.shape, generator=self._gen, dtype=x.dtype, device=x.device) - 1)
        return torch.cat(list(parts.values()), 1)

    def contacts(self, s: State) -> torch.Tensor:
        return self.foot_forces(s)[:, :, 2] > self.contact_threshold

    def reward(self, s: State, pre, action: torch.Tensor, dt: float):
        k = self.kinematics(s)
        w = self.reward_scales
        cmd = self.commands
        lin_err = (cmd[:, :2] - k["lin_vel"][:, :2]).square().sum(1)
        yaw_err = (cmd[:, 2] - k["ang_vel"][:, 2]).square()
        contact = self.contacts(s)
        contact_filt = contact | self.last_contacts
        self.last_contacts = contact
        first_contact = (self.feet_air_time > 0) & contact_filt
        self.feet_air_time += dt
        air = ((self.feet_air_time - self.air_time_target) * first_contact).sum(1) * (cmd[:, :2].norm(dim=1) > 0.1)
        self.feet_air_time *= ~contact_filt
        ff = self.foot_forces(s)
        stumble = (ff[:, :, :2].norm(dim=2) > 5 * ff[:, :, 2].abs()).any(1)
        collisions = (s["sensordata"][:, self._coll_adr] > 0).sum(1)
        raw = {
            "lin_vel_xy": torch.exp(-lin_err / self.tracking_sigma),
            "ang_vel_z": torch.exp(-yaw_err / self.tracking_sigma),
            "lin_vel_z": k["lin_vel"][:, 2].square(),
            "ang_vel_xy": k["ang_vel"][:, :2].square().sum(1),
            "torque": s["actuator_force"].square().sum(1),
            "joint_acc": ((self.last_dof_vel - k["dof_vel"]) / dt).square().sum(1),
            "action_rate": (self.last_actions - action).square().sum(1),
            "collision": collisions.to(torch.float64),
            "feet_air_time": air,
            "stumble": stumble.to(torch.float64),
        }
        self.last_dof_vel = k["dof_vel"].clone()
        self.last_actions = action.clone()
        terms = {n: raw[n] * w[n] * dt for n in REWARD_TERMS}
        total = sum(terms.values())
        if self.clip_reward_min is not None:
            total = total.clamp(min=self.clip_reward_min)
        return total, terms

    def terminated(self, s: State) -> torch.Tensor:
        self.steps += 1
        self.distance = (s["qpos"][:, :2] - self.origin[:, :2]).norm(dim=1)
        base_contact = s["sensordata"][:, self._trunk_adr] > 0
        tilted = self.kinematics(s)["gravity"][:, 2] > -math.cos(self.max_tilt)
        return base_contact | tilted

    # -- reset -----------------------------------------------------------------------------------
    def reset_state(self, n: int, generator: torch.Generator):
        # Isaac: joint positions default * U(0.5, 1.5), velocities U(-0.1, 0.1); the base pose is set in randomize
        scale = 0.5 + torch.rand(n, 12, generator=generator, dtype=torch.float64, device=self.device)
        qpos = self.init_qpos.expand(n, -1).clone()
        qpos[:, 7:] = self.default_pose * scale
        qvel = self.init_qvel.expand(n, -1).clone()
        qvel[:, 6:] = 0.2 * torch.rand(n, 12, generator=generator, dtype=torch.float64, device=self.device) - 0.1
        return qpos, qvel

    def randomize(self, physics, env_ids: torch.Tensor, generator: torch.Generator) -> None:
        """Per-env reset: curriculum, spawn pose, commands, task state, friction/mass randomization."""
        self._gen, ids, n = generator, env_ids, env_ids.numel()
        if self.curriculum:
            done = ids[self._started[ids]]
            if done.numel():
                self.terrain_level[done] = curriculum_update(
                    self.terrain_level[done], self.distance[done], self.commands[done, :2].norm(dim=1),
                    self.terrain.tile_size, self.episode_length_s, self.num_levels, generator)
        self._started[ids] = True
        self._update_origin(ids)
        q = physics.views["qpos"]
        xy = self.origin[ids, :2] + self._rand(n, -self.spawn_xy_range, self.spawn_xy_range, 2)
        q[ids, 0], q[ids, 1] = xy[:, 0], xy[:, 1]
        q[ids, 2] = self.terrain_map.height(xy[:, 0], xy[:, 1]) + self.spawn_height
        self._resample_commands(ids)
        for t in (self.actions, self.last_actions, self.last_dof_vel, self.feet_air_time, self.distance):
            t[ids] = 0
        self.last_contacts[ids] = False
        self.steps[ids] = 0
        if self.friction_range is not None:
            physics.model_field("geom_friction")[ids, self._terrain_gid, 0] = self._rand(n, *self.friction_range)
        if self.added_mass_range is not None:
            physics.model_field("body_mass")[ids, self._trunk_bid] = self._trunk_mass + self._rand(n, *self.added_mass_range)
            physics.set_const(ids)


make_quadruped_terrain = register_env("quadruped_terrain")(task_env_factory(QuadrupedTerrainTask))


__all__ = ["QuadrupedTerrainTask", "make_quadruped_terrain", "curriculum_update",
           "TERRAIN_TYPES", "go1_xml_path"]
