"""Franka nut pick: specs, seeding, batched Jacobian, TSI tracking, PLAI, reward terms, success detector."""

import math

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.envs.tasks.franka_nut_pick import FrankaNutPickTask
from pbrl_torchrl.envs.tasks.manipulation.nut import NUT_HALF_HEIGHT
from pbrl_torchrl.envs.tasks.manipulation.rotations import (
    axis_angle_to_quat,
    mat_to_quat,
    quat_mul,
    quat_rotate,
    rotation_distance,
)
from pbrl_torchrl.envs.tasks.manipulation.tsi import FRANKA_KD, FRANKA_KP, pose_error
from pbrl_torchrl.envs.transforms import PLAI

# Nut straight below a fixed, gripper-down start pose: for scripted grasps.
SCRIPTED = dict(
    ee_pos_mean=(0.5, 0.0, 0.12),
    ee_pos_std=(0, 0, 0),
    ee_rot_std=(0, 0, 0),
    nut_pos_mean=(0.5, 0.0, 0.0065),
    nut_pos_range=(0, 0, 0),
)


def test_specs_keys_and_defaults():
    env = make_env("franka_nut_pick", num_envs=4, seed=0, nthread=1, batch_shape=(2, 2))
    check_env_specs(env)
    task = env.base_env.task
    assert isinstance(env.transform, PLAI)  # PLAI on by default
    assert env.action_spec.shape == (2, 2, 7)
    assert env.observation_spec["observation"].shape == (2, 2, 22)
    assert task.max_episode_steps == 120
    assert task.kp == FRANKA_KP == (1000.0, 1000.0, 1000.0, 50.0, 50.0, 50.0)
    assert task.kd == FRANKA_KD == (63.25, 63.25, 63.25, 1.414, 1.414, 1.414)
    td = env.rollout(3, break_when_any_done=False)
    for k in ("success", "both_contact", "nut_height", "unstable"):
        assert ("next", "info", k) in td.keys(True)
    for k in task.reward_terms:
        assert ("next", "reward_terms", k) in td.keys(True)
    m = env.base_env.mj_model
    assert m.nu == 8 and all(m.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_NONE for i in range(7))  # torque motors


def test_seeded_reproducibility():
    def run(seed):
        env = make_env("franka_nut_pick", num_envs=3, seed=seed, nthread=1)
        g = torch.Generator().manual_seed(123)
        td = env.reset()
        obs = [td["observation"].clone()]
        for _ in range(5):
            td["action"] = 2 * torch.rand(3, 7, generator=g) - 1
            _, td = env.step_and_maybe_reset(td)
            obs.append(td["observation"].clone())
        return torch.stack(obs)

    a, b, c = run(7), run(7), run(8)
    assert torch.equal(a, b)
    assert not torch.allclose(a[0], c[0])


def test_reset_randomization_ranges():
    env = make_env("franka_nut_pick", num_envs=64, seed=0, nthread=1, plai=False)
    env.reset()
    task, v = env.task, env.physics.views
    nut = task.nut_pos(v)
    assert ((nut[:, 0] - 0.42).abs() <= 0.18 + 1e-9).all() and ((nut[:, 1] - 0.27).abs() <= 0.13 + 1e-9).all()
    assert (nut[:, 2] >= NUT_HALF_HEIGHT - 1e-9).all()
    ee = task.ee_pos(v)
    assert ee[:, 2].min() > 0.05 and ee[:, 0].std() > 0.05 and ee[:, 1].std() > 0.05  # randomized, above the table
    # the gripper points down (the rotation mean is [pi, 0, pi]): EE z-axis has negative world z
    zaxis = quat_rotate(task.ee_quat(v), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(64, 3))[:, 2]
    assert (zaxis < -0.5).float().mean() > 0.9


def test_start_above_the_nut_option():
    env = make_env(
        "franka_nut_pick",
        num_envs=32,
        seed=0,
        nthread=1,
        plai=False,
        ee_pos_relative_to_nut=True,
        ee_pos_mean=(0.0, 0.0, 0.08),
        ee_pos_std=(0.01, 0.01, 0.01),
        ee_rot_std=(0.1, 0.1, 0.3),
    )
    env.reset()
    task, v = env.task, env.physics.views
    offset = task.ee_pos(v) - task.nut_pos(v)
    # IK reaches the sampled start (3 sigma of 1 cm around 8 cm above the nut, the box clamp at z >= 0.1 aside)
    assert (offset[:, :2].abs() < 0.035).all() and (offset[:, 2] > 0.05).all() and (offset[:, 2] < 0.125).all()
    assert offset[:, 0].std() > 0.003  # still randomized
    with pytest.raises(ValueError, match="offset from the nut"):  # the absolute default is not an offset
        make_env("franka_nut_pick", num_envs=1, seed=0, ee_pos_relative_to_nut=True)


