"""quadruped_terrain: specs, seeding, height scan vs mj_ray, reward terms by hand, curriculum, termination."""

import math

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.envs.tasks.terrain import TerrainConfig, generate_terrain
from pbrl_torchrl.envs.tasks.terrain.curriculum import curriculum_update
from pbrl_torchrl.envs.tasks.terrain.go1 import GO1_DEFAULT_POSE, go1_xml_path

SMALL = dict(terrain=dict(num_levels=3, tile_size=2.0, border=1.0), nthread=1)


def small_env(num_envs=6, seed=0, **kw):
    return make_env("quadruped_terrain", num_envs=num_envs, seed=seed, **{**SMALL, **kw})


@pytest.fixture(scope="module")
def env():
    return small_env()


def test_specs_and_keys(env):
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    assert td["next", "info", "terrain_level"].shape == (6, 3, 1)
    assert set(td["next", "reward_terms"].keys()) == set(env.task.reward_terms)
    # obs: lin vel, ang vel, gravity, commands (3 each), joint pos, vel (12 each), 11 x 7 heights, actions (12)
    assert env.observation_spec["observation"].shape[-1] == 12 + 24 + 77 + 12


def test_terrain_seeded():
    a, b = (
        generate_terrain(TerrainConfig(num_levels=3, tile_size=2.0, seed=3)),
        generate_terrain(TerrainConfig(num_levels=3, tile_size=2.0, seed=3)),
    )
    c = generate_terrain(TerrainConfig(num_levels=3, tile_size=2.0, seed=4))
    assert np.array_equal(a.heights, b.heights) and not np.array_equal(a.heights, c.heights)


def test_rollout_reproducible():
    def run():
        e = small_env(4, seed=7, friction_range=(0.4, 1.2))
        td, obs = e.reset(), []
        g = torch.Generator().manual_seed(0)
        for _ in range(30):
            td["action"] = 0.3 * torch.randn(4, 12, generator=g)
            _, td = e.step_and_maybe_reset(td)
            obs.append(td["observation"].clone())
        return torch.stack(obs)

    assert torch.equal(run(), run())


def _ray_heights(model, xy):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    groups = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # terrain only (robot geoms are groups 2, 3)
    out = []
    for x, y in xy:
        gid = np.zeros(1, np.int32)
        d = mujoco.mj_ray(model, data, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), groups, 1, -1, gid)
        out.append(5.0 - d)
    return np.array(out)


def test_height_lookup_and_scan_match_mj_ray(env):
    task, rng = env.task, np.random.default_rng(0)
    lx, ly = task.terrain_map.size
    xy = rng.uniform([0.05, 0.05], [lx - 0.05, ly - 0.05], size=(40, 2))
    ray = _ray_heights(env.mj_model, xy)
    mine = task.terrain_map.height(torch.tensor(xy[:, 0]), torch.tensor(xy[:, 1])).numpy()
    np.testing.assert_allclose(mine, ray, atol=1e-5)  # MuJoCo stores the heights as float32
    # the observation's scan: grid rotated by the base yaw around the base
    yaw, base = 0.7, np.array([2.3, 2.9, 0.4])
    qpos = torch.zeros(1, env.mj_model.nq, dtype=torch.float64)
    qpos[0, :3] = torch.tensor(base)
    qpos[0, 3], qpos[0, 6] = math.cos(yaw / 2), math.sin(yaw / 2)
    scan = task.height_scan(qpos)[0].numpy()
    pts = task._scan.numpy()
    c, s = math.cos(yaw), math.sin(yaw)
    world = base[:2] + np.stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1]], 1)
    np.testing.assert_allclose(scan[::5], _ray_heights(env.mj_model, world[::5]), atol=1e-5)


def _rot_inv(quat, v):
    q = np.array(quat, dtype=np.float64)
    qi = np.zeros(4)
    mujoco.mju_negQuat(qi, q)
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, dtype=np.float64), qi)
    return out


