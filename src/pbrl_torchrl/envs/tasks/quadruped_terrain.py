"""Quadruped rough-terrain locomotion with a terrain curriculum (Isaac Gym's AnymalTerrain, on a Go1).

No ANYmal model is available offline, so this runs MuJoCo Playground's Unitree Go1, edited for
the terrain (:mod:`~pbrl_torchrl.envs.tasks.terrain.go1`). Terrain heights scale down to the
Go1's size; everything else follows AnymalTerrain (observation, scales, noise, reward terms and
weights, curriculum). Physics at 200 Hz, the policy at 50 Hz (``frame_skip=4``). The pieces live
in :mod:`pbrl_torchrl.envs.tasks.terrain`: heightfield, velocity commands, curriculum and the
reward terms (reweighted or switched off by ``reward_scales``). See docs/quadruped.md.

Output keys besides the engine's: ``("info", "terrain_level")`` (float32, per env, the current
difficulty row 0..num_levels-1) and ``("info", "terrain_type")``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch

from pbrl_torchrl.envs.engine import State, Task, task_env_factory
from pbrl_torchrl.envs.engine.task import ActionMode
from pbrl_torchrl.envs.registry import register_env
from pbrl_torchrl.envs.tasks.reward_terms import RewardTerms
from pbrl_torchrl.envs.tasks.terrain import Terrain, TerrainConfig, generate_terrain
from pbrl_torchrl.envs.tasks.terrain.commands import (
    due,
    heading_yaw_rate,
    sample_commands,
    uniform,
)
from pbrl_torchrl.envs.tasks.terrain.curriculum import curriculum_update, initial_levels
from pbrl_torchrl.envs.tasks.terrain.frames import base_kinematics, yaw_of
from pbrl_torchrl.envs.tasks.terrain.go1 import (
    COLLISION_SENSORS,
    FOOT_SENSORS,
    GO1_DEFAULT_POSE,
    TRUNK_SENSOR,
    edit_go1,
    go1_xml_path,
    sensor_adr,
)
from pbrl_torchrl.envs.tasks.terrain.rewards import GAIT_TERMS, GaitStep, update_feet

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
    obs_scales: dict = field(
        default_factory=lambda: {"lin_vel": 2.0, "ang_vel": 0.25, "dof_pos": 1.0, "dof_vel": 0.05, "height": 5.0}
    )
    add_noise: bool = True
    noise_level: float = 1.0
    noise_scales: dict = field(
        default_factory=lambda: {
            "lin_vel": 0.1,
            "ang_vel": 0.2,
            "gravity": 0.05,
            "dof_pos": 0.01,
            "dof_vel": 1.5,
            "height": 0.06,
        }
    )
    # reward
    reward_scales: dict = field(default_factory=dict)  # term -> weight, over DEFAULT_REWARD_SCALES (0 = off)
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
    reward_terms = tuple(GAIT_TERMS)
    info_keys = ("terrain_level", "terrain_type")
    state_keys = (
        "terrain_level",
        "terrain_type",
        "origin",
        "commands",
        "heading_target",
        "actions",
        "last_actions",
        "last_dof_vel",
        "feet_air_time",
        "last_contacts",
        "steps",
        "distance",
        "_started",
    )

    def __post_init__(self) -> None:
        if isinstance(self.terrain, dict):
            self.terrain = TerrainConfig(**{k: tuple(v) if k == "types" else v for k, v in self.terrain.items()})
        self.rewards = RewardTerms(GAIT_TERMS, DEFAULT_REWARD_SCALES, self.reward_scales)
        self.reward_scales = self.rewards.weights
        self.max_episode_steps = int(round(self.episode_length_s / (self.timestep * self.frame_skip)))
        self.terrain_map: Terrain = generate_terrain(self.terrain)

    # -- model -------------------------------------------------------------------------------
    def model_source(self) -> str:
        return go1_xml_path()

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        spec.option.timestep = self.timestep
        # "unit": ctrlrange [-1, 1], so the engine's affine map is the identity and ctrl == action
        clip = 1.0 if self.action_mode == "unit" else self.action_clip
        edit_go1(spec, self.terrain_map, kp=self.kp, kd=self.kd, action_scale=self.action_scale, ctrl_clip=clip)

    def setup(self, model: mujoco.MjModel, device: torch.device) -> None:
        super().setup(model, device)
        B, f64 = self.num_envs, dict(dtype=torch.float64, device=device)
        self.device = device
        self.dt = self.timestep * self.frame_skip
        self.default_pose = torch.tensor(GO1_DEFAULT_POSE, **f64)
        self.init_qpos[7:] = self.default_pose
        self.init_qpos[2] = self.spawn_height

        self._foot_adr = torch.tensor([sensor_adr(model, n) for n in FOOT_SENSORS], device=device)
        self._coll_adr = torch.tensor([sensor_adr(model, n) for n in COLLISION_SENSORS], device=device)
        self._trunk_adr = sensor_adr(model, TRUNK_SENSOR)
        self._terrain_gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
        self._trunk_bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        self._trunk_mass = float(model.body_mass[self._trunk_bid])
        gx, gy = torch.meshgrid(
            torch.tensor(self.height_scan_x, **f64), torch.tensor(self.height_scan_y, **f64), indexing="ij"
        )
        self._scan = torch.stack([gx.reshape(-1), gy.reshape(-1)], 1)  # (P, 2) body-yaw frame
        c = self.terrain
        self.num_levels, self.num_types = c.num_levels, len(c.types)
        # per-env task state
        self.terrain_level, self.terrain_type = initial_levels(
            B, self.num_levels, self.num_types, self.max_init_level, self.curriculum, c.seed, device
        )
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
        ox, oy = self.terrain_map.tile_origin(
            self.terrain_level[ids].to(torch.float64), self.terrain_type[ids].to(torch.float64)
        )
        self.origin[ids, 0], self.origin[ids, 1] = ox, oy
        self.origin[ids, 2] = self.terrain_map.height(ox, oy)

    # -- helpers -------------------------------------------------------------------------------
    def _rand(self, n: int, lo: float, hi: float, *shape: int) -> torch.Tensor:
        return uniform(n, lo, hi, *shape, generator=self._gen, device=self.device)

    def _resample_commands(self, ids: torch.Tensor) -> None:
        n = ids.numel()
        if n == 0:
            return
        self.commands[ids] = sample_commands(
            n,
            self.lin_vel_x_range,
            self.lin_vel_y_range,
            self.yaw_rate_range,
            self.min_command_norm,
            generator=self._gen,
            device=self.device,
        )
        if self.heading_command:
            self.heading_target[ids] = self._rand(n, *self.heading_range)

    def kinematics(self, s: State) -> dict[str, torch.Tensor]:
        return base_kinematics(s["qpos"], s["qvel"], self.default_pose)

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
        self._resample_commands(due(self.steps, self.command_resample_s, self.dt).nonzero().squeeze(1))
        if self.heading_command:
            self.commands[:, 2] = heading_yaw_rate(self.heading_target, s["qpos"][:, 3:7])
        if self.push_interval_s > 0:
            ids = due(self.steps, self.push_interval_s, self.dt).nonzero().squeeze(1)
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
            "lin_vel": k["lin_vel"] * sc["lin_vel"],
            "ang_vel": k["ang_vel"] * sc["ang_vel"],
            "gravity": k["gravity"],
            "commands": self.commands[ids] * cmd_scale,
            "dof_pos": k["dof_pos"] * sc["dof_pos"],
            "dof_vel": k["dof_vel"] * sc["dof_vel"],
            "height": heights * sc["height"],
            "actions": self.actions[ids],
        }
        if self.add_noise and self._gen is not None:
            for name, scale in self.noise_scales.items():
                x = parts[name]
                amp = scale * self.noise_level * sc.get(name, 1.0)
                parts[name] = x + amp * (
                    2 * torch.rand(x.shape, generator=self._gen, dtype=x.dtype, device=x.device) - 1
                )
        return torch.cat(list(parts.values()), 1)

    def advance(self, s: State, action: torch.Tensor, dt: float) -> GaitStep:
        """The step's state update (feet air time and contacts, previous joint velocities and
        actions), run once before the reward terms; they read only the returned step."""
        k = self.kinematics(s)
        ff = self.foot_forces(s)
        contact = ff[:, :, 2] > self.contact_threshold
        air_time, first_contact, self.feet_air_time = update_feet(self.feet_air_time, self.last_contacts, contact, dt)
        step = GaitStep(
            lin_vel=k["lin_vel"],
            ang_vel=k["ang_vel"],
            dof_vel=k["dof_vel"],
            last_dof_vel=self.last_dof_vel,
            commands=self.commands,
            action=action,
            last_action=self.last_actions,
            actuator_force=s["actuator_force"],
            foot_forces=ff,
            collisions=(s["sensordata"][:, self._coll_adr] > 0).sum(1),
            air_time=air_time,
            first_contact=first_contact,
            dt=dt,
            tracking_sigma=self.tracking_sigma,
            air_time_target=self.air_time_target,
        )
        self.last_contacts = contact
        self.last_dof_vel = k["dof_vel"].clone()
        self.last_actions = action.clone()
        return step

    def reward(self, s: State, pre, action: torch.Tensor, dt: float):
        total, terms = self.rewards(self.advance(s, action, dt), like=s["qpos"][:, 0], scale=dt)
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
                    self.terrain_level[done],
                    self.distance[done],
                    self.commands[done, :2].norm(dim=1),
                    self.terrain.tile_size,
                    self.episode_length_s,
                    self.num_levels,
                    generator,
                )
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
            physics.model_field("body_mass")[ids, self._trunk_bid] = self._trunk_mass + self._rand(
                n, *self.added_mass_range
            )
            physics.set_const(ids)


make_quadruped_terrain = register_env("quadruped_terrain")(task_env_factory(QuadrupedTerrainTask))


__all__ = ["DEFAULT_REWARD_SCALES", "QuadrupedTerrainTask", "go1_xml_path", "make_quadruped_terrain"]