def test_nut_offset_observation_option():
    env = make_env("franka_nut_pick", num_envs=3, seed=0, nthread=1, observe_nut_offset=True)
    obs = env.reset()["observation"]
    assert obs.shape == (3, 25) and env.observation_spec["observation"].shape[-1] == 25
    torch.testing.assert_close(obs[:, 22:], obs[:, 15:18] - obs[:, 8:11])  # nut - EE, after the paper's 22


def test_binary_gripper_mode_closes_on_any_negative_command():
    env = make_env("franka_nut_pick", num_envs=3, seed=0, nthread=1, plai=False, gripper_mode="binary")
    td = env.reset()
    action = torch.zeros(3, 7)
    action[:, 6] = torch.tensor([-0.05, 0.0, 0.3])
    td["action"] = action
    env.step(td)
    assert env.physics.views["ctrl"][:, 7].tolist() == [0.0, 255.0, 255.0]
    cont = make_env("franka_nut_pick", num_envs=3, seed=0, nthread=1, plai=False)
    td = cont.reset()
    td["action"] = action
    cont.step(td)
    torch.testing.assert_close(cont.physics.views["ctrl"][:, 7], 127.5 * (action[:, 6].double() + 1))
    with pytest.raises(ValueError, match="gripper_mode"):
        make_env("franka_nut_pick", num_envs=1, seed=0, gripper_mode="soft")


def test_batched_jacobian_matches_mj_jacsite():
    env = make_env("franka_nut_pick", num_envs=3, seed=1, nthread=1, plai=False)
    env.reset()
    task, v, m = env.task, env.physics.views, env.mj_model
    jac = task.jacobian(v)
    d = mujoco.MjData(m)
    for i in range(3):
        d.qpos[:] = v["qpos"][i].numpy()
        mujoco.mj_forward(m, d)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, task._ee_site)
        ref = np.concatenate([jp, jr])[:, task._arm_v.numpy()]
        np.testing.assert_allclose(jac[i].numpy(), ref, atol=1e-10)


def test_ee_quat_matches_mujoco_site_xmat():
    """The EE orientation is composed from its body's xquat (MuJoCo Warp has no site_xmat): equal
    to MuJoCo C's own site_xmat on random arm poses, with the sign mat_to_quat gives (w >= 0)."""
    env = make_env("franka_nut_pick", num_envs=1, seed=0, nthread=1, plai=False)
    task, m = env.task, env.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    arm_q = task._arm_q.numpy()
    for _ in range(20):
        d.qpos[arm_q] = rng.uniform(m.jnt_range[task._arm_jnt.numpy(), 0], m.jnt_range[task._arm_jnt.numpy(), 1])
        mujoco.mj_kinematics(m, d)
        got = task.ee_quat({"xquat": torch.as_tensor(d.xquat[None].copy())})[0]
        ref = mat_to_quat(torch.as_tensor(d.site_xmat[task._ee_site].copy()))
        assert float(got[0]) >= 0
        torch.testing.assert_close(got, ref, atol=1e-9, rtol=0)


def test_tsi_tracks_pose_target():
    """From the home posture, 5 cm position and 0.1 rad rotation steps: < 1 cm and < 0.03 rad within 0.5 s."""
    env = make_env("franka_nut_pick", num_envs=4, seed=0, nthread=1)
    base, task = env.base_env, env.base_env.task
    v = base.physics.views
    td = env.reset()
    td.update(base.set_physics_state(task.init_qpos.expand(4, -1), task.init_qvel.expand(4, -1)).select("observation"))
    env.transform._reset(None, td)
    a = torch.zeros(4, 7)
    a[:, 6] = 1
    a[0, :3] = torch.tensor([1.0, 0, 0])
    a[1, :3] = torch.tensor([0, 1.0, -1.0])
    a[2, 3:6] = torch.tensor([1.0, 0, 0])
    a[3, :6] = torch.tensor([1.0, -1, 1, 0, 0, 1])
    td["action"] = a
    _, td = env.step_and_maybe_reset(td)
    tp, tq = env.transform.target_pos.clone(), env.transform.target_quat.clone()
    steps = math.ceil(0.5 / base.dt)
    for _ in range(steps):
        td["action"] = torch.zeros(4, 7)
        td["action"][:, 6] = 1
        _, td = env.step_and_maybe_reset(td)
    err = pose_error(tp, tq, task.ee_pos(v), task.ee_quat(v))
    assert err[:, :3].norm(dim=1).max() < 0.01
    assert err[:, 3:].norm(dim=1).max() < 0.03