def test_reward_terms_by_hand():
    e = small_env(2, seed=1, add_noise=False, clip_reward_min=None, reward_scales={"stumble": -0.3})
    td = e.reset()
    for _ in range(40):  # settle on the ground so the feet are in contact
        td["action"] = torch.zeros(2, 12)
        _, td = e.step_and_maybe_reset(td)
    task, v = e.task, e.physics.views
    qpos, qvel = v["qpos"].clone(), v["qvel"].clone()
    quat = np.array([math.cos(0.05), math.sin(0.05), 0.0, 0.0])  # slight roll, constructed velocities
    qpos[:, 3:7] = torch.tensor(quat)
    qvel[:, :6] = torch.tensor([[0.4, -0.2, 0.1, 0.3, -0.5, 0.8], [0.0, 0.6, -0.2, 0.0, 0.1, -0.3]])
    e.set_physics_state(qpos, qvel)
    task.commands[:] = torch.tensor([[0.5, 0.0, 1.0], [0.0, 0.5, -0.5]], dtype=torch.float64)
    task.last_actions[:] = 0.1
    task.last_dof_vel[:] = 0.2
    task.feet_air_time[:] = torch.tensor([0.6, 0.0, 0.3, 0.0], dtype=torch.float64)
    task.last_contacts[:] = False
    action = torch.full((2, 12), -0.2, dtype=torch.float64)
    sd = v["sensordata"].numpy().copy()
    force = -sd[:, task._foot_adr.numpy()[:, None] + 1 + np.arange(3)]  # (2, 4, 3)
    contact = force[:, :, 2] > task.contact_threshold
    total, terms = task.reward(v, None, action, e.dt)
    dt, w = e.dt, task.reward_scales
    for i in range(2):
        lin = _rot_inv(quat, qvel[i, :3].numpy())
        ang = qvel[i, 3:6].numpy()
        cmd = task.commands[i].numpy()
        air_t = np.array([0.6, 0.0, 0.3, 0.0]) + dt
        first = (np.array([0.6, 0.0, 0.3, 0.0]) > 0) & contact[i]
        hand = {
            "lin_vel_xy": math.exp(-((cmd[:2] - lin[:2]) ** 2).sum() / 0.25),
            "ang_vel_z": math.exp(-((cmd[2] - ang[2]) ** 2) / 0.25),
            "lin_vel_z": lin[2] ** 2,
            "ang_vel_xy": (ang[:2] ** 2).sum(),
            "torque": (v["actuator_force"][i].numpy() ** 2).sum(),
            "joint_acc": (((0.2 - qvel[i, 6:].numpy()) / dt) ** 2).sum(),
            "action_rate": 12 * 0.3**2,
            "collision": float((sd[i, task._coll_adr.numpy()] > 0).sum()),
            "feet_air_time": float(((air_t - 0.5) * first).sum()) * float(np.linalg.norm(cmd[:2]) > 0.1),
            "stumble": float((np.linalg.norm(force[i, :, :2], axis=1) > 5 * np.abs(force[i, :, 2])).any()),
        }
        for name, value in hand.items():
            assert terms[name][i].item() == pytest.approx(value * w[name] * dt, rel=1e-9, abs=1e-12), name
        assert total[i].item() == pytest.approx(sum(terms[n][i].item() for n in terms), rel=1e-12)
    assert contact.sum() >= 4  # the constructed state really exercised the air-time term
    assert terms["feet_air_time"].abs().sum() > 0


def test_curriculum_rules():
    g = torch.Generator().manual_seed(0)
    level = torch.tensor([2, 2, 2, 0, 4, 4])
    dist = torch.tensor([1.5, 0.2, 0.8, 0.1, 1.5, 0.9], dtype=torch.float64)
    cmd = torch.tensor([0.5, 0.5, 0.1, 0.5, 0.5, 0.1], dtype=torch.float64)
    # tile 2 m: up if > 1 m; down if < |cmd| * 5 s * 0.5
    new = curriculum_update(level, dist, cmd, tile_size=2.0, episode_length_s=5.0, num_levels=5, generator=g)
    assert new[:4].tolist() == [3, 1, 2, 0]  # promotion, demotion, stay, demotion clipped at 0
    assert new[5].item() == 4  # hardest level, not solved: stays
    wrapped = [curriculum_update(level[4:5], dist[4:5], cmd[4:5], 2.0, 5.0, 5, generator=g).item() for _ in range(40)]
    assert all(0 <= x < 5 for x in wrapped) and len(set(wrapped)) > 1  # solved the hardest: random level


def test_curriculum_in_env_moves_spawn():
    e = small_env(3, seed=0, curriculum=True, max_init_level=0)
    e.reset()
    task = e.task
    assert task.terrain_level.tolist() == [0, 0, 0]
    task.distance[:] = torch.tensor([5.0, 0.0, 5.0], dtype=torch.float64)
    task.commands[:, :2] = 0.5
    td = e.reset(e.full_done_spec.zero().update({"_reset": torch.tensor([[True], [True], [False]])}))
    assert task.terrain_level.tolist() == [1, 0, 0]
    assert td["info", "terrain_level"].flatten().tolist() == [1.0, 0.0, 0.0]
    ox, _ = task.terrain_map.tile_origin(1, int(task.terrain_type[0]))
    assert abs(e.physics.views["qpos"][0, 0].item() - ox) <= task.spawn_xy_range + 1e-9


