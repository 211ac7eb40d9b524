"""Shadow Hand in-hand cube reorientation (after Isaac Gym's ShadowHand task, full-state variant).

Model: gymnasium-robotics' ``hand/manipulate_block.xml`` (24 joints, 20 position actuators, a
5 cm cube), used as a file only; the visual target body (a free joint that would fall under
gravity) is deleted with MjSpec, the goal orientation lives in a tensor.

Control (Isaac's ``useRelativeControl=False``): actions in [-1, 1] are scaled onto the actuators'
ranges and smoothed, ``target = a_ma * scaled + (1 - a_ma) * previous target``
(``act_moving_average``, Isaac's ``actionsMovingAverage``, 1.0 in its ShadowHand.yaml).

Reward (Isaac's ``compute_hand_reward``), named terms x weights (``reward_scales``, see
:mod:`~pbrl_torchrl.envs.tasks.reward_terms`): ``dist = |cube - palm goal position|`` x -10,
``rot = 1 / (|rot_dist| + 0.1)`` x 1, ``action = |a|^2`` x -0.0002, ``success`` x 250 when
``rot_dist < 0.1`` rad (a new random goal is drawn), ``fall`` x -50 when the cube is more than
0.24 m from the goal position (episode ends).
``("info", "consecutive_successes")``: goals reached so far in the episode (the progress measure);
``("info", "success")``: a goal was reached this step.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import mujoco
import torch

from pbrl_torchrl.envs.engine import State, task_env_factory
from pbrl_torchrl.envs.registry import register_env
from pbrl_torchrl.envs.tasks.manipulation.env import ManipulationTask
from pbrl_torchrl.envs.tasks.manipulation.reorient_rewards import HAND_TERMS, HandStep
from pbrl_torchrl.envs.tasks.manipulation.rotations import (
    axis_angle_to_quat,
    quat_conj,
    quat_mul,
    rotation_distance,
)
from pbrl_torchrl.envs.tasks.reward_terms import RewardTerms

FINGERTIPS = ("ff", "mf", "rf", "lf", "th")
# Isaac's ShadowHand.yaml scales (dist, rot, action penalty, reach-goal bonus, fall penalty)
DEFAULT_REWARD_SCALES = {"dist": -10.0, "rot": 1.0, "action": -0.0002, "success": 250.0, "fall": -50.0}


def hand_block_xml() -> str:
    import gymnasium_robotics

    path = os.path.join(os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", "hand", "manipulate_block.xml")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"gymnasium-robotics hand model not found at {path}")
    return path


def random_quat(n: int, generator: torch.Generator, device=None) -> torch.Tensor:
    """Uniformly random unit quaternions (normalised 4-d Gaussians)."""
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64, device=device)
    q = q / q.norm(dim=1, keepdim=True)
    return torch.where(q[:, :1] < 0, -q, q)


@dataclass
class ShadowHandTask(ManipulationTask):
    frame_skip: int = 8  # 0.002 s x 8 = 1/62.5 s, close to Isaac's dt 1/60
    max_episode_steps: int = 600
    action_mode: str = "unit"
    act_moving_average: float = 1.0
    reward_scales: dict = field(default_factory=dict)  # term -> weight, over DEFAULT_REWARD_SCALES (0 = off)
    rot_eps: float = 0.1
    success_tolerance: float = 0.1
    fall_dist: float = 0.24
    reset_position_noise: float = 0.01
    reset_dof_pos_noise: float = 0.2
    vel_obs_scale: float = 0.2
    # goals: None = uniformly random orientations (Isaac); (lo, hi) = the cube's current orientation
    # turned by an angle in [lo, hi] rad (random sign) about ``goal_axis`` ("z": the world vertical,
    # as gymnasium-robotics' HandManipulateBlockRotateZ; "random": a random axis). A curriculum knob
    # for small budgets: relative goals are reachable long before arbitrary ones.
    goal_angle_range: tuple[float, float] | None = None
    goal_axis: str = "z"

    action_dim = 20
    data_fields = ("site_xpos",)
    reward_terms = tuple(HAND_TERMS)
    info_keys = ("consecutive_successes", "success")
    state_keys = ("prev_targets", "prev_action", "goal_quat", "successes", "hit", "rot_dist", "goal_dist")
    num_envs: int = field(default=1, repr=False)

    def model_source(self) -> str:
        return hand_block_xml()

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        spec.delete(spec.body("target"))

    def __post_init__(self) -> None:
        if self.goal_axis not in ("z", "random"):
            raise ValueError(f"goal_axis must be 'z' or 'random', got {self.goal_axis!r}")
        if self.goal_angle_range is not None:
            if len(self.goal_angle_range) != 2:
                raise ValueError(f"goal_angle_range must be a pair (lo, hi) in radians, got {self.goal_angle_range!r}")
            lo, hi = (float(x) for x in self.goal_angle_range)
            # lo below the success tolerance would hand out successes with no action (a new goal
            # already reached at the next step)
            if not self.success_tolerance <= lo <= hi <= math.pi:
                raise ValueError(
                    f"goal_angle_range must satisfy success_tolerance ({self.success_tolerance}) <= lo <= hi <= pi, "
                    f"got {self.goal_angle_range}"
                )
        self.rewards = RewardTerms(HAND_TERMS, DEFAULT_REWARD_SCALES, self.reward_scales)
        self.reward_scales = self.rewards.weights

    def sample_goals(self, obj_quat: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """New goal orientations for cubes at ``obj_quat`` ``(n, 4)`` (see ``goal_angle_range``)."""
        n, device = obj_quat.shape[0], obj_quat.device
        if self.goal_angle_range is None:
            return random_quat(n, generator, device)
        f64 = dict(dtype=torch.float64, device=device)
        lo, hi = self.goal_angle_range
        angle = lo + (hi - lo) * torch.rand(n, generator=generator, **f64)
        angle = torch.where(torch.rand(n, generator=generator, **f64) < 0.5, -angle, angle)
        if self.goal_axis == "z":
            axis = torch.tensor([0.0, 0.0, 1.0], **f64).expand(n, 3)
        else:
            axis = torch.randn(n, 3, generator=generator, **f64)
            axis = axis / axis.norm(dim=1, keepdim=True)
        goal = quat_mul(axis_angle_to_quat(axis * angle[:, None]), obj_quat)  # a world-frame turn of the cube
        return torch.where(goal[:, :1] < 0, -goal, goal)

    def setup(self, model: mujoco.MjModel, device: torch.device) -> None:
        super().setup(model, device)
        f64 = dict(dtype=torch.float64, device=device)
        obj = model.joint("object:joint").id
        self._obj_q, self._obj_v = int(model.jnt_qposadr[obj]), int(model.jnt_dofadr[obj])
        self._nh = self._obj_q  # hand joints come first
        rng = torch.as_tensor(model.jnt_range[: self._nh].copy(), **f64)
        self._jlo, self._jhi = rng[:, 0], rng[:, 1]
        lo, hi = (torch.as_tensor(c.copy(), **f64) for c in model.actuator_ctrlrange.T)
        self._clo, self._chi = lo, hi
        self._tips = torch.as_tensor([model.site(f"robot0:S_{t}tip").id for t in FINGERTIPS], device=device)
        self.goal_pos = self.init_qpos[self._obj_q : self._obj_q + 3].clone()
        b = self.num_envs
        self.prev_targets = ((lo + hi) / 2).expand(b, -1).clone()
        self.prev_action = torch.zeros(b, self.action_dim, **f64)
        self.goal_quat = torch.zeros(b, 4, **f64)
        self.goal_quat[:, 0] = 1
        self.successes = torch.zeros(b, **f64)
        self.hit = torch.zeros(b, dtype=torch.bool, device=device)
        self.rot_dist = torch.zeros(b, **f64)
        self.goal_dist = torch.zeros(b, **f64)

    # -- control ------------------------------------------------------------------------------
    def apply_action(self, s: State, action: torch.Tensor) -> None:
        scaled = (self._clo + self._chi) / 2 + (self._chi - self._clo) / 2 * action
        a = self.act_moving_average
        targets = (a * scaled + (1 - a) * self.prev_targets).clamp(self._clo, self._chi)
        self.prev_targets = targets
        self.prev_action = action.clone()
        s["ctrl"].copy_(targets)

    def obj_pos(self, s):
        return s["qpos"][:, self._obj_q : self._obj_q + 3]

    def obj_quat(self, s):
        return s["qpos"][:, self._obj_q + 3 : self._obj_q + 7]

    def post_step(self, s: State, generator: torch.Generator) -> None:
        self.goal_dist = (self.obj_pos(s) - self.goal_pos).norm(dim=1)
        self.rot_dist = rotation_distance(self.obj_quat(s), self.goal_quat)
        self.hit = self.rot_dist.abs() < self.success_tolerance
        self.successes = self.successes + self.hit.to(torch.float64)
        # new random goal for the envs that reached theirs (drawn for all, kept where hit: fixed stream use)
        fresh = self.sample_goals(self.obj_quat(s), generator)
        self.goal_quat = torch.where(self.hit[:, None], fresh, self.goal_quat)

    def info(self, s: State) -> dict[str, torch.Tensor]:
        return {"consecutive_successes": self.successes, "success": self.hit}

    # -- observation / reward -----------------------------------------------------------------
    def observation(self, s: State) -> torch.Tensor:
        q, v = s["qpos"], s["qvel"]
        hand = 2 * (q[:, : self._nh] - self._jlo) / (self._jhi - self._jlo) - 1  # Isaac's unscale()
        oq = self.obj_quat(s)
        return torch.cat(
            (
                hand,
                self.vel_obs_scale * v[:, : self._nh],
                self.obj_pos(s),
                oq,
                v[:, self._obj_v : self._obj_v + 3],
                self.vel_obs_scale * v[:, self._obj_v + 3 : self._obj_v + 6],
                self.goal_quat,
                quat_mul(oq, quat_conj(self.goal_quat)),
                s["site_xpos"][:, self._tips].flatten(1),
                self.prev_action,
            ),
            1,
        )

    def reward_from(
        self, goal_dist: torch.Tensor, rot_dist: torch.Tensor, hit: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Reward and terms of explicit quantities (what :meth:`reward` reads from the task state)."""
        step = HandStep(
            goal_dist=goal_dist,
            rot_dist=rot_dist,
            hit=hit,
            fell=goal_dist >= self.fall_dist,
            action=action,
            rot_eps=self.rot_eps,
        )
        return self.rewards(step, like=goal_dist)

    def reward(self, s: State, pre, action: torch.Tensor, dt: float):
        return self.reward_from(self.goal_dist, self.rot_dist, self.hit, action)

    def terminated(self, s: State) -> torch.Tensor:
        return (self.obj_pos(s) - self.goal_pos).norm(dim=1) >= self.fall_dist

    # -- reset --------------------------------------------------------------------------------
    def reset_state(self, n: int, generator: torch.Generator):
        f64 = dict(dtype=torch.float64, device=self.init_qpos.device)
        q = self.init_qpos.expand(n, -1).clone()
        u = 2 * torch.rand(n, self._nh, generator=generator, **f64) - 1
        span = torch.where(u > 0, self._jhi - q[:, : self._nh], q[:, : self._nh] - self._jlo)
        q[:, : self._nh] = q[:, : self._nh] + self.reset_dof_pos_noise * u * span
        q[:, self._obj_q : self._obj_q + 2] += self.reset_position_noise * (
            2 * torch.rand(n, 2, generator=generator, **f64) - 1
        )
        q[:, self._obj_q + 3 : self._obj_q + 7] = random_quat(n, generator, q.device)
        return q, self.init_qvel.expand(n, -1).clone()

    def randomize(self, physics, env_ids: torch.Tensor, generator: torch.Generator) -> None:
        n = env_ids.numel()
        self.goal_quat[env_ids] = self.sample_goals(
            physics.views["qpos"][env_ids][:, self._obj_q + 3 : self._obj_q + 7], generator
        )
        self.successes[env_ids] = 0.0
        self.hit[env_ids] = False
        self.prev_action[env_ids] = 0.0
        # position targets start at the middle of the actuator ranges (Isaac starts them at the default pose)
        targets = ((self._clo + self._chi) / 2).expand(n, -1).clone()
        self.prev_targets[env_ids] = targets
        ctrl = physics.views["ctrl"][env_ids]
        ctrl.copy_(targets)
        physics.views["ctrl"][env_ids] = ctrl


make_shadow_hand_env = task_env_factory(ShadowHandTask)  # a ManipulationEnv running ShadowHandTask
make_shadow_hand = register_env("shadow_hand", success_key=("info", "consecutive_successes"))(make_shadow_hand_env)