def test_plai_integrates_from_previous_target():
    plai = PLAI(pos_scale=0.05, rot_scale=0.1, pos_index=1)
    g = torch.Generator().manual_seed(0)

    def obs(pos, quat):
        return torch.cat([torch.zeros(2, 1), pos, quat], 1).float()

    p0 = torch.tensor([[0.5, 0.0, 0.2], [0.3, 0.1, 0.4]])
    q0 = torch.tensor([[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    plai._reset(None, TensorDict({"observation": obs(p0, q0)}, [2]))
    target_p, target_q = p0.double(), q0.double()
    for _ in range(3):
        a = 2 * torch.rand(2, 7, generator=g) - 1
        meas_p = p0 + 0.01 * torch.randn(2, 3, generator=g)  # the measured pose lags arbitrarily
        out = plai._inv_call(TensorDict({"observation": obs(meas_p, q0), "action": a}, [2]))
        target_p = target_p + 0.05 * a[:, :3].double()
        target_q = quat_mul(axis_angle_to_quat(0.1 * a[:, 3:6].double()), target_q)
        torch.testing.assert_close(plai.target_pos, target_p)
        assert rotation_distance(plai.target_quat, target_q).max() < 1e-6
        env_a = out["action"]
        # the env's "measured + scale * increment" lands exactly on the integrated target
        torch.testing.assert_close(meas_p.double() + 0.05 * env_a[:, :3].double(), target_p, atol=1e-6, rtol=0)
        reached = quat_mul(axis_angle_to_quat(0.1 * env_a[:, 3:6].double()), q0.double())
        assert rotation_distance(reached, target_q).max() < 1e-5
        torch.testing.assert_close(env_a[:, 6], a[:, 6])  # gripper passes through
    # a partial reset re-anchors only the masked env
    plai._reset(
        TensorDict({"_reset": torch.tensor([[True], [False]])}, [2]), TensorDict({"observation": obs(p0, q0)}, [2])
    )
    torch.testing.assert_close(plai.target_pos[0], p0[0].double())
    torch.testing.assert_close(plai.target_pos[1], target_p[1])


def test_reward_terms_on_constructed_states():
    env = make_env("franka_nut_pick", num_envs=1, seed=0, nthread=1, plai=False)
    task = env.task
    down = torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64)  # gripper z-axis pointing down
    up = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    nut = torch.tensor([[0.5, 0.0, NUT_HALF_HEIGHT]], dtype=torch.float64)
    t, f = torch.tensor([True]), torch.tensor([False])
    zero = torch.zeros(1, 7, dtype=torch.float64)
    # EE at the nut, aligned: reach 0; no contact -> no grasp / lift
    r, terms = task.reward_from(nut, down, nut, up, f, f, f, zero)
    assert abs(terms["reach"].item()) < 1e-12 and terms["grasp"].item() == 0 and terms["lift"].item() == 0
    # 10 cm above: keypoint distance 0.1
    r, terms = task.reward_from(nut + torch.tensor([0, 0, 0.1]), down, nut, up, f, f, f, zero)
    assert terms["reach"].item() == pytest.approx(-0.1)
    # grasped and lifted 3 cm (EE with it); lift term = 10 * 0.03
    lifted = nut + torch.tensor([0, 0, 0.03])
    a = torch.ones(1, 7, dtype=torch.float64)
    r, terms = task.reward_from(lifted, down, lifted, up, t, t, f, a)
    assert terms["grasp"].item() == pytest.approx(0.1)
    assert terms["lift"].item() == pytest.approx(0.3)
    assert terms["action"].item() == pytest.approx(-7e-3)
    # lift height is capped at the success height; the success bonus is paid on the first success step
    high = nut + torch.tensor([0, 0, 0.2])
    r, terms = task.reward_from(high, down, high, up, t, t, t, zero)
    assert terms["lift"].item() == pytest.approx(10 * task.success_height)
    assert terms["success"].item() == pytest.approx(10.0)
    assert r.item() == pytest.approx(sum(v.item() for v in terms.values()))
    # one finger only: no grasp or lift reward
    r, terms = task.reward_from(lifted, down, lifted, up, t, f, f, zero)
    assert terms["grasp"].item() == 0 and terms["lift"].item() == 0


def _scripted(env, close: torch.Tensor, steps: int = 120):
    task, v = env.task, env.physics.views
    td = env.reset()
    q0, nut = task.ee_quat(v).clone(), task.nut_pos(v).clone()
    n = close.numel()
    infos = []
    for t in range(steps):
        goal = nut.clone()
        goal[:, 2] = 0.0065 if t < 45 else 0.15
        grip = torch.ones(n) if t < 30 else torch.where(close, -1.0, 1.0)
        e = pose_error(goal, q0, task.ee_pos(v), task.ee_quat(v))
        a = torch.cat(
            [
                (e[:, :3] / task.pos_action_scale).clamp(-1, 1),
                (e[:, 3:] / task.rot_action_scale).clamp(-1, 1),
                grip[:, None],
            ],
            1,
        )
        td["action"] = a.float()
        out, td = env.step_and_maybe_reset(td)
        infos.append(out["next", "info"].clone())
    return torch.stack(infos)


def test_scripted_grasp_and_lift_succeeds_and_open_gripper_fails():
    env = make_env("franka_nut_pick", num_envs=2, seed=0, nthread=1, plai=False, **SCRIPTED)
    info = _scripted(env, close=torch.tensor([True, False]))
    final = info[-1]
    assert final["success"].flatten().tolist() == [1.0, 0.0]
    assert info["nut_height"][:, 0].max() > 0.1  # env 0 really lifted the nut
    assert info["nut_height"][:, 1].abs().max() < 0.01
    assert info["both_contact"][-1, 0].item() == 1.0


def test_scripted_grasp_phase_closes_and_lifts_after_a_policy_reach():
    """Factory-style episodes: the policy only has to reach; the last steps close and lift."""
    env = make_env("franka_nut_pick", num_envs=2, seed=0, nthread=1, plai=False, scripted_grasp_steps=45, **SCRIPTED)
    task, v = env.task, env.physics.views
    td = env.reset()
    q0, nut = task.ee_quat(v).clone(), task.nut_pos(v).clone()
    heights = []
    for t in range(120):
        goal = nut.clone()
        goal[1, 2] = 0.12  # env 1 never goes down
        e = pose_error(goal, q0, task.ee_pos(v), task.ee_quat(v))
        a = torch.cat(
            [
                (e[:, :3] / task.pos_action_scale).clamp(-1, 1),
                (e[:, 3:] / task.rot_action_scale).clamp(-1, 1),
                torch.ones(2, 1, dtype=torch.float64),
            ],
            1,
        )  # the policy keeps the gripper open
        if t >= 75:
            a = -a  # ignored: the scripted phase has taken over
        td["action"] = a.float()
        out, td = env.step_and_maybe_reset(td)
        heights.append(out["next", "info", "nut_height"][0].item())
        if t == 99:  # 25 scripted steps: the gripper is commanded closed (the policy says open), no lift yet
            assert v["ctrl"][:, 7].tolist() == [0.0, 0.0] and v["qpos"][0, task._finger_q].sum().item() < 0.06
            assert heights[-1] < 0.005
    final = out["next", "info"]
    assert final["success"].flatten().tolist() == [1.0, 0.0]
    assert max(heights) > task.success_height and out["next", "done"].all()
    with pytest.raises(ValueError, match="scripted_grasp_steps"):
        make_env("franka_nut_pick", num_envs=1, seed=0, scripted_grasp_steps=120)


def test_success_detector_rejects_a_lift_with_one_finger_off():
    task = FrankaNutPickTask(num_envs=2)
    task.lifting, task.lost, task.success, task.new_success = (torch.zeros(2, dtype=torch.bool) for _ in range(4))
    z0 = NUT_HALF_HEIGHT
    heights = [0.0, 0.01, 0.02, 0.03, 0.04, 0.06, 0.08]
    right_env1 = [True, True, True, False, True, True, True]  # env 1 loses the right finger mid-lift
    firsts = []
    for h, r1 in zip(heights, right_env1):
        task.update_detector(
            torch.tensor([z0 + h, z0 + h], dtype=torch.float64), torch.tensor([True, True]), torch.tensor([True, r1])
        )
        firsts.append(task.new_success.clone())
    assert task.success.tolist() == [True, False]
    assert task.lost.tolist() == [False, True]
    assert torch.stack(firsts)[:, 0].sum() == 1  # the bonus fires once


def test_env_state_round_trip_includes_task_state():
    env = make_env("franka_nut_pick", num_envs=2, seed=0, nthread=1, plai=False, **SCRIPTED)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    for _ in range(3):
        td["action"] = 2 * torch.rand(2, 7, generator=g) - 1
        _, td = env.step_and_maybe_reset(td)
    state = env.env_state()
    assert state["task"] is not None and "target_pos" in state["task"]
    actions = [2 * torch.rand(2, 7, generator=g) - 1 for _ in range(4)]

    def run():
        t = env.reset() if run.first else td.clone()
        out = []
        for a in actions:
            t["action"] = a
            _, t = env.step_and_maybe_reset(t)
            out.append(t["observation"].clone())
        return torch.stack(out)

    run.first = False
    ref = run()
    env.load_env_state(state)
    assert torch.equal(env.task.target_pos, state["task"]["target_pos"])
    run.first = True
    # the env state keeps the output views (site_xpos, ...) as the last step left them, one substep
    # behind qpos like the controller reads them in an uninterrupted run: the continuation is bit-identical
    assert torch.equal(run(), ref)
