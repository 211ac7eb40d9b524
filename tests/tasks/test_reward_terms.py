"""Reward terms as named functions with weights (envs/tasks/reward_terms.py): unknown names are
rejected by name, weight 0 removes exactly that term, and a recipe's env.kwargs reweight a term."""

from pathlib import Path

import pytest
import torch

import pbrl_torchrl
from pbrl_torchrl.envs import make_env
from pbrl_torchrl.envs.tasks.franka_nut_pick import FrankaNutPickTask
from pbrl_torchrl.envs.tasks.quadruped_terrain import (
    DEFAULT_REWARD_SCALES,
    QuadrupedTerrainTask,
)
from pbrl_torchrl.envs.tasks.reward_terms import RewardTerms
from pbrl_torchrl.envs.tasks.shadow_hand import ShadowHandTask
from pbrl_torchrl.recipes.builders import env_kwargs
from pbrl_torchrl.recipes.config import load_config

QUADRUPED = {"terrain": {"num_levels": 3, "tile_size": 2.0, "border": 1.0}, "nthread": 1, "clip_reward_min": None}


def _rollout(steps=5, **kw):
    """``("next", ...)`` of a few seeded quadruped steps, stacked ``(steps, B, ...)``."""
    env = make_env("quadruped_terrain", num_envs=2, seed=0, **{**QUADRUPED, **kw})
    td, g, out = env.reset(), torch.Generator().manual_seed(0), []
    for _ in range(steps):
        td["action"] = 0.3 * torch.randn(2, 12, generator=g)
        step, td = env.step_and_maybe_reset(td)
        out.append(step["next"])
    return torch.stack(out)


def _hand_inputs():
    g = torch.Generator().manual_seed(0)
    goal_dist = 0.3 * torch.rand(64, generator=g, dtype=torch.float64)
    rot_dist = 3.0 * torch.rand(64, generator=g, dtype=torch.float64)
    return goal_dist, rot_dist, rot_dist < 0.3, torch.randn(64, 20, generator=g, dtype=torch.float64)


@pytest.mark.parametrize(
    ("name", "task_cls", "bad"),
    [
        ("quadruped_terrain", QuadrupedTerrainTask, "feet_airtime"),
        ("franka_nut_pick", FrankaNutPickTask, "reach_bonus"),
        ("shadow_hand", ShadowHandTask, "rotation"),
    ],
)
def test_unknown_term_is_rejected_by_name(name, task_cls, bad):
    with pytest.raises(ValueError, match=f"unknown reward term\\(s\\) '{bad}'") as err:
        make_env(name, num_envs=1, seed=0, reward_scales={bad: 1.0})
    assert all(term in str(err.value) for term in task_cls.reward_terms)  # the allowed terms are listed


def test_a_weight_must_be_a_number():
    # YAML 1.1 reads 1e-3 (no dot) as a string: say which weight, rather than failing inside a step
    with pytest.raises(TypeError, match="'action'.*'1e-3'"):
        ShadowHandTask(reward_scales={"action": "1e-3"})


def test_a_switched_off_term_is_not_evaluated():
    def boom(step):
        raise AssertionError("a zero-weight term was evaluated")

    rewards = RewardTerms({"a": lambda x: x, "b": boom}, {"a": 2.0, "b": 1.0}, {"b": 0})
    x = torch.tensor([1.0, -3.0], dtype=torch.float64)
    total, terms = rewards(x, like=x)
    assert total.tolist() == [2.0, -6.0] and terms["a"].tolist() == [2.0, -6.0] and terms["b"].tolist() == [0.0, 0.0]


def test_weight_zero_removes_exactly_that_term():
    inputs = _hand_inputs()
    r_on, t_on = ShadowHandTask().reward_from(*inputs)
    r_off, t_off = ShadowHandTask(reward_scales={"rot": 0.0}).reward_from(*inputs)
    assert (t_on["rot"] > 0.3).all() and torch.equal(t_off["rot"], torch.zeros(64, dtype=torch.float64))
    for name in ("dist", "action", "success", "fall"):
        assert torch.equal(t_on[name], t_off[name]), name
    torch.testing.assert_close(r_on - r_off, t_on["rot"], rtol=0, atol=1e-12)


def test_weight_zero_from_env_kwargs_removes_exactly_that_term_in_the_env():
    on, off = _rollout(), _rollout(reward_scales={"lin_vel_xy": 0})
    assert torch.equal(on["observation"], off["observation"])  # same seed, same dynamics: only the reward differs
    assert (on["reward_terms", "lin_vel_xy"] > 0).all() and (off["reward_terms", "lin_vel_xy"] == 0).all()
    for name in DEFAULT_REWARD_SCALES:
        if name != "lin_vel_xy":
            assert torch.equal(on["reward_terms", name], off["reward_terms", name]), name
    torch.testing.assert_close(on["reward"] - off["reward"], on["reward_terms", "lin_vel_xy"], rtol=0, atol=1e-6)


def test_recipe_env_kwargs_reweight_a_term():
    recipe = Path(pbrl_torchrl.__file__).parent / "configs" / "ppo" / "quadruped_terrain_cpu.yaml"
    cfg = load_config(recipe, ["env.kwargs.reward_scales.lin_vel_xy=2.0", "env.kwargs.clip_reward_min=null"])
    kw = {**env_kwargs(cfg), "terrain": QUADRUPED["terrain"]}
    assert kw["reward_scales"] == {"joint_acc": -2.5e-7, "lin_vel_xy": 2.0}  # the recipe's own weight is kept
    base = _rollout(**{**kw, "reward_scales": {"joint_acc": -2.5e-7}})
    double = _rollout(**kw)
    lin = base["reward_terms", "lin_vel_xy"]
    assert (lin > 0).all()
    assert torch.equal(double["reward_terms", "lin_vel_xy"], 2 * lin)  # a power-of-two weight scales exactly
    torch.testing.assert_close(double["reward"] - base["reward"], lin, rtol=0, atol=1e-6)
    weights = make_env("quadruped_terrain", num_envs=1, seed=0, **kw).task.reward_scales
    assert weights == {**DEFAULT_REWARD_SCALES, "joint_acc": -2.5e-7, "lin_vel_xy": 2.0}


def test_gymnasium_tasks_weigh_terms_with_their_gymnasium_kwargs():
    env = make_env("halfcheetah", num_envs=2, seed=0, nthread=1, ctrl_cost_weight=0.0, forward_reward_weight=2.0)
    ref = make_env("halfcheetah", num_envs=2, seed=0, nthread=1)
    outs = []
    for e in (env, ref):
        td = e.reset()
        td["action"] = torch.full((2, 6), 0.5)
        outs.append(e.step(td)["next"])
    new, old = outs
    assert (new["reward_terms", "ctrl"] == 0).all() and (old["reward_terms", "ctrl"] < 0).all()
    assert torch.equal(new["reward_terms", "forward"], 2 * old["reward_terms", "forward"])
    assert torch.equal(new["reward"], new["reward_terms", "forward"]) and (new["reward"] != 0).all()
