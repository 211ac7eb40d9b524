"""Shadow Hand cube reorientation: specs, seeding, reward terms, goal success/resample, fall reset."""

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.envs.tasks.manipulation.rotations import rotation_distance


def _env(n=2, **kw):
    return make_env("shadow_hand", num_envs=n, seed=0, nthread=1, **kw)


def test_specs_and_keys():
    env = make_env("shadow_hand", num_envs=4, seed=0, nthread=1, batch_shape=(2, 2))
    check_env_specs(env)
    assert env.action_spec.shape == (2, 2, 20)
    assert env.mj_model.nu == 20 and env.mj_model.nq == 31  # 24 hand joints + the cube's free joint
    # 24 pos + 24 vel + cube pose 7 + vel 6 + goal 4 + relative rotation 4 + 5 fingertips x 3 + 20 actions
    assert env.observation_spec["observation"].shape == (2, 2, 104)
    td = env.rollout(3, break_when_any_done=False)
    for k in ("consecutive_successes", "success"):
        assert ("next", "info", k) in td.keys(True)
    assert set(env.task.reward_terms) == {"dist", "rot", "action", "success", "fall"}


def test_seeded_reproducibility():
    def run(seed):
        env = make_env("shadow_hand", num_envs=2, seed=seed, nthread=1)
        g = torch.Generator().manual_seed(0)
        td = env.reset()
        obs = [td["observation"].clone()]
        for _ in range(5):
            td["action"] = 2 * torch.rand(2, 20, generator=g) - 1
            _, td = env.step_and_maybe_reset(td)
            obs.append(td["observation"].clone())
        return torch.stack(obs)

    a, b, c = run(3), run(3), run(4)
    assert torch.equal(a, b)
    assert not torch.allclose(a[0], c[0])


def test_reward_terms_on_constructed_states():
    task = _env(1).task
    d = torch.tensor([0.05, 0.3], dtype=torch.float64)
    rot = torch.tensor([0.05, 1.0], dtype=torch.float64)
    hit = rot < 0.1
    a = torch.ones(2, 20, dtype=torch.float64)
    r, t = task.reward_from(d, rot, hit, a)
    torch.testing.assert_close(t["dist"], torch.tensor([-0.5, -3.0], dtype=torch.float64))
    torch.testing.assert_close(t["rot"], torch.tensor([1 / 0.15, 1 / 1.1], dtype=torch.float64))
    torch.testing.assert_close(t["action"], torch.full((2,), -0.0002 * 20, dtype=torch.float64))
    torch.testing.assert_close(t["success"], torch.tensor([250.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(t["fall"], torch.tensor([0.0, -50.0], dtype=torch.float64))
    torch.testing.assert_close(r, sum(t.values()))


def test_goal_reached_gives_bonus_new_goal_and_counts():
    env = _env(2)
    task, v = env.task, env.physics.views
    td = env.reset()
    task.goal_quat[0] = task.obj_quat(v)[0]  # env 0's goal is its current orientation
    old_goal = task.goal_quat.clone()
    td["action"] = torch.zeros(2, 20)
    out, td = env.step_and_maybe_reset(td)
    nxt = out["next"]
    assert nxt["info", "success"].flatten().tolist() == [1.0, 0.0]
    assert nxt["info", "consecutive_successes"].flatten().tolist() == [1.0, 0.0]
    assert nxt["reward_terms", "success"][0].item() == 250.0
    assert rotation_distance(task.goal_quat[:1], old_goal[:1]).item() > 1e-3  # new goal drawn
    torch.testing.assert_close(task.goal_quat[1], old_goal[1])
    assert not nxt["done"].any()  # reaching a goal does not end the episode


def test_relative_goals_turn_the_cube_about_z_by_the_configured_angle():
    from pbrl_torchrl.envs.tasks.manipulation.rotations import quat_conj, quat_mul

    env = _env(64, goal_angle_range=(0.2, 0.4), goal_axis="z")
    task, v = env.task, env.physics.views
    td = env.reset()

    def turn(obj, goal):  # goal = dq * obj -> dq = goal * obj^-1 must be a rotation about world z
        dq = quat_mul(goal, quat_conj(obj))
        dq = torch.where(dq[:, :1] < 0, -dq, dq)
        return dq, 2 * torch.atan2(dq[:, 1:].norm(dim=1), dq[:, 0])

    dq, angle = turn(task.obj_quat(v), task.goal_quat)
    assert ((angle > 0.2 - 1e-9) & (angle < 0.4 + 1e-9)).all(), angle
    torch.testing.assert_close(dq[:, 1:3], torch.zeros(64, 2, dtype=torch.float64), atol=1e-12, rtol=0)
    assert (dq[:, 3] > 0).any() and (dq[:, 3] < 0).any()  # both turning directions
    # a reached goal is replaced by a new one relative to the cube's orientation at that step
    task.goal_quat[0] = task.obj_quat(v)[0]
    td["action"] = torch.zeros(64, 20)
    out, td = env.step_and_maybe_reset(td)
    assert out["next", "info", "success"][0].item() == 1.0
    _, angle0 = turn(task.obj_quat(v)[:1], task.goal_quat[:1])
    assert 0.2 - 1e-9 < angle0.item() < 0.4 + 1e-9
    with pytest.raises(ValueError, match="goal_axis"):
        _env(1, goal_axis="x")
    for bad in [(0.5, 0.2), (0.05, 0.3), (0.2, 4.0), (0.2,)]:  # unordered, below the tolerance, > pi, not a pair
        with pytest.raises(ValueError, match="goal_angle_range"):
            _env(1, goal_angle_range=bad)


def test_cube_drop_is_penalised_and_resets():
    env = _env(2)
    task, v = env.task, env.physics.views
    td = env.reset()
    q, qv = v["qpos"].clone(), v["qvel"].clone()
    q[1, task._obj_q + 2] -= 0.3  # env 1's cube 0.3 m below the palm goal
    td.update(env.set_physics_state(q, qv).select("observation"))
    td["action"] = torch.zeros(2, 20)
    out, td = env.step_and_maybe_reset(td)
    nxt = out["next"]
    assert nxt["terminated"].flatten().tolist() == [False, True]
    assert nxt["reward_terms", "fall"].flatten().tolist() == [0.0, -50.0]
    assert (task.obj_pos(v)[1] - task.goal_pos).norm() < 0.1  # auto-reset put the cube back in the palm
