"""The ``backend`` option (``env.physics`` in a recipe): checked before any work, MuJoCo Warp optional."""

from __future__ import annotations

import sys

import pytest

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.recipes.config import ConfigError, load_config


@pytest.mark.parametrize(
    "overrides,message",
    [
        (["env.physics=gpu"], "env.physics must be one of 'mjbatch', 'warp'; got 'gpu'"),
        (["env.physics=warp", "env.name=gym:Pendulum-v1"], "env.physics='warp' runs the batched-engine tasks"),
        (["env.physics=warp", "env.name=humanoid", "env.device=mps"], "env.device='mps'"),
    ],
)
def test_bad_backend_config_is_rejected_naming_the_key(overrides, message):
    with pytest.raises(ConfigError) as err:
        load_config(None, overrides)
    assert message in str(err.value)


def test_warp_backend_config_validates():
    cfg = load_config(None, ["env.physics=warp", "env.name=humanoid", "env.device=cuda"])
    assert cfg.env.physics == "warp"
    assert load_config(None, []).env.physics == "mjbatch"


def test_make_env_rejects_an_unknown_backend():
    with pytest.raises(ValueError, match="backend must be one of 'mjbatch', 'warp'; got 'gpu'"):
        make_env("halfcheetah", num_envs=1, backend="gpu")


def test_missing_mujoco_warp_gives_the_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco_warp", None)  # as if not installed: import raises ImportError
    with pytest.raises(
        ImportError, match=r"needs MuJoCo Warp, which is not installed: pip install 'pbrl_torchrl\[warp\]'"
    ):
        make_env("halfcheetah", num_envs=1, backend="warp")


def test_cpu_engine_can_run_the_warp_model():
    env = make_env("humanoid", num_envs=1, seed=0, warp_model=True)
    assert env.mj_model.opt.solver == 2  # mjSOL_NEWTON
    assert env.backend == "mjbatch" and env.model_changes


def test_evaluation_envs_of_a_warp_run_simulate_its_physics_on_the_cpu_engine():
    from pbrl_torchrl.recipes.builders import env_kwargs

    cfg = load_config(None, ["env.physics=warp", "env.name=humanoid"])
    env = make_env("humanoid", num_envs=1, seed=0, **env_kwargs(cfg))
    assert env.backend == "mjbatch" and env.mj_model.opt.solver == 2  # Newton, as MuJoCo Warp runs it
    assert "warp_model" not in env_kwargs(load_config(None, ["env.name=humanoid"]))
