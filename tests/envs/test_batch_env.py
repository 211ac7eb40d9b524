"""MujocoBatchEnv mechanics: specs, seeding, partial resets, bad input, instability, collectors."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.envs.engine import MujocoBatchEnv
from pbrl_torchrl.envs.tasks import HalfCheetahTask, HumanoidTask

TASKS = ["humanoid", "ant", "halfcheetah"]


def _actions(env: MujocoBatchEnv, steps: int, seed: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    return [low + (high - low) * torch.rand(env.action_spec.shape, generator=g) for _ in range(steps)]


def _run(env: MujocoBatchEnv, actions: list[torch.Tensor]) -> list[TensorDict]:
    """Steps with auto-reset (TorchRL's own partial-reset path); returns each step's output."""
    td, outs = env.reset(), []
    for a in actions:
        td["action"] = a
        td, td_root = env.step_and_maybe_reset(td)
        outs.append(td["next"].clone())
        td = td_root
    return outs


@pytest.mark.parametrize("name", TASKS)
def test_check_env_specs(name: str) -> None:
    check_env_specs(make_env(name, num_envs=4, seed=0))


def test_check_env_specs_member_batch_shape() -> None:
    env = make_env("ant", num_envs=6, seed=0, batch_shape=(2, 3))
    assert env.batch_size == torch.Size([2, 3])
    check_env_specs(env)


def test_output_keys_and_dtypes() -> None:
    env = make_env("humanoid", num_envs=2, seed=0)
    nxt = env.rand_step(env.reset())["next"]
    assert nxt["observation"].dtype == torch.float32 and nxt["observation"].shape == (2, 348)
    assert nxt["reward"].shape == (2, 1) and nxt["reward"].dtype == torch.float32
    for key in ("done", "terminated", "truncated", ("info", "unstable")):
        assert nxt[key].shape == (2, 1) and nxt[key].dtype == torch.bool
    assert set(nxt["reward_terms"].keys()) == {"forward", "survive", "ctrl", "contact"}
    assert env.physics.views["qpos"].dtype == torch.float64


@pytest.mark.parametrize("name", TASKS)
def test_reward_is_sum_of_terms(name: str) -> None:
    env = make_env(name, num_envs=4, seed=0)
    for out in _run(env, _actions(env, 30, seed=0)):
        total = sum(out["reward_terms", k] for k in env.task.reward_terms)
        torch.testing.assert_close(out["reward"], total, atol=1e-5, rtol=1e-5)


def test_same_seed_same_rollout_different_seed_differs() -> None:
    actions = _actions(make_env("humanoid", num_envs=4, seed=0), 80, seed=3)
    a = _run(make_env("humanoid", num_envs=4, seed=7), actions)
    b = _run(make_env("humanoid", num_envs=4, seed=7), actions)
    c = _run(make_env("humanoid", num_envs=4, seed=8), actions)
    assert sum(int(o["done"].sum()) for o in a) > 0  # resets (with reset noise) happened
    for x, y in zip(a, b):
        assert torch.equal(x["observation"], y["observation"]) and torch.equal(x["done"], y["done"])
    assert not torch.equal(a[0]["observation"], c[0]["observation"])


def test_set_seed_restarts_the_reset_noise() -> None:
    env = make_env("halfcheetah", num_envs=3, seed=1)
    first = env.reset()["observation"]
    env.set_seed(1)
    assert torch.equal(env.reset()["observation"], first)


def test_partial_reset_leaves_other_envs_untouched() -> None:
    actions = _actions(make_env("halfcheetah", num_envs=4, seed=0), 20, seed=1)
    env, ref = make_env("halfcheetah", num_envs=4, seed=5), make_env("halfcheetah", num_envs=4, seed=5)
    td, td_ref = env.reset(), ref.reset()
    for a in actions[:10]:
        td["action"], td_ref["action"] = a, a
        td, td_ref = env.step_mdp(env.step(td)), ref.step_mdp(ref.step(td_ref))
    before = {k: v.clone() for k, v in env.physics.views.items()}
    td["_reset"] = torch.tensor([[False], [True], [False], [False]])
    td = env.reset(td)
    after = env.physics.views
    keep = [0, 2, 3]
    for k in before:
        assert torch.equal(after[k][keep], before[k][keep]), k
    assert not torch.equal(after["qpos"][1], before["qpos"][1])
    assert torch.equal(td["observation"][keep], td_ref["observation"][keep])
    for a in actions[10:]:
        td["action"], td_ref["action"] = a, a
        td, td_ref = env.step(td), ref.step(td_ref)
        assert torch.equal(td["next", "observation"][keep], td_ref["next", "observation"][keep])
        td, td_ref = env.step_mdp(td), ref.step_mdp(td_ref)


def test_randomize_hook_sees_exactly_the_reset_envs() -> None:
    calls: list[list[int]] = []

    @dataclasses.dataclass
    class SlipperyCheetah(HalfCheetahTask):
        def randomize(self, physics, env_ids, generator):
            calls.append(env_ids.tolist())
            physics.model_field("geom_friction")[env_ids, :, 0] = 0.1

    env = MujocoBatchEnv(SlipperyCheetah(), num_envs=4, seed=0)
    friction = env.physics.model_field("geom_friction")
    friction[:, :, 0] = 1.0
    td = env.reset(TensorDict({"_reset": torch.tensor([[True], [False], [True], [False]])}, batch_size=[4]))
    assert calls[-1] == [0, 2]
    assert (friction[[0, 2], :, 0] == 0.1).all() and (friction[[1, 3], :, 0] == 1.0).all()
    assert td["observation"].shape == (4, 17)


def test_unit_action_mode_maps_onto_ctrlrange() -> None:
    env = MujocoBatchEnv(HumanoidTask(action_mode="unit"), num_envs=2, seed=0)
    assert (env.action_spec.space.low == -1).all() and (env.action_spec.space.high == 1).all()
    td = env.reset()
    td["action"] = torch.full((2, 17), 0.5)
    env.step(td)
    torch.testing.assert_close(env.physics.views["ctrl"], torch.full((2, 17), 0.2, dtype=torch.float64))


def test_action_of_wrong_shape_is_a_clear_error() -> None:
    env = make_env("ant", num_envs=3, seed=0)
    td = env.reset()
    td["action"] = torch.zeros(3, 9)
    with pytest.raises(ValueError, match=r"action must have shape \(3, 8\)"):
        env.step(td)


def test_nan_action_is_a_clear_error() -> None:
    env = make_env("ant", num_envs=3, seed=0)
    td = env.reset()
    action = torch.zeros(3, 8)
    action[1, 4] = float("nan")
    td["action"] = action
    with pytest.raises(ValueError, match=r"NaN or inf \(flat env indices \[1\]\).*\(3, 8\)"):
        env.step(td)


def test_bad_construction_arguments() -> None:
    with pytest.raises(ValueError, match="unknown env"):
        make_env("hopper-does-not-exist", num_envs=2)
    with pytest.raises(ValueError, match=r"num_envs=10 does not divide into batch_shape \(3, -1\)"):
        make_env("halfcheetah", num_envs=10, batch_shape=(3, -1))
    with pytest.raises(ValueError, match=r"batch_shape \(3, 3\) holds 9 envs but num_envs=10"):
        make_env("halfcheetah", num_envs=10, batch_shape=(3, 3))
    with pytest.raises(ValueError, match="unknown option"):
        make_env("halfcheetah", num_envs=2, forward_weight=2.0)
    assert make_env("halfcheetah", num_envs=12, batch_shape=(3, -1)).batch_size == torch.Size([3, 4])


@pytest.mark.parametrize("field", ["qvel", "qpos"])
def test_unstable_env_is_reset_alone_and_counted(field: str) -> None:
    """NaN injected into env 2: only env 2 is flagged and reset; the others' episodes carry on bit-exactly.

    (An env's *next* episode may start differently afterwards: reset noise comes from one shared
    generator, which env 2's extra reset advanced.)
    """
    actions = _actions(make_env("humanoid", num_envs=4, seed=0), 30, seed=2)
    env, ref = make_env("humanoid", num_envs=4, seed=11), make_env("humanoid", num_envs=4, seed=11)
    td, td_ref = env.reset(), ref.reset()
    same_episode = torch.ones(4, dtype=torch.bool)
    compared = 0
    for t, a in enumerate(actions):
        if t == 5:
            env.physics.views[field][2, 3] = float("nan")
            same_episode[2] = False
        td["action"], td_ref["action"] = a, a
        td, root = env.step_and_maybe_reset(td)
        td_ref, root_ref = ref.step_and_maybe_reset(td_ref)
        nxt, nxt_ref = td["next"], td_ref["next"]
        assert torch.isfinite(nxt["observation"]).all() and torch.isfinite(nxt["reward"]).all()
        assert nxt["info", "unstable"].squeeze(-1).tolist() == [False, False, t == 5, False]
        keep = same_episode.nonzero().squeeze(1)
        assert torch.equal(nxt["observation"][keep], nxt_ref["observation"][keep]), t
        assert torch.equal(nxt["reward"][keep], nxt_ref["reward"][keep]), t
        assert torch.equal(nxt["done"][keep], nxt_ref["done"][keep]), t
        compared += int(keep.numel()) if t >= 5 else 0
        if t == 5:
            assert bool(nxt["truncated"][2]) and not bool(nxt["terminated"][2])
            assert float(nxt["reward"][2]) == 0.0
        same_episode &= ~nxt_ref["done"].squeeze(-1)
        td, td_ref = root, root_ref
    assert compared >= 15  # the other envs were followed for a while after the injection
    assert env.unstable_count == 1 and env.unstable_per_env.tolist() == [0, 0, 1, 0]
    assert ref.unstable_count == 0


def test_collector_with_member_batch_shape_and_transforms() -> None:
    base = make_env("humanoid", num_envs=6, seed=0, batch_shape=(2, 3))
    env = TransformedEnv(base, Compose(StepCounter(), RewardSum()))
    collector = Collector(env, policy=None, frames_per_batch=6 * 40, total_frames=6 * 80)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    data = batches[-1]
    assert data.batch_size == torch.Size([2, 3, 40])
    assert ("next", "reward_terms", "contact") in data.keys(True)
    done = data["next", "done"].squeeze(-1)
    assert done.any()  # random humanoids fall; the collector auto-reset them
    step = data["step_count"].squeeze(-1)
    after_done = done[..., :-1]
    assert (step[..., 1:][after_done] == 0).all()  # StepCounter restarts exactly where done was
    assert (step[..., 1:][~after_done] == step[..., :-1][~after_done] + 1).all()
    # episode_reward accumulates the env's reward and restarts after each done
    ep = data["next", "episode_reward"].squeeze(-1)
    rew = data["next", "reward"].squeeze(-1)
    cont = ~after_done
    torch.testing.assert_close(ep[..., 1:][cont], ep[..., :-1][cont] + rew[..., 1:][cont])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_outputs_match_cpu() -> None:
    actions = _actions(make_env("ant", num_envs=4, seed=0), 20, seed=4)
    cpu = _run(make_env("ant", num_envs=4, seed=3), actions)
    gpu_env = make_env("ant", num_envs=4, seed=3, device="cuda")
    gpu = _run(gpu_env, [a.cuda() for a in actions])
    for x, y in zip(cpu, gpu):
        assert y["observation"].device.type == "cuda"
        assert torch.equal(x["observation"], y["observation"].cpu())
        assert torch.equal(x["reward"], y["reward"].cpu())