def test_termination(env):
    task, v = env.task, env.physics.views
    env.reset()
    qpos, qvel = v["qpos"].clone(), torch.zeros_like(v["qvel"])
    assert not task.terminated(v).any()  # just spawned upright above the terrain
    q = qpos.clone()
    q[0, 3:7] = torch.tensor([math.cos(0.6), math.sin(0.6), 0.0, 0.0])  # 1.2 rad roll > max_tilt
    q[1, 2] = task.terrain_map.height(q[1, 0], q[1, 1]) + 0.03  # trunk on the ground: base contact
    q[1, 7:] = torch.tensor([0.0, 2.5, -2.7] * 4)
    env.set_physics_state(q, qvel)
    done = task.terminated(v)
    assert done[0] and done[1] and not done[2:].any()
    assert v["sensordata"][1, task._trunk_adr] > 0


def test_default_pose_and_actuators(env):
    m = env.mj_model
    assert m.nu == 12 and np.allclose(m.actuator_biasprm[:, 0] / -m.actuator_biasprm[:, 1], GO1_DEFAULT_POSE)


def test_mjcf_view_writes_rrd(tmp_path):
    import rerun as rr

    from pbrl_torchrl.logging.mjcf_view import MjcfRolloutLogger, heightfield_mesh

    rec = rr.RecordingStream("pbrl-test", recording_id="mjcf-view")
    path = tmp_path / "view.rrd"
    rec.save(str(path))
    view = MjcfRolloutLogger(rec, go1_xml_path(), prefix="world/robot", timeline="step")
    qpos = np.zeros(19)
    qpos[2], qpos[3], qpos[7:] = 0.3, 1.0, GO1_DEFAULT_POSE
    for t in range(3):
        qpos[0] = 0.1 * t
        view.log_step(t, qpos)
    rec.log("world/terrain", heightfield_mesh(np.zeros((4, 5)), 0.1), static=True)
    rec.flush()
    with pytest.raises(ValueError):
        view.log_step(3, np.zeros(5))
    assert path.stat().st_size > 1000


def test_partial_reset_observation_uses_each_envs_commands(env):
    env.reset()
    env.task.commands[:] = torch.arange(6, dtype=torch.float64)[:, None] * 0.1
    td = env.set_physics_state(env.physics.views["qpos"][[1, 4]], env.physics.views["qvel"][[1, 4]], env_ids=[1, 4])
    cmd = td["observation"][:, 9:12]  # commands, scaled (2, 2, 0.25)
    assert torch.allclose(cmd[[1, 4], 0], torch.tensor([0.2, 0.8]), atol=1e-6)


def test_task_state_roundtrip(env):
    env.reset()
    state = env.task.state_dict()
    env.task.terrain_level[:] = 2
    env.task.load_state_dict(state)
    assert torch.equal(env.task.terrain_level, state["terrain_level"])


def test_env_state_round_trip_with_randomized_friction_and_mass():
    """A checkpointed env (per-env friction and trunk mass randomized, mid-episode) continues
    bit-identically in a fresh env: the randomized model fields are part of the env state."""
    kw = dict(added_mass_range=(-1.0, 1.0), friction_range=(0.5, 1.25), action_mode="unit")
    g = torch.Generator().manual_seed(0)
    actions = [torch.rand(4, 12, generator=g) * 2 - 1 for _ in range(12)]
    a = small_env(4, seed=1, **kw)
    td = a.reset()
    for act in actions[:6]:
        td["action"] = act
        _, td = a.step_and_maybe_reset(td)
    saved = a.env_state()
    assert set(saved["physics"]["model_fields"]) == {"geom_friction", "body_mass"}
    ref = []
    for act in actions[6:]:
        td["action"] = act
        out, td = a.step_and_maybe_reset(td)
        ref.append(out["next", "observation"].clone())
    b = small_env(4, seed=2, **kw)  # other seed: other friction and masses until the load
    b.reset()
    assert not torch.equal(b.physics.model_field("body_mass"), saved["physics"]["model_fields"]["body_mass"])
    b.load_env_state(saved)
    td = b.reset()
    for act, expected in zip(actions[6:], ref):
        td["action"] = act
        out, td = b.step_and_maybe_reset(td)
        assert torch.equal(out["next", "observation"], expected)
