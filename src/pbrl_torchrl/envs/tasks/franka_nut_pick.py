"""Franka nut pick (after Isaac Gym Factory's FrankaNutBoltPick, as modified by the PBRL paper).

Robot: MuJoCo Menagerie's ``franka_emika_panda``, purely torque controlled
(:mod:`~pbrl_torchrl.envs.tasks.manipulation.panda`).

Nut: an M16-like hex nut built with MjSpec (:mod:`~pbrl_torchrl.envs.tasks.manipulation.nut`).

Frames: the robot base is the origin, the table top is ``z = 0``. The paper's EE initial position
``N([0, -0.2, 0.2], [0.2, 0.2, 0.1])`` is Factory's table frame, whose origin is 0.5 m in front of
the robot base (``franka_depth``), so it is shifted by +0.5 m in x; the nut position
``[0.42, 0.27, 0.02] +/- [0.18, 0.13, 0.01]`` is in the robot base frame (the real workspace).

Action (7, in [-1, 1]): EE position increment (x ``pos_action_scale`` m), EE rotation-vector
increment (x ``rot_action_scale`` rad), gripper command (-1 closed .. +1 open). The increment is
applied to the *measured* EE pose; PLAI (``pbrl_torchrl.envs.transforms.PLAI``, on by default in
``make_env``) turns this into integration from the previous target. Control: task-space impedance
``tau = J^T (Kp e - Kd J qdot) + qfrc_bias`` every ``ctrl_decimation`` physics steps.

Reward: named terms with weights (``reward_scales``, see
:mod:`~pbrl_torchrl.envs.tasks.reward_terms`); success: a lift held by both fingers
(:mod:`~pbrl_torchrl.envs.tasks.manipulation.success`); reset poses: sampled, reached by IK
(:mod:`~pbrl_torchrl.envs.tasks.manipulation.ik`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import torch

from pbrl_torchrl.envs.engine import State, task_env_factory
from pbrl_torchrl.envs.registry import register_env
from pbrl_torchrl.envs.tasks.manipulation.env import ManipulationTask
from pbrl_torchrl.envs.tasks.manipulation.ik import closer_gripper_twin, solve_ik
from pbrl_torchrl.envs.tasks.manipulation.nut import (
    NUT_HALF_HEIGHT,
    add_hex_nut,
    sample_nut_poses,
)
from pbrl_torchrl.envs.tasks.manipulation.panda import (
    ARM_JOINTS,
    HOME_QPOS,
    menagerie_panda_xml,
    torque_controlled_panda,
)
from pbrl_torchrl.envs.tasks.manipulation.pick_rewards import PICK_TERMS, PickStep
from pbrl_torchrl.envs.tasks.manipulation.rotations import (
    axis_angle_to_quat,
    positive_w,
    quat_from_euler_xyz,
    quat_mul,
)
from pbrl_torchrl.envs.tasks.manipulation.success import update_lift_success
from pbrl_torchrl.envs.tasks.manipulation.tsi import (
    FRANKA_KD,
    FRANKA_KP,
    hinge_site_jacobian,
    pose_error,
    tsi_torque,
)
from pbrl_torchrl.envs.tasks.reward_terms import RewardTerms

PAPER_EE_POS_MEAN = (0.5, -0.2, 0.2)  # the paper's N([0, -0.2, 0.2], ...) in Factory's table frame, in the base frame


# the reward terms' weights (the PBRL paper's Franka task); reach is a distance, so its weight is negative
DEFAULT_REWARD_SCALES = {"reach": -1.0, "grasp": 0.1, "lift": 10.0, "action": -1e-3, "success": 10.0}


@dataclass
class FrankaNutPickTask(ManipulationTask):
    frame_skip: int = 8
    ctrl_decimation: int = 2
    timestep: float = 0.002
    max_episode_steps: int = 120
    action_mode: str = "unit"
    pos_action_scale: float = 0.05
    rot_action_scale: float = 0.1
    # "continuous": the gripper action sets the finger target (-1 closed .. +1 open); "binary": a
    # negative action closes fully, a non-negative one opens fully (easier to explore)
    gripper_mode: str = "continuous"
    # Factory's pick task scripts the grasp: over the last ``scripted_grasp_steps`` steps of an
    # episode the policy's actions are ignored; the arm holds its target and closes the gripper
    # for ``scripted_close_steps`` steps, then lifts at ``scripted_lift_speed`` m per step. 0 =
    # off (the policy also closes and lifts).
    scripted_grasp_steps: int = 0
    # append the (estimated) nut position relative to the end effector to the observation
    # (3 more values; the paper's observation has only the absolute poses)
    observe_nut_offset: bool = False
    scripted_close_steps: int = 25  # the Panda's fingers take ~20 steps (0.3 s) to close on the nut
    scripted_lift_speed: float = 0.006
    kp: tuple[float, ...] = FRANKA_KP
    kd: tuple[float, ...] = FRANKA_KD
    # randomization (paper's Table: "Simulated environment and real control configuration")
    ee_pos_mean: tuple[float, float, float] = PAPER_EE_POS_MEAN
    ee_pos_std: tuple[float, float, float] = (0.2, 0.2, 0.1)
    ee_pos_low: tuple[float, float, float] = (0.25, -0.5, 0.1)
    ee_pos_high: tuple[float, float, float] = (0.75, 0.5, 0.35)
    # True: ee_pos_mean is an offset from the sampled nut position (start above the nut; a
    # curriculum knob for small budgets), clamped to the same ee_pos_low/high box
    ee_pos_relative_to_nut: bool = False
    ee_rot_mean: tuple[float, float, float] = (math.pi, 0.0, math.pi)
    ee_rot_std: tuple[float, float, float] = (0.3, 0.3, 1.0)
    nut_pos_mean: tuple[float, float, float] = (0.42, 0.27, 0.02)
    nut_pos_range: tuple[float, float, float] = (0.18, 0.13, 0.01)
    ik_iterations: int = 80
    # reward and success
    reward_scales: dict = field(default_factory=dict)  # term -> weight, over DEFAULT_REWARD_SCALES (0 = off)
    lift_start: float = 0.005
    success_height: float = 0.05
    # deployment variant (see pbrl_torchrl.deploy): all off for training
    nut_obs_noise: float = 0.0
    action_latency: int = 0
    gain_noise: float = 0.0
    friction_range: tuple[float, float] = (1.0, 1.0)

    action_dim = 7
    # no site_xmat: MuJoCo Warp 4.2's Data lacks it; the EE orientation comes from its body's xquat (ee_quat)
    data_fields = ("xanchor", "xaxis", "site_xpos", "qfrc_bias", "sensordata", "xpos", "xquat")
    reward_terms = tuple(PICK_TERMS)
    info_keys = ("success", "both_contact", "nut_height")
    state_keys = (
        "target_pos",
        "target_quat",
        "prev_action",
        "lifting",
        "lost",
        "success",
        "new_success",
        "nut_noise",
        "kp_env",
        "kd_env",
        "episode_step",
    )
    num_envs: int = field(default=1, repr=False)

    def __post_init__(self) -> None:
        if self.gripper_mode not in ("continuous", "binary"):
            raise ValueError(f"gripper_mode must be 'continuous' or 'binary', got {self.gripper_mode!r}")
        if not 0 <= self.scripted_grasp_steps < self.max_episode_steps:
            raise ValueError(
                f"scripted_grasp_steps must be in [0, max_episode_steps={self.max_episode_steps}), got {self.scripted_grasp_steps}"
            )
        if self.scripted_grasp_steps and not 0 <= self.scripted_close_steps <= self.scripted_grasp_steps:
            raise ValueError(
                f"scripted_close_steps must be in [0, scripted_grasp_steps={self.scripted_grasp_steps}], got {self.scripted_close_steps}"
            )
        if self.ee_pos_relative_to_nut and tuple(self.ee_pos_mean) == PAPER_EE_POS_MEAN:
            raise ValueError(
                "ee_pos_relative_to_nut=True reads ee_pos_mean as an offset from the nut, but ee_pos_mean is the "
                f"paper's absolute mean {PAPER_EE_POS_MEAN}; give an offset, e.g. ee_pos_mean=(0.0, 0.0, 0.08)"
            )
        self.rewards = RewardTerms(PICK_TERMS, DEFAULT_REWARD_SCALES, self.reward_scales)
        self.reward_scales = self.rewards.weights

    def model_source(self) -> str:
        return menagerie_panda_xml()

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        spec.option.timestep = self.timestep
        torque_controlled_panda(spec)
        spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
        add_hex_nut(spec.worldbody)
        for side in ("left", "right"):
            spec.add_sensor(
                name=f"{side}_finger_nut",
                type=mujoco.mjtSensor.mjSENS_CONTACT,
                objtype=mujoco.mjtObj.mjOBJ_BODY,
                objname=f"{side}_finger",
                reftype=mujoco.mjtObj.mjOBJ_BODY,
                refname="nut",
                intprm=[1, 0, 1],  # dataspec "found", no reduction, one slot
            )

    def setup(self, model: mujoco.MjModel, device: torch.device) -> None:
        super().setup(model, device)
        f64 = dict(dtype=torch.float64, device=device)
        jids = [model.joint(n).id for n in ARM_JOINTS]
        self._arm_jnt = torch.as_tensor(jids, device=device)
        self._arm_q = torch.as_tensor([model.jnt_qposadr[j] for j in jids], device=device)
        self._arm_v = torch.as_tensor([model.jnt_dofadr[j] for j in jids], device=device)
        self._jnt_low = torch.as_tensor(model.jnt_range[jids, 0], **f64)
        self._jnt_high = torch.as_tensor(model.jnt_range[jids, 1], **f64)
        self._finger_q = torch.as_tensor(
            [model.jnt_qposadr[model.joint(n).id] for n in ("finger_joint1", "finger_joint2")], device=device
        )
        nut_j = model.joint("nut_free").id
        self._nut_q = int(model.jnt_qposadr[nut_j])
        self._nut_body = model.body("nut").id
        self._ee_site = model.site("ee").id
        self._ee_body = int(model.site_bodyid[self._ee_site])
        self._ee_local_quat = torch.as_tensor(model.site_quat[self._ee_site].copy(), **f64)
        self._nut_geoms = torch.as_tensor([i for i in range(model.ngeom) if model.geom(i).name.startswith("nut_")])
        self._base_friction = torch.as_tensor(model.geom_friction[self._nut_geoms.numpy()].copy(), **f64)
        q0 = self.init_qpos.clone()
        q0[self._arm_q] = torch.as_tensor(HOME_QPOS, **f64)
        q0[self._finger_q] = 0.04
        q0[self._nut_q : self._nut_q + 3] = torch.as_tensor([0.42, 0.27, NUT_HALF_HEIGHT], **f64)
        self.init_qpos = q0
        self._home = torch.as_tensor(HOME_QPOS, **f64)
        data = mujoco.MjData(model)
        data.qpos[:] = q0.cpu().numpy()
        mujoco.mj_kinematics(model, data)
        self._home_quat = self.ee_quat({"xquat": torch.as_tensor(data.xquat[None].copy(), **f64)})[0]
        self._kp0 = torch.as_tensor(self.kp, **f64)
        self._kd0 = torch.as_tensor(self.kd, **f64)
        b = self.num_envs
        self.kp_env = self._kp0.expand(b, 6).clone()
        self.kd_env = self._kd0.expand(b, 6).clone()
        self.target_pos = torch.zeros(b, 3, **f64)
        self.target_quat = torch.zeros(b, 4, **f64)
        self.target_quat[:, 0] = 1
        self.prev_action = torch.zeros(b, self.action_dim, **f64)
        self.lifting = torch.zeros(b, dtype=torch.bool, device=device)
        self.lost = torch.zeros(b, dtype=torch.bool, device=device)
        self.success = torch.zeros(b, dtype=torch.bool, device=device)
        self.new_success = torch.zeros(b, dtype=torch.bool, device=device)
        self.nut_noise = torch.zeros(b, 3, **f64)
        self.episode_step = torch.zeros(b, dtype=torch.long, device=device)
        self._keypoints = torch.linspace(-0.025, 0.025, 4, **f64)

    # -- state accessors ----------------------------------------------------------------------
    def ee_pos(self, s: State) -> torch.Tensor:
        return s["site_xpos"][:, self._ee_site]

    def ee_quat(self, s: State) -> torch.Tensor:
        """The EE site's orientation, composed from its body's as MuJoCo does (``mj_local2Global``):
        ``xquat`` is in every MuJoCo and MuJoCo Warp Data, ``site_xmat`` not in MuJoCo Warp 4.2's.
        Sign fixed to ``w >= 0``, as ``mat_to_quat(site_xmat)`` gave (the observation keeps its meaning)."""
        return positive_w(quat_mul(s["xquat"][:, self._ee_body], self._ee_local_quat.expand(s["xquat"].shape[0], 4)))

    def nut_pos(self, s: State) -> torch.Tensor:
        return s["xpos"][:, self._nut_body]

    def nut_quat(self, s: State) -> torch.Tensor:
        return s["xquat"][:, self._nut_body]

    def finger_contacts(self, s: State) -> tuple[torch.Tensor, torch.Tensor]:
        sd = s["sensordata"]
        return sd[:, 0] > 0, sd[:, 1] > 0

    def jacobian(self, s: State) -> torch.Tensor:
        return hinge_site_jacobian(s["xanchor"][:, self._arm_jnt], s["xaxis"][:, self._arm_jnt], self.ee_pos(s))

    # -- control ------------------------------------------------------------------------------
    def apply_action(self, s: State, action: torch.Tensor) -> None:
        if self.action_latency:
            action, self.prev_action = self.prev_action, action.clone()
        else:
            self.prev_action = action.clone()
        held_pos, held_quat = self.target_pos, self.target_quat
        self.target_pos = self.ee_pos(s) + self.pos_action_scale * action[:, :3]
        dq = axis_angle_to_quat(self.rot_action_scale * action[:, 3:6])
        self.target_quat = quat_mul(dq, self.ee_quat(s))
        grip = action[:, 6].clamp(-1, 1)
        if self.gripper_mode == "binary":
            grip = torch.where(grip < 0, -1.0, 1.0).to(grip.dtype)
        if self.scripted_grasp_steps:
            phase = self.episode_step - (self.max_episode_steps - self.scripted_grasp_steps)
            scripted = phase >= 0
            lift = (phase >= self.scripted_close_steps).to(held_pos.dtype) * self.scripted_lift_speed
            held_pos = held_pos.clone()
            held_pos[:, 2] += lift
            self.target_pos = torch.where(scripted[:, None], held_pos, self.target_pos)
            self.target_quat = torch.where(scripted[:, None], held_quat, self.target_quat)
            grip = torch.where(scripted, -1.0, grip).to(grip.dtype)
        self.episode_step = self.episode_step + 1
        s["ctrl"][:, 7] = 127.5 * (grip + 1)

    def control(self, s: State) -> None:
        jac = self.jacobian(s)
        err = pose_error(self.target_pos, self.target_quat, self.ee_pos(s), self.ee_quat(s))
        qvel = s["qvel"][:, self._arm_v]
        bias = s["qfrc_bias"][:, self._arm_v]
        s["ctrl"][:, :7] = tsi_torque(jac, err, qvel, self.kp_env, self.kd_env, bias)

    def update_detector(self, nut_z: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> None:
        """Success = lifted ``success_height`` above rest, both fingers touching, contact never lost."""
        self.lifting, self.lost, self.success, self.new_success = update_lift_success(
            self.lifting,
            self.lost,
            self.success,
            nut_z - NUT_HALF_HEIGHT,
            left & right,
            self.lift_start,
            self.success_height,
        )

    def post_step(self, s: State, generator: torch.Generator) -> None:
        left, right = self.finger_contacts(s)
        self.update_detector(self.nut_pos(s)[:, 2], left, right)
        if self.nut_obs_noise > 0:
            self.nut_noise = self.nut_obs_noise * torch.randn(
                self.num_envs, 3, generator=generator, dtype=torch.float64, device=self.nut_noise.device
            )

    def info(self, s: State) -> dict[str, torch.Tensor]:
        left, right = self.finger_contacts(s)
        return {
            "success": self.success,
            "both_contact": left & right,
            "nut_height": self.nut_pos(s)[:, 2] - NUT_HALF_HEIGHT,
        }

    # -- observation / reward -----------------------------------------------------------------
    def observation(self, s: State) -> torch.Tensor:
        q = s["qpos"]
        width = q[:, self._finger_q].sum(1, keepdim=True)
        ee, nut = self.ee_pos(s), self.nut_pos(s) + self.nut_noise
        parts = [q[:, self._arm_q], width, ee, self.ee_quat(s), nut, self.nut_quat(s)]
        if self.observe_nut_offset:
            parts.append(nut - ee)
        return torch.cat(parts, 1)

    def reward_from(
        self,
        ee_pos: torch.Tensor,
        ee_quat: torch.Tensor,
        nut_pos: torch.Tensor,
        nut_quat: torch.Tensor,
        left: torch.Tensor,
        right: torch.Tensor,
        new_success: torch.Tensor,
        action: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Reward and terms of explicit quantities (what :meth:`reward` reads from the state)."""
        step = PickStep(
            ee_pos=ee_pos,
            ee_quat=ee_quat,
            nut_pos=nut_pos,
            nut_quat=nut_quat,
            keypoints=self._keypoints,
            both=(left & right).to(torch.float64),
            lift_height=(nut_pos[:, 2] - NUT_HALF_HEIGHT).clamp(0.0, self.success_height),
            new_success=new_success,
            action=action,
        )
        return self.rewards(step, like=ee_pos[:, 0])

    def reward(self, s: State, pre, action: torch.Tensor, dt: float):
        left, right = self.finger_contacts(s)
        return self.reward_from(
            self.ee_pos(s), self.ee_quat(s), self.nut_pos(s), self.nut_quat(s), left, right, self.new_success, action
        )

    # -- reset --------------------------------------------------------------------------------
    def reset_state(self, n: int, generator: torch.Generator):
        return self.init_qpos.expand(n, -1).clone(), self.init_qvel.expand(n, -1).clone()

    def sample_ee_targets(
        self, n: int, g: torch.Generator, nut_pos: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        f64 = dict(dtype=torch.float64, device=self.init_qpos.device)
        mean = torch.as_tensor(self.ee_pos_mean, **f64)
        if self.ee_pos_relative_to_nut:
            if nut_pos is None:
                raise ValueError("ee_pos_relative_to_nut needs the nut positions")
            mean = mean + nut_pos
        pos = mean + torch.as_tensor(self.ee_pos_std, **f64) * torch.randn(n, 3, generator=g, **f64)
        pos = pos.clamp(torch.as_tensor(self.ee_pos_low, **f64), torch.as_tensor(self.ee_pos_high, **f64))
        eul = torch.as_tensor(self.ee_rot_mean, **f64) + torch.as_tensor(self.ee_rot_std, **f64) * torch.randn(
            n, 3, generator=g, **f64
        )
        return pos, closer_gripper_twin(quat_from_euler_xyz(eul[:, 0], eul[:, 1], eul[:, 2]), self._home_quat)

    def randomize(self, physics, env_ids: torch.Tensor, generator: torch.Generator) -> None:
        g, n = generator, env_ids.numel()
        f64 = dict(dtype=torch.float64, device=self.init_qpos.device)
        views = physics.views
        nut_pos, nut_quat = sample_nut_poses(n, self.nut_pos_mean, self.nut_pos_range, g, self.init_qpos.device)
        qpos = views["qpos"][env_ids]
        qpos[:, self._nut_q : self._nut_q + 3] = nut_pos
        qpos[:, self._nut_q + 3 : self._nut_q + 7] = nut_quat
        views["qpos"][env_ids] = qpos
        # EE pose: sampled, reached by IK from the home posture
        pos, quat = self.sample_ee_targets(n, g, nut_pos)
        solve_ik(
            physics,
            env_ids,
            pos,
            quat,
            ee_pose=lambda s: (self.ee_pos(s), self.ee_quat(s)),
            jacobian=self.jacobian,
            arm_q=self._arm_q,
            low=self._jnt_low,
            high=self._jnt_high,
            home=self._home,
            iterations=self.ik_iterations,
        )
        physics.forward(env_ids)
        ctrl = views["ctrl"][env_ids]
        ctrl.zero_()
        ctrl[:, 7] = 255.0
        views["ctrl"][env_ids] = ctrl
        self.target_pos[env_ids] = views["site_xpos"][env_ids][:, self._ee_site]
        self.target_quat[env_ids] = self.ee_quat({"xquat": views["xquat"][env_ids]})
        self.episode_step[env_ids] = 0
        for buf in (self.lifting, self.lost, self.success, self.new_success):
            buf[env_ids] = False
        self.prev_action[env_ids] = 0.0
        self.nut_noise[env_ids] = 0.0
        if self.gain_noise > 0:
            scale = 1 + self.gain_noise * (2 * torch.rand(n, 6, generator=g, **f64) - 1)
            self.kp_env[env_ids] = self._kp0 * scale
            self.kd_env[env_ids] = self._kd0 * scale.sqrt()
        lo_f, hi_f = self.friction_range
        if (lo_f, hi_f) != (1.0, 1.0):
            fr = physics.model_field("geom_friction")
            scale = lo_f + (hi_f - lo_f) * torch.rand(n, generator=g, **f64)
            vals = fr[env_ids]
            vals[:, self._nut_geoms, 0] = self._base_friction[None, :, 0] * scale[:, None]
            fr[env_ids] = vals.to(fr.dtype)


_make_franka_base = task_env_factory(FrankaNutPickTask)


def make_franka_env(*, plai: bool = True, **kwargs):
    """``franka_nut_pick`` env; with ``plai=True`` (default) wrapped in the PLAI action transform."""
    env = _make_franka_base(**kwargs)
    task = env.task
    if plai:
        from torchrl.envs import TransformedEnv

        from pbrl_torchrl.envs.transforms.plai import PLAI

        env = TransformedEnv(env, PLAI.for_franka(task))
    return env


# deployment: what a real cell perturbs (detector noise on the nut pose, one step of action
# latency, per-trial controller gains, nut friction); PLAI stays on
make_franka_nut_pick = register_env(
    "franka_nut_pick",
    success_key=("info", "success"),
    deployment=dict(nut_obs_noise=0.005, action_latency=1, gain_noise=0.2, friction_range=(0.6, 1.4), plai=True),
)(make_franka_env)
